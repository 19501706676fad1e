"""The compiled filter core: optional, so an install without a C compiler (or without the
Python headers) still works, on the pure-Python core (msd700d.fusion.augmented says which
one is in use). Everything else is declared in pyproject.toml."""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "msd700d.fusion._ekf7",
            ["msd700d/fusion/_ekf7.c"],
            depends=["msd700d/fusion/_ekf_generated.h"],
            extra_compile_args=["-O2", "-Wall", "-Wextra"],
            libraries=["m"],  # sin, cos, exp, remainder: not every libpython pulls libm in
            optional=True,
        )
    ]
)

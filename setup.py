"""The compiled filter core and per-sample codecs: optional, so an install without a C
compiler (or without the Python headers) still works, on the pure-Python versions
(msd700d.fusion.augmented says which core is in use). Everything else is declared in
pyproject.toml."""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "msd700d.fusion._ekf7",
            ["msd700d/fusion/_ekf7.c"],
            depends=["msd700d/fusion/_ekf_generated.h"],
            # No fused multiply-adds (baseline on ARM): the Python core rounds each step,
            # and the averaged turn and the variances here must be its doubles.
            extra_compile_args=["-O2", "-Wall", "-Wextra", "-ffp-contract=off"],
            libraries=["m"],  # sin, cos, exp, remainder: not every libpython pulls libm in
            optional=True,
        ),
        # The receiver model's per-fix grid arithmetic; it falls back to numpy. No
        # fused multiply-adds either: numpy rounds each step.
        Extension(
            "msd700d.fusion._receiver_grid",
            ["msd700d/fusion/_receiver_grid.c"],
            extra_compile_args=["-O2", "-Wall", "-Wextra", "-ffp-contract=off"],
            optional=True,
        ),
        # The odometry sample's common case in replay (canonical_dt, on_wheel_speeds, the
        # pose); it falls back to fusion/odo_sample.py. No fused multiply-adds: Python
        # rounds each step.
        Extension(
            "msd700d.fusion._odofast",
            ["msd700d/fusion/_odofast.c"],
            extra_compile_args=["-O2", "-Wall", "-Wextra", "-ffp-contract=off"],
            libraries=["m"],  # fmod, fabs
            optional=True,
        ),
        # The per-sample codecs ($ODOM line, pose JSON); protocol/ falls back to Python.
        Extension(
            "msd700d.protocol._fastcodec",
            ["msd700d/protocol/_fastcodec.c"],
            extra_compile_args=["-O2", "-Wall", "-Wextra"],
            libraries=["m"],  # frexp, ldexp, log10 of the exact number printer
            optional=True,
        ),
    ]
)

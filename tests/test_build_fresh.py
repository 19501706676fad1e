"""The compiled cores in an editable tree are built from the sources beside them: a stale
``.so`` would be imported silently and every test below would test the old filter."""

import importlib.machinery
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

from stale_build import stale_extensions


def test_no_compiled_module_is_older_than_its_source():
    stale = stale_extensions()
    assert not stale, f"stale build (run pip install -e .): {stale}"


def test_a_source_newer_than_its_build_is_found(tmp_path):
    pkg = tmp_path / "msd700d" / "fusion"
    pkg.mkdir(parents=True)
    src, hdr = pkg / "_core.c", pkg / "_core_generated.h"
    built = pkg / ("_core" + importlib.machinery.EXTENSION_SUFFIXES[0])
    for p in (src, hdr, built):
        p.write_text("")
    os.utime(src, (1000, 1000))
    os.utime(hdr, (1000, 1000))
    os.utime(built, (2000, 2000))
    assert stale_extensions(tmp_path) == []
    os.utime(hdr, (3000, 3000))  # a changed header makes the module stale too
    assert stale_extensions(tmp_path) == [str(built.relative_to(tmp_path))]

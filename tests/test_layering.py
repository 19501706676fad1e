"""The estimator core and the codecs stay pure: no I/O, no clock, no asyncio.

Only the edge (transport/ and the daemon's task modules) may read a clock.
"""

import ast
import re
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "msd700d"
FORBIDDEN = {
    "asyncio",
    "serial",
    "serial_asyncio",
    "serial_asyncio_fast",
    "socket",
    "time",
    "select",
    "selectors",
    "subprocess",
    "threading",
    "os",
    "io",
    "pathlib",
}
PURE = ["fusion", "protocol"]
CLOCK_CALLS = {
    "monotonic",
    "monotonic_ns",
    "time",
    "time_ns",
    "perf_counter",
    "now",
    "utcnow",
    "today",
    "sleep",
}
# The edge: these may read the clock.
EDGE_DIRS = {"transport"}
EDGE_FILES = {
    "daemon.py",
    "hil.py",
    "sources.py",
    "sinks.py",
    "control_server.py",
    "simrun.py",
    "ctl.py",
    "systemd.py",
    "logs.py",
}


def _imports(tree: ast.AST) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_pure_packages_import_no_io_or_clock():
    checked = 0
    for sub in PURE:
        for path in sorted((PKG / sub).glob("*.py")):
            bad = _imports(ast.parse(path.read_text())) & FORBIDDEN
            assert not bad, f"{path.relative_to(PKG.parent)} imports {sorted(bad)}"
            checked += 1
    assert checked >= 8


def test_only_the_edge_reads_a_clock():
    offenders = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG)
        if rel.parts[0] in EDGE_DIRS or rel.name in EDGE_FILES:
            continue
        tree = ast.parse(path.read_text())
        if "time" in _imports(tree):
            offenders.append(f"{rel}: imports time")
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr in CLOCK_CALLS
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id in {"time", "datetime", "date", "dt"}
            ):
                offenders.append(f"{rel}:{node.lineno}: {node.func.value.id}.{node.func.attr}()")
    assert not offenders, offenders


def test_the_compiled_filter_core_is_pure_too():
    """_ekf7.c includes the Python API, the maths and its generated model, nothing that
    does I/O or reads a clock, and calls none of the functions that would."""
    src = (PKG / "fusion" / "_ekf7.c").read_text()
    includes = set(re.findall(r"^#include\s+[<\"]([^>\"]+)[>\"]", src, re.M))
    assert includes == {"Python.h", "structmember.h", "math.h", "string.h", "_ekf_generated.h"}
    generated = (PKG / "fusion" / "_ekf_generated.h").read_text()
    assert set(re.findall(r"^#include\s+[<\"]([^>\"]+)[>\"]", generated, re.M)) == {"math.h"}
    src += generated
    calls = set(re.findall(r"\b(\w+)\s*\(", src))
    banned = {
        "time",
        "clock",
        "clock_gettime",
        "gettimeofday",
        "fopen",
        "open",
        "read",
        "write",
        "printf",
        "fprintf",
        "malloc",
        "PyImport_ImportModule",
    }
    assert not calls & banned, calls & banned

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
PURE = ["fusion", "protocol", "tuning"]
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
# The edge: these may read the clock (the transports, the input ports, the outputs, the
# service around them, the commands, and the simulator's harness and fake devices that
# drive the daemon in real time).
EDGE_DIRS = {"transport", "sources", "sinks", "service", "commands"}
EDGE_FILES = {"sim/hil.py"}
# What each layer may import from the package, top-level names (modules or packages).
# The pure core and codecs see only each other, the message types and the config;
# the I/O layers never reach up into the commands.
ALLOWED_INTERNAL = {
    "fusion": {"fusion", "protocol", "messages", "config"},
    "protocol": {"protocol", "messages", "config"},
    "recording": {"recording", "protocol", "messages", "service"},
    "transport": {"transport", "messages", "protocol"},
    "tuning": {"tuning", "fusion", "protocol", "messages", "config", "pipeline"},
}
MAX_TOP_LEVEL_MODULES = 8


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
        if (
            rel.parts[0] in EDGE_DIRS
            or rel.as_posix() in EDGE_FILES
            or rel.parts[:2] == ("sim", "devices")
        ):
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


def _internal_imports(path: Path) -> set[str]:
    """The package's own top-level names a module imports (relative or absolute)."""
    rel = path.relative_to(PKG)
    pkg_parts = list(rel.parts[:-1])
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg_parts[: len(pkg_parts) - (node.level - 1)]
                parts = base + (node.module.split(".") if node.module else [])
                if not parts:  # "from .. import x" at the top: x itself is the name
                    names.update(a.name for a in node.names)
                else:
                    names.add(parts[0])
            elif node.module and node.module.split(".")[0] == "msd700d":
                parts = node.module.split(".")[1:]
                names.update([parts[0]] if parts else [a.name for a in node.names])
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "msd700d" and len(parts) > 1:
                    names.add(parts[1])
    return names


def test_layers_import_only_downwards():
    offenders = []
    for layer, allowed in ALLOWED_INTERNAL.items():
        for path in sorted((PKG / layer).rglob("*.py")):
            extra = _internal_imports(path) - allowed - {"__version__"}
            if extra:
                offenders.append(f"{path.relative_to(PKG)} imports {sorted(extra)}")
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG)
        if rel.parts[0] in {"commands"} or rel.name == "__main__.py":
            continue
        if "commands" in _internal_imports(path):
            offenders.append(f"{rel} imports the commands")
    assert not offenders, offenders


def test_the_package_top_stays_small():
    loose = sorted(p.name for p in PKG.glob("*.py") if p.name not in {"__init__.py", "__main__.py"})
    assert len(loose) <= MAX_TOP_LEVEL_MODULES, loose

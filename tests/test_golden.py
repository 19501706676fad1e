"""Golden replays: committed simulator logs replay to the committed poses, byte for byte.

A filter change that moves the output on purpose regenerates them with
``tools/regen_golden.py`` (see CONTRIBUTING.md); the diff shows in review what moved.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "regen_golden", ROOT / "tools" / "regen_golden.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("regen_golden", mod)
    spec.loader.exec_module(mod)
    return mod


REGEN = _tool()


@pytest.mark.parametrize("name", [c[0] for c in REGEN.CASES])
def test_replay_matches_the_golden_poses(name: str) -> None:
    golden = REGEN.GOLDEN
    want = (golden / f"{name}.poses").read_bytes()
    got = REGEN.expected_poses(golden / f"{name}.log", golden / f"{name}.toml")
    if got != want:
        got_lines, want_lines = got.splitlines(), want.splitlines()
        first = next(
            (i for i, (a, b) in enumerate(zip(got_lines, want_lines, strict=False)) if a != b),
            min(len(got_lines), len(want_lines)),
        )
        pytest.fail(
            f"{name}: replay differs from tests/data/golden/{name}.poses from pose line "
            f"{first * REGEN.EVERY} on ({len(got_lines)} vs {len(want_lines)} lines);\n"
            f"  got  {got_lines[first] if first < len(got_lines) else b'<end>'!r}\n"
            f"  want {want_lines[first] if first < len(want_lines) else b'<end>'!r}\n"
            "If the change is meant to move the output, run tools/regen_golden.py and "
            "commit the diff."
        )


def test_the_golden_files_hold_a_real_run() -> None:
    for name, *_ in REGEN.CASES:
        lines = (REGEN.GOLDEN / f"{name}.poses").read_bytes().splitlines()
        assert len(lines) > 300, name
        assert b'"calibrated": true' in lines[-1], f"{name} never calibrated"

#!/usr/bin/env python3
"""Regenerate the golden replays in tests/data/golden/ — on purpose, when the filter's
output is meant to change; the diff then shows in review what moved.

    .venv/bin/python tools/regen_golden.py            # expected outputs from the logs
    .venv/bin/python tools/regen_golden.py --logs     # also re-record the logs

Each case is a short simulator run recorded as a raw log (``NAME.log``), the config an
operator would write for it (``NAME.toml``), and the expected replay (``NAME.poses``):
every ``EVERY``-th pose line of ``msd700d replay NAME.log --config NAME.toml --out -``
and the last one (the output is a contract; a subset keeps the files small while any
drift still shows, since an estimator's error carries forward).
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))  # stale_build, also when imported by a test

from stale_build import stale_extensions  # noqa: E402

from msd700d import config  # noqa: E402
from msd700d.commands.replay import replay_file  # noqa: E402
from msd700d.config import toml_value  # noqa: E402
from msd700d.sim import presets, simulate, write_log  # noqa: E402

GOLDEN = ROOT / "tests" / "data" / "golden"
EVERY = 10
# (name, preset, seed, duration s): the A→B calibration with a course, chords without
# one, and a late 5 Hz receiver ahead of the axle.
CASES = (
    ("nominal", "nominal", 11, 120.0),
    ("gga_only", "gga_only", 12, 120.0),
    ("latency", "latency", 13, 90.0),
)


def operator_sections(run: object) -> dict[str, dict[str, object]]:
    """What an operator would configure for the run's robot and receiver."""
    sc = run.scenario  # type: ignore[attr-defined]
    data: dict[str, dict[str, object]] = {"datum": run.datum_section()}  # type: ignore[attr-defined]
    if sc.robot.gps_offset_m:
        data["robot"] = {"gps_offset_m": sc.robot.gps_offset_m}
    if sc.gps.latency_s:
        data["gps"] = {"delay_s": sc.gps.latency_s}
    data["filter"] = {"learned_state_file": ""}
    return data


def _toml(sections: dict[str, dict[str, object]]) -> str:
    out = ["# msd700d config for this golden replay (tools/regen_golden.py)"]
    for name, keys in sections.items():
        out.append(f"\n[{name}]")
        out.extend(f"{k} = {toml_value(v)}" for k, v in keys.items())
    return "\n".join(out) + "\n"


def expected_poses(log: Path, cfg_path: Path) -> bytes:
    """The golden subset of the replay's pose lines."""
    buf = io.BytesIO()
    replay_file(str(log), config.load(str(cfg_path)), buf)
    lines = buf.getvalue().splitlines(keepends=True)
    keep = lines[::EVERY]
    if lines and (len(lines) - 1) % EVERY:
        keep.append(lines[-1])
    return b"".join(keep)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", action="store_true", help="re-record the logs from the simulator")
    args = ap.parse_args(argv)
    if stale := stale_extensions():
        # Goldens from an old build would record the old filter as the expected output.
        print(f"stale build, run pip install -e . first: {', '.join(stale)}", file=sys.stderr)
        return 1
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for name, preset, seed, duration in CASES:
        log, cfg_path, poses = (GOLDEN / f"{name}.{ext}" for ext in ("log", "toml", "poses"))
        if args.logs or not log.exists():
            run = simulate(presets.preset(preset, seed=seed, duration_s=duration))
            write_log(run, log)
            cfg_path.write_text(_toml(operator_sections(run)))
        data = expected_poses(log, cfg_path)
        old = poses.read_bytes() if poses.exists() else b""
        poses.write_bytes(data)
        state = "unchanged" if old == data else "CHANGED"
        n = data.count(b"\n")
        print(f"{name}: {n} pose lines, {state}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

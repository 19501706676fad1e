#!/usr/bin/env python3
"""Where a run's heading error is: by time since the first motion and by how the robot
moves, against the filter's own heading sigma.

    python tools/heading_timeline.py --presets nocal_gga_1hz carpark --seeds 7000-7011
                                     [--bin 60] [--per-seed] [--set SECTION.KEY=VALUE]

For each run (``tools/evaluate.py``'s simulation and operator config, scored from the
same start) the fused heading's error is split into bins of ``--bin`` seconds since the
first motion (RMS error / RMS sigma per bin, and its share of the run's mean-square
error) and by the true motion (standing, straight, arc); NEES is the heading's mean
error² / variance (1 for an honest sigma). The position error is split along and across
the true track. Rows are over all runs of a preset: per bin the RMS over the runs, and
``if bin 1 = rest``, the mean heading RMSE the preset would have were its first bin as
good as its others (what a heading found sooner could buy, at most).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from evaluate import operator_config, parse_override, parse_seeds  # noqa: E402

from msd700d.messages import Pose  # noqa: E402
from msd700d.sim import SimRun, evaluation, presets, simulate  # noqa: E402

# True speed (m/s) below which the robot counts as standing, and true yaw rate (rad/s)
# above which a moving robot counts as on an arc.
STANDING_MPS = 0.05
ARC_RAD_S = 0.05
MOTIONS = ("standing", "straight", "arc")


@dataclass
class Timeline:
    """One run's heading error by bin and by motion (degrees), and its position split."""

    preset: str
    seed: int
    heading_rmse: float
    nees: float
    bins: list[tuple[float, float, float] | None]  # (error RMS, sigma RMS, share) per bin
    motion: dict[str, tuple[float, float]]  # motion → (error RMS, share of time)
    along_m: float
    across_m: float


def timeline(run: SimRun, poses: list[Pose], t_from: float, bin_s: float, n_bins: int) -> Timeline:
    """Split the fused poses of ``run`` from ``t_from`` on."""
    ps = [p for p in poses if p.t >= t_from]
    t = np.array([p.t for p in ps])
    tx, ty, tyaw = run.truth_at(t)
    eh = evaluation.wrap_array(np.array([p.yaw for p in ps]) - tyaw)
    var = np.array([p.cov[8] for p in ps])
    ex = np.array([p.x for p in ps]) - tx
    ey = np.array([p.y for p in ps]) - ty
    e2 = eh * eh
    total = float(np.sum(e2)) or 1.0
    rel = t - run.first_motion_t
    bins: list[tuple[float, float, float] | None] = []
    for i in range(n_bins):
        lo = evaluation.NO_CALIBRATION_GRACE_S + i * bin_s
        m = (rel >= lo) & (rel < lo + bin_s)
        if not m.any():
            bins.append(None)
            continue
        bins.append(
            (
                math.degrees(math.sqrt(float(np.mean(e2[m])))),
                math.degrees(math.sqrt(float(np.mean(var[m])))),
                float(np.sum(e2[m])) / total,
            )
        )
    # The truth's speed and yaw rate, by differences of its pose at the poses' times.
    dt = np.gradient(t)
    speed = np.hypot(np.gradient(tx), np.gradient(ty)) / dt
    rate = np.gradient(np.unwrap(tyaw)) / dt
    classes = {
        "standing": speed < STANDING_MPS,
        "straight": (speed >= STANDING_MPS) & (np.abs(rate) < ARC_RAD_S),
        "arc": (speed >= STANDING_MPS) & (np.abs(rate) >= ARC_RAD_S),
    }
    motion = {
        k: (
            math.degrees(math.sqrt(float(np.mean(e2[m])))) if m.any() else math.nan,
            float(m.mean()),
        )
        for k, m in classes.items()
    }
    ok = var > 0
    along = ex * np.cos(tyaw) + ey * np.sin(tyaw)
    across = -ex * np.sin(tyaw) + ey * np.cos(tyaw)
    return Timeline(
        run.scenario.name,
        run.scenario.seed,
        math.degrees(math.sqrt(float(np.mean(e2)))),
        float(np.mean(e2[ok] / var[ok])) if ok.any() else math.nan,
        bins,
        motion,
        math.sqrt(float(np.mean(along * along))),
        math.sqrt(float(np.mean(across * across))),
    )


def run_one(
    name: str,
    seed: int,
    duration: float,
    overrides: dict[str, dict[str, object]],
    bin_s: float,
    n_bins: int,
) -> Timeline:
    run = simulate(presets.preset(name, seed=seed, duration_s=duration))
    res = evaluation.run_filter(run.frames, operator_config(run, overrides))
    out = timeline(run, res.poses, evaluation.scoring_start(run), bin_s, n_bins)
    out.preset = name
    return out


def _rms(xs: list[float]) -> float:
    return math.sqrt(sum(x * x for x in xs) / len(xs)) if xs else math.nan


def summary(rows: list[Timeline], n_bins: int) -> str:
    """One line per preset."""
    lines = []
    for name in dict.fromkeys(r.preset for r in rows):
        rs = [r for r in rows if r.preset == name]
        cells = []
        for i in range(n_bins):
            got = [b for r in rs if (b := r.bins[i]) is not None]
            if got:
                cells.append(
                    f"{_rms([b[0] for b in got]):5.1f}/{_rms([b[1] for b in got]):4.1f} "
                    f"({100 * sum(b[2] for b in got) / len(got):3.0f}%)"
                )
        # Each run with its first bin replaced by the mean square of its others.
        alt = []
        for r in rs:
            rest = [b[0] ** 2 for b in r.bins[1:] if b is not None]
            alt.append(math.sqrt(sum(rest) / len(rest)) if rest else r.heading_rmse)
        mot = " ".join(
            f"{k} {_rms([r.motion[k][0] for r in rs if math.isfinite(r.motion[k][0])]):4.1f}"
            for k in MOTIONS
        )
        lines.append(
            f"{name:<16} hdg {np.mean([r.heading_rmse for r in rs]):5.2f}  "
            f"if bin 1 = rest {np.mean(alt):5.2f}  NEES {np.mean([r.nees for r in rs]):4.2f} | "
            + " | ".join(cells)
            + f" | {mot} | along {np.mean([r.along_m for r in rs]):4.2f} "
            f"across {np.mean([r.across_m for r in rs]):4.2f} m"
        )
    return "\n".join(lines)


def per_seed(rows: list[Timeline]) -> str:
    lines = []
    for r in rows:
        cells = " ".join(
            "      —     " if b is None else f"{b[0]:5.1f}/{b[1]:4.1f}" for b in r.bins
        )
        mot = " ".join(f"{r.motion[k][0]:5.1f}" for k in MOTIONS)
        lines.append(
            f"{r.preset:<16} {r.seed:>5} {r.heading_rmse:6.2f} {r.nees:5.2f} | {cells} | "
            f"{mot} | {r.along_m:5.2f} {r.across_m:5.2f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", required=True)
    ap.add_argument("--seeds", nargs="+", default=["101", "202", "303"])
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--bin", type=float, default=60.0, help="bin width, seconds")
    ap.add_argument("--per-seed", action="store_true")
    ap.add_argument("--set", action="append", default=[], type=parse_override)
    args = ap.parse_args(argv)
    overrides: dict[str, dict[str, object]] = {}
    for section, key, value in args.set:
        overrides.setdefault(section, {})[key] = value
    n_bins = max(1, math.ceil((args.duration - evaluation.NO_CALIBRATION_GRACE_S) / args.bin))
    names = [n for p in args.presets for n in p.split(",") if n]
    rows = [
        run_one(n, s, args.duration, overrides, args.bin, n_bins)
        for n in names
        for s in parse_seeds(args.seeds)
    ]
    edges = [f"{evaluation.NO_CALIBRATION_GRACE_S + i * args.bin:.0f}" for i in range(n_bins)]
    print(
        "# per bin (s since the first motion, from " + ", ".join(edges) + "): heading error "
        "RMS / sigma RMS ° (share of the mean-square error); by true motion: RMS °"
    )
    print(summary(rows, n_bins))
    if args.per_seed:
        print(per_seed(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""Where a run's heading RMSE comes from: its episodes of large heading error.

    python tools/heading_episodes.py skid_2_0 7000 [--threshold 10] [--duration 300]
                                     [--set filter.spin_turn_sigma_frac=0 ...]

Replays one preset and seed as ``tools/evaluate.py`` does (the operator's config, then
the ``--set`` keys) and prints, for every stretch of the scored span with the heading
more than ``--threshold`` degrees off, its times (s from the run's start), the largest
error and the heading sigma then, its share of the run's squared heading error, the
yaw-rate scale at its start and end, and the route's segments it spans. A bad run is
usually one to three such episodes (docs/accuracy.md, "Spins").
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from evaluate import operator_config, parse_override  # noqa: E402

from msd700d.fusion.augmented import IK  # noqa: E402
from msd700d.pipeline import Pipeline  # noqa: E402
from msd700d.sim import evaluation, presets, simulate  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("preset", choices=list(presets.PRESETS))
    ap.add_argument("seed", type=int)
    ap.add_argument("--threshold", type=float, default=10.0, help="degrees (default 10)")
    ap.add_argument("--duration", type=float, default=300.0, help="robot seconds")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = ap.parse_args(argv)
    overrides: dict = {}
    for text in args.set:
        section, key, value = parse_override(text)
        overrides.setdefault(section, {})[key] = value
    run = simulate(presets.preset(args.preset, seed=args.seed, duration_s=args.duration))
    pipe = Pipeline(operator_config(run, overrides or None, None, False))
    est = pipe.estimator
    t0 = run.scenario.clock_start_s
    t_from = evaluation.scoring_start(run)
    bounds = np.cumsum([0.0] + [s.duration for s in run.route]) + t0
    kinds = [s.kind for s in run.route]
    rows: list[tuple[float, float, float, str, float]] = []
    for frame in run.frames:
        for p in pipe.feed(frame):
            if p.t < t_from:
                continue
            _, _, tyaw = run.truth_at(p.t)
            err = math.degrees(math.remainder(p.yaw - float(tyaw), 2 * math.pi))
            i = int(np.searchsorted(bounds, p.t, side="right")) - 1
            kind = kinds[i] if 0 <= i < len(kinds) else "-"
            rows.append((p.t - t0, err, math.degrees(math.sqrt(p.cov[8])), kind, est.ekf.s[IK]))
    if not rows:
        print("nothing scored")
        return 1
    t = np.array([r[0] for r in rows])
    e = np.array([r[1] for r in rows])
    dt = np.gradient(t) if len(t) > 1 else np.ones(1)
    total = float(np.sum(e * e * dt))
    rmse = math.sqrt(total / float(np.sum(dt)))
    print(
        f"{args.preset} {args.seed}: heading RMSE {rmse:.2f}° from {t[0]:.1f} s to "
        f"{t[-1]:.1f} s; true yaw-rate scale {1.0 / run.scenario.robot.skid_factor:.3f}"
    )
    bad = np.abs(e) > args.threshold
    i = 0
    while i < len(t):
        if not bad[i]:
            i += 1
            continue
        j = i
        while j < len(t) and bad[j]:
            j += 1
        span: list[str] = []
        for r in rows[i:j]:
            if not span or span[-1] != r[3]:
                span.append(r[3])
        k = i + int(np.argmax(np.abs(e[i:j])))
        share = float(np.sum(e[i:j] ** 2 * dt[i:j])) / total if total > 0 else 0.0
        print(
            f"  {t[i]:6.1f}-{t[j - 1]:6.1f} s  max {e[k]:7.1f}° (sigma {rows[k][2]:5.1f}°)  "
            f"share {100 * share:3.0f} %  k {rows[i][4]:.2f}->{rows[j - 1][4]:.2f}  "
            f"{' > '.join(span)}"
        )
        i = j
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

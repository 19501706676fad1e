#!/usr/bin/env python3
"""Does ``msd700d tune`` hold up? Tune on one simulated log, score on others.

    python tools/tune_check.py [--tune-seed 1] [--seeds 2 3 4 5 6 7] [--duration 420]
                               [--white 0.3] [--wander 2.5] [--tau 120]
                               [--objective holdout] [--jobs 2] [--max-evals 1500]

A receiver far from the defaults (low white noise, strong slow wander) on the nominal
robot: ``msd700d tune`` runs on the log of ``--tune-seed`` (the real command, through
its CLI, timed: wall and CPU), then every other seed's log is replayed with the base
config (the operator's: datum only), the tuned one, and one with the receiver's true
parameters written in by hand, and each fused track is scored against the ground truth
as fused RMSE / oracle RMSE (``msd700d.evaluation.oracle_errors``: the information
limit of these fixes), after the calibration.
"""

from __future__ import annotations

import argparse
import io
import math
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from msd700d import config  # noqa: E402
from msd700d.commands import cli  # noqa: E402
from msd700d.commands.replay import replay_frames  # noqa: E402
from msd700d.sim import evaluation, presets, simulate, write_log  # noqa: E402
from msd700d.sim.model import Scenario  # noqa: E402


def scenario(seed: int, args: argparse.Namespace) -> Scenario:
    if args.preset:
        return presets.preset(args.preset, seed=seed, duration_s=args.duration)
    sc = presets.nominal(seed, args.duration)
    gps = replace(
        sc.gps, white_sigma_m=args.white, wander_sigma_m=args.wander, wander_tau_s=args.tau
    )
    return replace(sc, name="slow_wander", gps=gps)


def base_toml(sc: Scenario) -> str:
    lat, lon, alt = sc.datum
    return (
        "# The operator's config for the simulated robot: the datum, nothing tuned.\n"
        f"[datum]\nlat = {lat!r}\nlon = {lon!r}\nalt = {alt!r}\n"
    )


def true_values(sc: Scenario) -> dict[str, dict[str, float]]:
    """The receiver's own parameters, as an engineer with its datasheet would write them
    (the simulated HDOP is about 1, so uere_m is the total per-axis sigma)."""
    g = sc.gps
    total2 = g.white_sigma_m**2 + g.wander_sigma_m**2
    return {
        "gps": {
            "uere_m": math.sqrt(total2),
            "bias_fraction": g.wander_sigma_m**2 / total2,
            "bias_tau_s": g.wander_tau_s,
        }
    }


def score_seed(seed: int, args: argparse.Namespace, tuned_path: str) -> dict[str, float]:
    run = simulate(scenario(seed, args))
    t_from = run.calibration["finish"] + 1.0
    oracle = evaluation.oracle_errors(run, t_from).rmse
    datum = {"datum": run.datum_section()}
    cfgs = {
        "base": config.from_dict(datum),
        "tuned": replace(config.load(tuned_path), datum=config.from_dict(datum).datum),
        "true": config.from_dict({**datum, **true_values(run.scenario)}),
    }
    out = {"oracle": oracle}
    for name, cfg in cfgs.items():
        poses = replay_frames(run.frames, cfg, keep=True).poses
        out[name] = evaluation.pose_errors(name, run, poses, t_from).rmse
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tune-seed", type=int, default=1)
    ap.add_argument("--seeds", type=int, nargs="+", default=[2, 3, 4, 5, 6, 7])
    ap.add_argument("--duration", type=float, default=420.0, help="seconds per log (7 min)")
    ap.add_argument("--preset", help="a simulator preset instead of --white/--wander/--tau")
    ap.add_argument("--white", type=float, default=0.3, help="receiver white noise (m)")
    ap.add_argument("--wander", type=float, default=2.5, help="receiver wander sigma (m)")
    ap.add_argument("--tau", type=float, default=120.0, help="receiver wander time (s)")
    ap.add_argument("--objective", default="holdout")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--max-evals", type=int, default=1500)
    ap.add_argument("--keys", help="passed to msd700d tune --keys")
    ap.add_argument("--tune-args", default="", help="more msd700d tune options, one string")
    ap.add_argument("--keep", metavar="DIR", help="keep the log and configs here")
    args = ap.parse_args(argv)

    tmp = Path(args.keep or tempfile.mkdtemp(prefix="tune-check-"))
    tmp.mkdir(parents=True, exist_ok=True)
    run = simulate(scenario(args.tune_seed, args))
    log, base, tuned = tmp / "tune.log", tmp / "base.toml", tmp / "tuned.toml"
    write_log(run, log)
    base.write_text(base_toml(run.scenario), encoding="utf-8")
    print(f"# receiver: {run.scenario.gps}")
    print(f"# tune on seed {args.tune_seed} ({args.duration:g} s), objective {args.objective}")
    wall0, cpu0 = time.monotonic(), time.process_time()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    text, errs = io.StringIO(), io.StringIO()
    with redirect_stdout(text), redirect_stderr(errs):
        rc = cli.main(
            [
                "tune",
                str(log),
                "--config",
                str(base),
                "--out",
                str(tuned),
                "--jobs",
                str(args.jobs),
                "--objective",
                args.objective,
                "--max-evals",
                str(args.max_evals),
                "--quiet",
                *(["--keys", args.keys] if args.keys else []),
                *args.tune_args.split(),
            ]
        )
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.monotonic() - wall0
    cpu = time.process_time() - cpu0 + (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    sys.stdout.write(text.getvalue())
    if rc != 0:
        sys.stdout.write(errs.getvalue())
        return rc
    print(f"# tune: {wall:.1f} s wall, {cpu:.1f} s CPU (all processes), {args.jobs} jobs")

    with ProcessPoolExecutor(max_workers=args.jobs) as ex:
        rows = list(
            ex.map(score_seed, args.seeds, [args] * len(args.seeds), [str(tuned)] * len(args.seeds))
        )
    print(
        f"{'seed':>5} {'oracle m':>9} {'base':>7} {'tuned':>7} {'true':>7}"
        "   (fused RMSE / oracle RMSE)"
    )
    for seed, r in zip(args.seeds, rows, strict=True):
        o = r["oracle"]
        print(f"{seed:>5} {o:9.3f} {r['base'] / o:7.3f} {r['tuned'] / o:7.3f} {r['true'] / o:7.3f}")
    means = {
        k: float(np.mean([r[k] / r["oracle"] for r in rows])) for k in ("base", "tuned", "true")
    }
    print(
        f"{'mean':>5} {'':>9} {means['base']:7.3f} {means['tuned']:7.3f} {means['true']:7.3f}"
        f"   tuned vs base: {100 * (1 - means['tuned'] / means['base']):+.1f} % better"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

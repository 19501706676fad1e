#!/usr/bin/env python3
"""Does ``msd700d tune`` hold up? Tune on one simulated log, score on others.

    python tools/tune_check.py [--tune-seeds 1 2 3] [--seeds 11 12 13 14 15 16]
                               [--duration 420] [--preset slow_wander]
                               [--objectives innovations holdout] [--jobs 2]
                               [--keys K1,K2] [--tune-args "--horizon 30 ..."] [-v]

A receiver far from the defaults (the ``slow_wander`` preset: white 0.3 m, wander 2.5 m
with τ 120 s) on the nominal robot. For each objective and each tune seed,
``msd700d tune`` runs on that seed's 7-minute log (the real command through its CLI,
timed: wall and the CPU of all its processes); then the logs of the other seeds are
replayed with the tuned config and each fused track is scored against the ground truth
as fused RMSE / oracle RMSE (``msd700d.sim.evaluation.oracle_errors``: the information
limit of these fixes), after the calibration, next to the base config (the operator's:
the datum only) and a config with the receiver's true parameters written in by hand.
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


def score_seed(
    seed: int, args: argparse.Namespace, tuned_path: str | None = None
) -> dict[str, float]:
    run = simulate(scenario(seed, args))
    t_from = run.calibration["finish"] + 1.0
    oracle = evaluation.oracle_errors(run, t_from).rmse
    datum = {"datum": run.datum_section()}
    if tuned_path:
        cfgs = {"tuned": replace(config.load(tuned_path), datum=config.from_dict(datum).datum)}
    else:
        cfgs = {
            "base": config.from_dict(datum),
            "true": config.from_dict({**datum, **true_values(run.scenario)}),
        }
    out = {"oracle": oracle}
    for name, cfg in cfgs.items():
        poses = replay_frames(run.frames, cfg, keep=True).poses
        out[name] = evaluation.pose_errors(name, run, poses, t_from).rmse
    return out


def tune_once(
    seeds: list[int], objective: str, args: argparse.Namespace, tmp: Path
) -> tuple[Path, float, float, str]:
    """Run ``msd700d tune`` (the CLI) on the logs of ``seeds``; (tuned config, wall s,
    CPU s of all processes, its report)."""
    stem = f"seed{'+'.join(map(str, seeds))}-{objective}"
    base, tuned = tmp / "base.toml", tmp / f"{stem}.toml"
    logs = []
    for seed in seeds:
        run = simulate(scenario(seed, args))
        logs.append(str(tmp / f"seed{seed}.log"))
        write_log(run, logs[-1])
    base.write_text(base_toml(run.scenario), encoding="utf-8")
    wall0, cpu0 = time.monotonic(), time.process_time()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    text, errs = io.StringIO(), io.StringIO()
    argv = ["tune", *logs, "--config", str(base), "--out", str(tuned)]
    argv += ["--jobs", str(args.jobs), "--objective", objective, "--quiet"]
    argv += ["--max-evals", str(args.max_evals)]
    argv += (["--keys", args.keys] if args.keys else []) + args.tune_args.split()
    with redirect_stdout(text), redirect_stderr(errs):
        rc = cli.main(argv)
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.monotonic() - wall0
    cpu = time.process_time() - cpu0 + (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    if rc != 0:
        raise SystemExit(f"msd700d tune failed: {errs.getvalue()}")
    return tuned, wall, cpu, text.getvalue()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tune-seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13, 14, 15, 16])
    ap.add_argument("--duration", type=float, default=420.0, help="seconds per log (7 min)")
    ap.add_argument(
        "--preset",
        default="slow_wander",
        help="the simulator preset ('' for --white/--wander/--tau)",
    )
    ap.add_argument("--white", type=float, default=0.3, help="receiver white noise (m)")
    ap.add_argument("--wander", type=float, default=2.5, help="receiver wander sigma (m)")
    ap.add_argument("--tau", type=float, default=120.0, help="receiver wander time (s)")
    ap.add_argument("--objectives", nargs="+", default=["innovations", "holdout"])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--max-evals", type=int, default=1500)
    ap.add_argument("--keys", help="passed to msd700d tune --keys")
    ap.add_argument("--tune-args", default="", help="more msd700d tune options, one string")
    ap.add_argument(
        "--joint", action="store_true", help="one tune on all the tune seeds' logs at once"
    )
    ap.add_argument("--verbose", "-v", action="store_true", help="print each tune's report")
    ap.add_argument("--keep", metavar="DIR", help="keep the logs and configs here")
    args = ap.parse_args(argv)

    tmp = Path(args.keep or tempfile.mkdtemp(prefix="tune-check-"))
    tmp.mkdir(parents=True, exist_ok=True)
    print(f"# receiver: {scenario(0, args).gps}")
    print(
        f"# tuned on seeds {args.tune_seeds} ({args.duration:g} s each), scored on seeds "
        f"{args.seeds}: fused RMSE / oracle RMSE after the calibration, mean over seeds"
    )
    with ProcessPoolExecutor(max_workers=args.jobs) as ex:
        fixed = list(ex.map(score_seed, args.seeds, [args] * len(args.seeds)))
    base = float(np.mean([r["base"] / r["oracle"] for r in fixed]))
    true = float(np.mean([r["true"] / r["oracle"] for r in fixed]))
    print(f"{'config':<28} {'fused/oracle':>12} {'vs base':>8} {'tune wall s':>11} {'CPU s':>7}")
    print(f"{'base (datum only)':<28} {base:12.3f}")
    print(f"{'true receiver, by hand':<28} {true:12.3f} {100 * (1 - true / base):+7.1f}%")
    for objective in args.objectives:
        results = []
        groups = [args.tune_seeds] if args.joint else [[s] for s in args.tune_seeds]
        for seeds in groups:
            tuned, wall, cpu, report = tune_once(seeds, objective, args, tmp)
            if args.verbose:
                print(report)
            with ProcessPoolExecutor(max_workers=args.jobs) as ex:
                n = len(args.seeds)
                rows = list(ex.map(score_seed, args.seeds, [args] * n, [str(tuned)] * n))
            ratio = float(np.mean([r["tuned"] / r["oracle"] for r in rows]))
            results.append(ratio)
            name = f"tuned, {objective}, seed {'+'.join(map(str, seeds))}"
            print(
                f"{name:<28} {ratio:12.3f} {100 * (1 - ratio / base):+7.1f}% "
                f"{wall:11.1f} {cpu:7.1f}",
                flush=True,
            )
        mean = float(np.mean(results))
        print(f"{'  mean of the tunes':<28} {mean:12.3f} {100 * (1 - mean / base):+7.1f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

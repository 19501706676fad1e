#!/usr/bin/env python3
"""Accuracy of the fused pose against ground truth on the simulated scenarios (issue 5).

    python tools/evaluate.py [--seeds 101 102 103] [--duration 300] [--presets ...]
                             [--set heading_aiding.chord_enabled=false ...]

For every preset and seed: simulate the run, feed its frames through ``msd700d replay``'s
code path (the daemon's decoders and estimator) with the config an operator would write
for that robot (datum; for ``latency`` the antenna offset 0.35 m and the fix delay
0.35 s), and score, after the calibration has finished:

- the fused pose (position RMSE / p95 / max, heading RMSE),
- the raw GPS fixes (against the true antenna position at their epoch),
- the research document's filter (tools/document_ekf.py) on the same frames,

plus per-scenario extras: the worst fused error inside a GPS outage, and how far a
multipath jump moves the estimate (the largest rise of the fused error from the jump's
start until 3 s after its end). Rows are means over the seeds (max: the largest).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from document_ekf import run_document_ekf  # noqa: E402

from msd700d import config  # noqa: E402
from msd700d.commands.replay import replay_frames  # noqa: E402
from msd700d.sim import SimRun, evaluation, presets, simulate  # noqa: E402

DEFAULT_SEEDS = (101, 202, 303)


@dataclass
class Result:
    preset: str
    seed: int
    fused: evaluation.Errors
    gps: evaluation.Errors
    doc: evaluation.Errors
    oracle: evaluation.Errors
    outage_max: float | None = None
    multipath_shift: float | None = None
    counters: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0


def operator_config(run: SimRun, overrides: dict | None = None) -> config.Config:
    """The config an operator would write for the simulated robot."""
    data: dict = {"datum": run.datum_section()}
    sc = run.scenario
    if sc.robot.gps_offset_m:
        data["robot"] = {"gps_offset_m": sc.robot.gps_offset_m}
    if sc.name == "latency":
        data["gps"] = {"delay_s": sc.gps.latency_s}
    for sec, kv in (overrides or {}).items():  # "noise.after" → data["noise"]["after"]
        node = data
        for part in sec.split("."):
            node = node.setdefault(part, {})
        node.update(kv)
    return config.from_dict(data)


def parse_override(text: str) -> tuple[str, str, object]:
    """``section.key=value`` (value in TOML: 1.5, true, "text") → (section, key, value)."""
    name, sep, value = text.partition("=")
    section, dot, key = name.strip().rpartition(".")
    if not sep or not dot or not section or not key:
        raise argparse.ArgumentTypeError(f"expected SECTION.KEY=VALUE, got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError as e:
        raise argparse.ArgumentTypeError(f"bad value in {text!r}: {e}") from None
    return section, key, parsed


def _fused_error_series(run: SimRun, poses: list, t_from: float) -> tuple[np.ndarray, np.ndarray]:
    ps = [p for p in poses if p.t >= t_from]
    t = np.array([p.t for p in ps])
    tx, ty, _ = run.truth_at(t)
    return t, np.hypot(np.array([p.x for p in ps]) - tx, np.array([p.y for p in ps]) - ty)


def _multipath_shift(run: SimRun, cfg: config.Config, poses: list, t_from: float) -> float | None:
    """How far the multipath jumps moved the estimate: the largest distance between the
    fused track and the track of the run's jump-free twin (the same scenario with
    ``multipath_jumps = 0``, which shares every other error), after ``t_from``. This
    counts everything the jumps cause — the bad fixes that get through the gate, and the
    weight the next good fixes get because the bad ones were refused."""
    sc = run.scenario
    if not sc.gps.multipath_jumps:
        return None
    twin = simulate(replace(sc, gps=replace(sc.gps, multipath_jumps=0)))
    other = replay_frames(twin.frames, cfg, keep=True).poses
    if len(other) != len(poses):  # the same odometry frames give the same poses
        raise RuntimeError(f"twin run has {len(other)} poses, not {len(poses)}")
    return max(
        (
            math.hypot(a.x - b.x, a.y - b.y)
            for a, b in zip(poses, other, strict=True)
            if a.t >= t_from
        ),
        default=0.0,
    )


def _outage_max(run: SimRun, t: np.ndarray, err: np.ndarray) -> float | None:
    wins = run.scenario.gps.outages
    if not wins:
        return None
    c0 = run.scenario.clock_start_s
    worst = 0.0
    for a, b in wins:
        m = (t >= c0 + a) & (t <= c0 + b + 1.0)
        if m.any():
            worst = max(worst, float(err[m].max()))
    return worst


def evaluate_one(name: str, seed: int, duration: float, overrides: dict | None = None) -> Result:
    t0 = time.perf_counter()
    run = simulate(presets.preset(name, seed=seed, duration_s=duration))
    cfg = operator_config(run, overrides)
    res = replay_frames(run.frames, cfg, keep=True)
    finish = run.calibration.get("finish", run.frames[0].t)
    t_from = finish + 1.0
    fused = evaluation.pose_errors("fused (msd700d)", run, res.poses, t_from)
    gps = evaluation.gps_errors(run, t_from)
    doc_track = run_document_ekf(run.frames, run.datum, gps_offset=cfg.robot.gps_offset_m)
    m = doc_track.t >= t_from
    doc = evaluation.track_errors(
        "document EKF", run, doc_track.t[m], doc_track.x[m], doc_track.y[m], doc_track.yaw[m]
    )
    t, err = _fused_error_series(run, res.poses, t_from)
    return Result(
        name,
        seed,
        fused,
        gps,
        doc,
        evaluation.oracle_errors(run, t_from),
        outage_max=_outage_max(run, t, err),
        multipath_shift=_multipath_shift(run, cfg, res.poses, t_from),
        counters=res.estimator.get("counters", {}),
        seconds=time.perf_counter() - t0,
    )


def _mean(xs: list[float]) -> float:
    return float(np.mean(xs)) if xs else math.nan


def _fmt(v: float | None, w: int = 6, p: int = 2) -> str:
    return f"{'—':>{w}}" if v is None or not math.isfinite(v) else f"{v:{w}.{p}f}"


def table(results: list[Result], names: list[str]) -> str:
    head = (
        f"{'scenario':<11} | {'fused RMSE':>10} {'p95':>6} {'max':>6} {'hdg°':>6} | "
        f"{'GPS RMSE':>8} {'p95':>6} {'max':>6} | {'doc RMSE':>8} {'p95':>6} {'max':>6} "
        f"{'hdg°':>6} | {'fused/GPS':>9} {'oracle/GPS':>10} | {'extra':<22}"
    )
    lines = [head, "-" * len(head)]
    for name in names:
        rs = [r for r in results if r.preset == name]
        if not rs:
            continue
        f_rmse = _mean([r.fused.rmse for r in rs])
        g_rmse = _mean([r.gps.rmse for r in rs])
        extra = ""
        om = [r.outage_max for r in rs if r.outage_max is not None]
        mp = [r.multipath_shift for r in rs if r.multipath_shift is not None]
        if om:
            extra = f"outage worst {max(om):.2f} m"
        if mp:
            extra = f"jump moves est. {max(mp):.2f} m"
        lines.append(
            f"{name:<11} | {f_rmse:10.2f} {_fmt(_mean([r.fused.p95 for r in rs]))} "
            f"{_fmt(max(r.fused.max for r in rs))} "
            f"{_fmt(_mean([r.fused.heading_rmse_deg or math.nan for r in rs]))} | "
            f"{g_rmse:8.2f} {_fmt(_mean([r.gps.p95 for r in rs]))} "
            f"{_fmt(max(r.gps.max for r in rs))} | "
            f"{_mean([r.doc.rmse for r in rs]):8.2f} {_fmt(_mean([r.doc.p95 for r in rs]))} "
            f"{_fmt(max(r.doc.max for r in rs))} "
            f"{_fmt(_mean([r.doc.heading_rmse_deg or math.nan for r in rs]))} | "
            f"{f_rmse / g_rmse:9.2f} {_mean([r.oracle.rmse for r in rs]) / g_rmse:10.2f} | "
            f"{extra:<22}"
        )
    return "\n".join(lines)


def per_seed(results: list[Result]) -> str:
    lines = [
        f"{'scenario':<11} {'seed':>5} {'fused':>6} {'hdg°':>6} {'GPS':>6} {'doc':>6} "
        f"{'doc hdg°':>8} {'oracle':>6} {'rejected':>8} {'resets':>6} {'course':>6} "
        f"{'chord':>5} {'outage':>6} {'jump':>5}"
    ]
    for r in results:
        c = r.counters
        lines.append(
            f"{r.preset:<11} {r.seed:>5} {r.fused.rmse:6.2f} "
            f"{_fmt(r.fused.heading_rmse_deg)} {r.gps.rmse:6.2f} {r.doc.rmse:6.2f} "
            f"{_fmt(r.doc.heading_rmse_deg, 8)} {r.oracle.rmse:6.2f} "
            f"{c.get('fixes_rejected', 0):8d} "
            f"{c.get('position_resets', 0):6d} {c.get('course_used', 0):6d} "
            f"{c.get('chord_used', 0):5d} {_fmt(r.outage_max)} {_fmt(r.multipath_shift, 5)}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    ap.add_argument("--duration", type=float, default=300.0, help="robot seconds per run")
    ap.add_argument("--presets", nargs="+", default=list(presets.PRESETS))
    ap.add_argument("--per-seed", action="store_true", help="also print one row per run")
    ap.add_argument("--jobs", type=int, default=0, help="worker processes (0: one per CPU)")
    ap.add_argument(
        "--set",
        type=parse_override,
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config key for every run (TOML value), e.g. gps.uere_m=2.5",
    )
    args = ap.parse_args(argv)
    overrides: dict[str, dict] = {}
    for section, key, value in args.set:
        overrides.setdefault(section, {})[key] = value
    jobs = [(p, s) for p in args.presets for s in args.seeds]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs or None) as ex:
        futs = [ex.submit(evaluate_one, p, s, args.duration, overrides or None) for p, s in jobs]
        results = [f.result() for f in futs]
    print(
        f"# {len(args.seeds)} seeds ({' '.join(map(str, args.seeds))}), {args.duration:g} s "
        f"each; errors in metres after the calibration, means over seeds (max: largest)"
    )
    for section, key, value in args.set:
        print(f"# {section}.{key} = {value!r}")
    print(table(results, args.presets))
    if args.per_seed:
        print()
        print(per_seed(results))
    print(f"# {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

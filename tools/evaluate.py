#!/usr/bin/env python3
"""Accuracy of the fused pose against ground truth on the simulated scenarios.

    python tools/evaluate.py [--seeds 101 102 103 | --seeds 3000-3011] [--duration 300]
                             [--presets nominal,random ...] [--config EXTRA.toml]
                             [--set heading_aiding.chord_enabled=false ...]
                             [--jobs N] [--no-doc] [--per-seed]

For every preset and seed: simulate the run, feed its frames through ``msd700d replay``'s
code path (the daemon's decoders and estimator) with the config an operator would write
for that robot (the datum, the antenna offset, and what the scenario says an operator
measures: ``gps.delay_s`` for ``latency``, ``rtk`` and ``random``), then EXTRA.toml
(``--config``, or the file named by ``MSD700D_EVAL_CONFIG``) merged over it and the
``--set`` keys over that, and score from 1 s after the A→B calibration has finished (60 s
after the first motion in runs without the manoeuvre):

- the fused pose (position RMSE / p95 / max, heading RMSE),
- the raw GPS fixes (against the true antenna position at their epoch),
- the oracle: the information limit for this run's receiver (its drawn model for
  ``random``),
- the research document's filter (tools/document_ekf.py) on the same frames,

plus per-scenario extras: the worst fused error inside a GPS outage, and how far a
multipath jump moves the estimate. The second table is the robustness scoreboard: fused
/ oracle, the runs worse than raw GPS, the worst 30 s window of fused against GPS, NEES
of position and heading and NIS of the fixes against the 95 % χ² band of a mean over the
seeds, and the calibration's error against its sigma. Rows are means over the seeds
(max: the largest).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import tomllib
from collections.abc import Iterator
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
CONFIG_ENV = "MSD700D_EVAL_CONFIG"


@dataclass
class Result:
    preset: str
    seed: int
    fused: evaluation.Errors
    gps: evaluation.Errors
    doc: evaluation.Errors | None
    oracle: evaluation.Errors
    outage_max: float | None = None
    multipath_shift: float | None = None
    counters: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    consistency: evaluation.Consistency | None = None
    worst_window: float | None = None
    calibration: evaluation.CalibrationCheck | None = None
    calibration_refused: bool = False
    scored_from_s: float = 0.0

    @property
    def worse_than_gps(self) -> bool:
        return self.fused.rmse > self.gps.rmse


def _merge(base: dict, extra: dict) -> dict:
    """``extra`` merged over ``base``, tables recursively."""
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def operator_sections(run: SimRun) -> dict:
    """The config tables an operator would write for the simulated robot."""
    sc = run.scenario
    data: dict = {"datum": run.datum_section()}
    if sc.robot.gps_offset_m:
        data["robot"] = {"gps_offset_m": sc.robot.gps_offset_m}
    for section, key, value in sc.operator:
        data.setdefault(section, {})[key] = value
    return data


def _median_hdop(run: SimRun) -> float:
    """The median HDOP of the run's GGA sentences (what ``gps.uere_m`` multiplies)."""
    hdops = []
    for fr in run.stream("gps"):
        for line in fr.payload.split(b"\n"):
            fields = line.split(b",")
            if line[3:6] == b"GGA" and len(fields) > 8 and fields[8]:
                hdops.append(float(fields[8]))
    return float(np.median(hdops)) if hdops else 1.0


def true_model_sections(run: SimRun) -> dict:
    """Config tables that tell the filter the simulator's true error model, where a key
    can say it: the receiver's white / wander split, wander time constant and latency
    (the receiver model not learnt), the encoders' noise (no speed-proportional part, no
    extra yaw-rate noise unless the robot slips), the yaw-rate scale 1 / skid, and the
    speed scale and wheel asymmetry fixed when they are exact (no key sets their start,
    so a robot with either keeps learning it). The bound a causal filter with the right
    model reaches; the oracle is told the true motion besides."""
    sc = run.scenario
    g, o, r = sc.gps, sc.odo, sc.robot
    total = math.hypot(g.white_sigma_m, g.wander_sigma_m)
    slips = r.slip_probability > 0
    filt: dict = {"yaw_rate_scale": 1.0 / r.skid_factor, "yaw_rate_scale_sigma": 0.0}
    if r.scale_err == 0.0:
        filt["speed_scale_sigma"] = 0.0
    if r.wheel_asymmetry == 0.0:
        filt.update(wheel_asymmetry_sigma=0.0, wheel_asymmetry_course_sigma=0.0)
    if slips:  # the skid varies in a slip burst: the scale must be free to follow
        del filt["yaw_rate_scale_sigma"]
    noise = {
        # Per-sample white noise on each wheel, as the filter's 1-s averaged sigma.
        "wheel_sigma_mps": o.noise_mps / math.sqrt(o.rate_hz),
        "wheel_sigma_frac": 0.0,
        "yaw_rate_density": 1e-9,
    }
    if not slips:
        noise["yaw_rate_frac"] = 0.0
    if o.yaw_rate_bias_rad_s:  # a bias is no state of the filter: its noise must cover it
        del noise["yaw_rate_density"]
    return {
        "gps": {
            "delay_s": g.latency_s,
            "uere_m": total / _median_hdop(run),
            "bias_fraction": g.wander_sigma_m**2 / total**2,
            "bias_tau_s": g.wander_tau_s,
        },
        "receiver_model": {"enabled": False},
        "noise": {"after": noise},
        "filter": filt,
        "heading_aiding": {"speed_sigma_mps": g.speed_sigma_mps},
    }


def operator_config(
    run: SimRun,
    overrides: dict | None = None,
    extra: dict | None = None,
    true_model: bool = False,
) -> config.Config:
    """The operator's config, the simulator's true error model over it if asked
    (``true_model``), ``extra`` (a TOML file's tables) merged over that, then the
    ``--set`` overrides ({"noise.after": {"key": value}})."""
    data = operator_sections(run)
    if true_model:
        data = _merge(data, true_model_sections(run))
    data = _merge(data, extra or {})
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


def evaluate_one(
    name: str,
    seed: int,
    duration: float,
    overrides: dict | None = None,
    extra: dict | None = None,
    doc: bool = True,
    true_model: bool = False,
) -> Result:
    t0 = time.perf_counter()
    run = simulate(presets.preset(name, seed=seed, duration_s=duration))
    cfg = operator_config(run, overrides, extra, true_model)
    res = evaluation.run_filter(run.frames, cfg)
    t_from = evaluation.scoring_start(run)
    fused = evaluation.pose_errors("fused (msd700d)", run, res.poses, t_from)
    gps = evaluation.gps_errors(run, t_from)
    doc_err = None
    if doc:
        doc_track = run_document_ekf(run.frames, run.datum, gps_offset=cfg.robot.gps_offset_m)
        m = doc_track.t >= t_from
        doc_err = evaluation.track_errors(
            "document EKF", run, doc_track.t[m], doc_track.x[m], doc_track.y[m], doc_track.yaw[m]
        )
    t, err = _fused_error_series(run, res.poses, t_from)
    window_from = max(t_from, run.first_motion_t + evaluation.NO_CALIBRATION_GRACE_S)
    return Result(
        name,
        seed,
        fused,
        gps,
        doc_err,
        evaluation.oracle_errors(run, t_from),
        outage_max=_outage_max(run, t, err),
        multipath_shift=_multipath_shift(run, cfg, res.poses, t_from),
        counters=res.status.get("counters", {}),
        seconds=time.perf_counter() - t0,
        consistency=evaluation.consistency(run, res, t_from),
        worst_window=evaluation.worst_window(run, res.poses, window_from),
        calibration=evaluation.calibration_check(run, res),
        calibration_refused=res.calibration_error is not None,
        scored_from_s=t_from - run.scenario.clock_start_s,
    )


def _mean(xs: list[float]) -> float:
    return float(np.mean(xs)) if xs else math.nan


def _fmt(v: float | None, w: int = 6, p: int = 2) -> str:
    return f"{'—':>{w}}" if v is None or not math.isfinite(v) else f"{v:{w}.{p}f}"


def _groups(results: list[Result], names: list[str]) -> Iterator[tuple[str, list[Result]]]:
    """Each preset with its runs, in the order of ``names`` (presets without runs left out)."""
    for name in names:
        rs = [r for r in results if r.preset == name]
        if rs:
            yield name, rs


def _doc(rs: list[Result], f) -> list[float]:
    return [f(r.doc) for r in rs if r.doc is not None]


def table(results: list[Result], names: list[str]) -> str:
    head = (
        f"{'scenario':<15} | {'fused RMSE':>10} {'p95':>6} {'max':>6} {'hdg°':>6} | "
        f"{'GPS RMSE':>8} {'p95':>6} {'max':>6} | {'doc RMSE':>8} {'p95':>6} {'max':>6} "
        f"{'hdg°':>6} | {'fused/GPS':>9} {'oracle/GPS':>10} | {'extra':<22}"
    )
    lines = [head, "-" * len(head)]
    for name, rs in _groups(results, names):
        f_rmse = _mean([r.fused.rmse for r in rs])
        g_rmse = _mean([r.gps.rmse for r in rs])
        extra = ""
        om = [r.outage_max for r in rs if r.outage_max is not None]
        mp = [r.multipath_shift for r in rs if r.multipath_shift is not None]
        if om:
            extra = f"outage worst {max(om):.2f} m"
        if mp:
            extra = f"jump moves est. {max(mp):.2f} m"
        doc_max = _doc(rs, lambda d: d.max)
        lines.append(
            f"{name:<15} | {f_rmse:10.2f} {_fmt(_mean([r.fused.p95 for r in rs]))} "
            f"{_fmt(max(r.fused.max for r in rs))} "
            f"{_fmt(_mean([r.fused.heading_rmse_deg or math.nan for r in rs]))} | "
            f"{g_rmse:8.2f} {_fmt(_mean([r.gps.p95 for r in rs]))} "
            f"{_fmt(max(r.gps.max for r in rs))} | "
            f"{_fmt(_mean(_doc(rs, lambda d: d.rmse)), 8)} "
            f"{_fmt(_mean(_doc(rs, lambda d: d.p95)))} "
            f"{_fmt(max(doc_max) if doc_max else None)} "
            f"{_fmt(_mean(_doc(rs, lambda d: d.heading_rmse_deg or math.nan)))} | "
            f"{f_rmse / g_rmse:9.2f} {_mean([r.oracle.rmse for r in rs]) / g_rmse:10.2f} | "
            f"{extra:<22}"
        )
    return "\n".join(lines)


def _band(dof: int, runs: int) -> str:
    lo, hi = evaluation.chi2_band(dof, runs)
    return f"{lo:.2f}–{hi:.2f}"


def _opt_mean(xs: list[float | None]) -> float | None:
    vals = [x for x in xs if x is not None and math.isfinite(x)]
    return _mean(vals) if vals else None


def robustness_table(results: list[Result], names: list[str]) -> str:
    """Fused against the oracle, runs worse than GPS, the worst 30 s window, NEES / NIS
    with their 95 % band for a mean over the seeds, and the calibration's honesty."""
    runs = max((sum(r.preset == n for r in results) for n in names), default=1)
    head = (
        f"{'scenario':<15} | {'fused':>6} {'oracle':>6} {'f/orac':>6} {'worst':>6} | {'hdg°':>6} "
        f"{'worst':>6} | {'>GPS':>5} {'w30 max':>7} | {'NEESpos':>7} {'NEEShdg':>7} "
        f"{'NISfix':>7} | {'cal ≤2σ':>8} {'|err|°':>6} {'σ°':>5}"
    )
    lines = [head, "-" * len(head)]
    for name, rs in _groups(results, names):
        f_rmse = _mean([r.fused.rmse for r in rs])
        o_rmse = _mean([r.oracle.rmse for r in rs])
        hdg = [r.fused.heading_rmse_deg for r in rs if r.fused.heading_rmse_deg is not None]
        w30 = [r.worst_window for r in rs if r.worst_window is not None]
        cons = [r.consistency for r in rs if r.consistency is not None]
        cals = [r.calibration for r in rs if r.calibration is not None]
        refused = sum(r.calibration_refused for r in rs)
        cal = "—"
        if cals or refused:
            cal = f"{sum(c.covered for c in cals)}/{len(cals)}" + (
                f" r{refused}" if refused else ""
            )
        lines.append(
            f"{name:<15} | {f_rmse:6.3f} {o_rmse:6.3f} {_fmt(f_rmse / o_rmse)} "
            f"{_fmt(max(r.fused.rmse / r.oracle.rmse for r in rs))} | "
            f"{_fmt(_mean(hdg) if hdg else None)} {_fmt(max(hdg) if hdg else None)} | "
            f"{sum(r.worse_than_gps for r in rs):>2}/{len(rs):<2} "
            f"{_fmt(max(w30) if w30 else None, 7)} | "
            f"{_fmt(_opt_mean([c.nees_pos for c in cons]), 7)} "
            f"{_fmt(_opt_mean([c.nees_heading for c in cons]), 7)} "
            f"{_fmt(_opt_mean([c.nis_fix for c in cons]), 7)} | "
            f"{cal:>8} {_fmt(_opt_mean([abs(c.error_deg) for c in cals]))} "
            f"{_fmt(_opt_mean([c.sigma_deg for c in cals]), 5)}"
        )
    lines.append(
        f"# f/orac = mean fused / mean oracle RMSE, its worst = the worst run's ratio; "
        f"95 % band of a mean over {runs} runs: NEES pos / NIS fix (2 dof) {_band(2, runs)}, "
        f"NEES hdg (1 dof) {_band(1, runs)}; >GPS = runs with fused RMSE above raw GPS; "
        f"w30 = worst 30 s window of fused / GPS RMSE from 60 s after the first motion; "
        f"cal = calibrations with |error| ≤ 2σ (r: refused)"
    )
    return "\n".join(lines)


def per_seed(results: list[Result]) -> str:
    lines = [
        f"{'scenario':<15} {'seed':>5} {'fused':>6} {'hdg°':>6} {'GPS':>6} {'doc':>6} "
        f"{'doc hdg°':>8} {'oracle':>6} {'f/orac':>6} {'>GPS':>4} {'w30':>5} "
        f"{'NEESp':>6} {'NEESh':>6} {'NISfix':>6} {'cal°':>6} {'calσ°':>5} "
        f"{'rejected':>8} {'resets':>6} {'course':>6} {'chord':>5} {'outage':>6} {'jump':>5}"
    ]
    for r in results:
        c = r.counters
        k = r.consistency
        cal = r.calibration
        lines.append(
            f"{r.preset:<15} {r.seed:>5} {r.fused.rmse:6.3f} "
            f"{_fmt(r.fused.heading_rmse_deg)} {r.gps.rmse:6.3f} "
            f"{_fmt(r.doc.rmse if r.doc else None)} "
            f"{_fmt(r.doc.heading_rmse_deg if r.doc else None, 8)} {r.oracle.rmse:6.3f} "
            f"{_fmt(r.fused.rmse / r.oracle.rmse)} {'yes' if r.worse_than_gps else '':>4} "
            f"{_fmt(r.worst_window, 5)} "
            f"{_fmt(k.nees_pos if k else None)} {_fmt(k.nees_heading if k else None)} "
            f"{_fmt(k.nis_fix if k else None)} "
            f"{_fmt(cal.error_deg if cal else None)} {_fmt(cal.sigma_deg if cal else None, 5)} "
            f"{c.get('fixes_rejected', 0):8d} "
            f"{c.get('position_resets', 0):6d} {c.get('course_used', 0):6d} "
            f"{c.get('chord_used', 0):5d} {_fmt(r.outage_max)} {_fmt(r.multipath_shift, 5)}"
        )
    return "\n".join(lines)


def parse_seeds(items: list[str]) -> list[int]:
    """Seeds as numbers, comma lists and ranges: ``101 202``, ``101,202``, ``3000-3011``."""
    seeds: list[int] = []
    for item in items:
        for part in filter(None, item.split(",")):
            a, dash, b = part.partition("-")
            try:
                seeds.extend(range(int(a), int(b) + 1) if dash else [int(a)])
            except ValueError:
                raise SystemExit(f"evaluate: bad seed {part!r} (expected N or A-B)") from None
    return seeds


def parse_presets(items: list[str]) -> list[str]:
    groups = {
        "all": list(presets.PRESETS),
        "base": list(presets.BASE_PRESETS),
        "worlds": list(presets.WORLD_PRESETS),
    }
    names = [g for item in items for n in item.split(",") if n for g in groups.get(n, [n])]
    unknown = [n for n in names if n not in presets.PRESETS]
    if unknown:
        raise SystemExit(
            f"evaluate: unknown preset(s) {unknown}; known: {', '.join(presets.PRESETS)}"
        )
    return names


def load_extra(path: str | None) -> dict:
    """The ``--config`` file's tables (checked as a config, so a typo fails at once)."""
    if not path:
        return {}
    with open(path, "rb") as f:
        data = tomllib.load(f)
    config.from_dict(_merge({"datum": {"lat": 0.0, "lon": 0.0}}, data))
    return data


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--seeds",
        nargs="+",
        default=[str(s) for s in DEFAULT_SEEDS],
        help="e.g. 101 202, 3000-3011",
    )
    ap.add_argument("--duration", type=float, default=300.0, help="robot seconds per run")
    ap.add_argument(
        "--presets",
        nargs="+",
        default=list(presets.BASE_PRESETS),
        help="names, space- or comma-separated; groups: 'base' (the default: the ten the "
        "defaults were chosen on), 'worlds' (the rest), 'all'",
    )
    ap.add_argument("--per-seed", action="store_true", help="also print one row per run")
    ap.add_argument("--jobs", type=int, default=0, help="worker processes (0: one per CPU)")
    ap.add_argument("--no-doc", action="store_true", help="skip the document's filter (faster)")
    ap.add_argument(
        "--true-model",
        action="store_true",
        help="tell the filter the simulator's true error model where a config key can say "
        "it (receiver, encoders, skid; see true_model_sections): a causal filter's bound",
    )
    ap.add_argument(
        "--config",
        default=os.environ.get(CONFIG_ENV) or None,
        metavar="EXTRA.toml",
        help=f"config tables merged over the operator's for every run (default ${CONFIG_ENV})",
    )
    ap.add_argument(
        "--set",
        type=parse_override,
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config key for every run (TOML value), e.g. gps.uere_m=2.5",
    )
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    names = parse_presets(args.presets)
    extra = load_extra(args.config)
    overrides: dict[str, dict] = {}
    for section, key, value in args.set:
        overrides.setdefault(section, {})[key] = value
    jobs = [(p, s) for p in names for s in seeds]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs or None) as ex:
        futs = [
            ex.submit(
                evaluate_one,
                p,
                s,
                args.duration,
                overrides or None,
                extra,
                not args.no_doc,
                args.true_model,
            )
            for p, s in jobs
        ]
        results = [f.result() for f in futs]
    print(
        f"# {len(seeds)} seeds ({' '.join(map(str, seeds))}), {args.duration:g} s "
        f"each; errors in metres from 1 s after the calibration (60 s after the first "
        f"motion without one), means over seeds (max: largest)"
    )
    if args.true_model:
        print("# the filter told the simulator's true error model (--true-model)")
    if args.config:
        print(f"# config merged over the operator's: {args.config}")
    for section, key, value in args.set:
        print(f"# {section}.{key} = {value!r}")
    print(table(results, names))
    print()
    print(robustness_table(results, names))
    if args.per_seed:
        print()
        print(per_seed(results))
    print(f"# {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``msd700d tune``: the noise settings from recorded logs, without ground truth.

    msd700d tune LOG [LOG ...] --config BASE.toml --out TUNED.toml [--keys K1,K2,...]
                 [--jobs N] [--objective holdout|innovations] [--max-evals N]
                 [--time-budget S] [--plot F.png]

The logs are decoded once per worker process; each trial config is replayed over every
log in a process pool and scored (``tuning.objective``); a CMA-ES (``tuning.cmaes``)
searches the keys in their transformed space (``tuning.keys``) until its search
distribution has shrunk below ``--tolerance``, the best value has stopped improving, or a
budget runs out. TUNED.toml is BASE with the tuned keys changed (``tuning.toml_edit``).
This module is the edge: files, processes, the clock, the terminal.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from .. import config as config_mod
from ..recording.rawlog import LogFormatError, parse_lines
from ..tuning import keys as keys_mod
from ..tuning import objective as obj
from ..tuning import wander
from ..tuning.cmaes import CmaEs
from ..tuning.toml_edit import TomlEditError, set_keys

# Below these a log cannot tell one noise setting from another.
MIN_SPAN_S = 60.0
MIN_FIXES = 20
MIN_ODOMETRY = 100
MIN_SCORED = 10


class Refusal(Exception):
    """The input cannot be tuned on; the message is the one line the user sees."""


def add_tune_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG", help="raw logs of one robot and receiver")
    p.add_argument("--config", "-c", help="the robot's config to start from (BASE.toml)")
    p.add_argument("--out", "-o", required=True, help="where to write the tuned config")
    p.add_argument(
        "--keys",
        help="comma-separated config keys to tune (default: the noise keys that matter)",
    )
    p.add_argument("--jobs", "-j", type=int, default=0, help="worker processes (0: all cores)")
    p.add_argument(
        "--objective",
        choices=obj.OBJECTIVES,
        default="innovations",
        help="one-step innovation likelihood (default) or held-out fix prediction",
    )
    p.add_argument(
        "--horizon", type=float, default=obj.Holdout.horizon_s, help="held-out GPS gap (s)"
    )
    p.add_argument(
        "--holdout-every",
        type=float,
        default=obj.Holdout.every_s,
        help="one held-out gap every this many seconds",
    )
    p.add_argument(
        "--folds",
        type=int,
        default=obj.Holdout.folds,
        help="held-out runs per trial, the gaps shifted so each part of the log is held out",
    )
    p.add_argument("--max-evals", type=int, default=1500, help="stop after this many trials")
    p.add_argument("--time-budget", type=float, default=0.0, help="stop after S seconds (0: none)")
    p.add_argument(
        "--tolerance",
        type=float,
        default=0.005,
        help="stop when the search spread is below this share of every key's range",
    )
    p.add_argument(
        "--no-ridge",
        action="store_true",
        help="keep the search's wander time constant (default: its profile's median)",
    )
    p.add_argument("--seed", type=int, default=0, help="the optimiser's random seed")
    p.add_argument("--plot", metavar="FILE.png", help="the objective over the trials")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")


# -- the worker side ------------------------------------------------------------------------

_DECODED: list[obj.Decoded] = []
_BASE: config_mod.Config | None = None
_SETTINGS: tuple[str, obj.Holdout] = ("holdout", obj.Holdout())


def read_log(path: str, cfg: config_mod.Config) -> obj.Decoded:
    with open(path, "rb") as f:
        return obj.decode_frames(parse_lines(f), cfg)


def _init_worker(
    paths: list[str], base: config_mod.Config, objective: str, holdout: obj.Holdout
) -> None:
    global _BASE, _SETTINGS
    _DECODED[:] = [read_log(p, base) for p in paths]
    _BASE = base
    _SETTINGS = (objective, holdout)


def _evaluate(i_log: int, values: dict[str, float], objective: str | None = None) -> obj.Score:
    assert _BASE is not None
    cfg = keys_mod.with_values(_BASE, values) if values else _BASE
    name, holdout = _SETTINGS
    return obj.score(_DECODED[i_log], cfg, objective or name, holdout)


class _InProcess(Executor):
    """--jobs 1: the same calls, without a pool."""

    def submit(self, fn, /, *args, **kwargs):  # type: ignore[no-untyped-def]
        from concurrent.futures import Future

        fut: Future[Any] = Future()
        fut.set_result(fn(*args, **kwargs))
        return fut


# -- the search -----------------------------------------------------------------------------


@dataclass
class Trace:
    values: list[float] = field(default_factory=list)  # every trial, in order
    best: list[float] = field(default_factory=list)  # best so far after each trial
    stop: str = ""


def _score_all(
    ex: Executor, n_logs: int, points: list[dict[str, float]], total: bool = False
) -> list[float]:
    """Each point's objective over all logs: the mean per scored fix, or the total."""
    futs = [[ex.submit(_evaluate, i, p) for i in range(n_logs)] for p in points]
    out = []
    for row in futs:
        scores = [f.result() for f in row]
        mean = obj.combine(scores)
        out.append(mean * sum(s.scored for s in scores) if total else mean)
    return out


def walk_ridge(
    ex: Executor, n_logs: int, best: dict[str, float], trace: Trace
) -> tuple[dict[str, float], str]:
    """Move the wander time constant to the median of its profile likelihood (see
    ``tuning.wander``); returns the new values and a line saying what was done."""
    sigma_key = wander.ridge_key(best)
    if sigma_key is None:
        return best, ""
    points = [p for t in wander.tau_grid() if (p := wander.ridge(best, sigma_key, t))]
    if not points:
        return best, ""
    totals = _score_all(ex, n_logs, points, total=True)
    trace.values.extend(float("nan") for _ in points)
    trace.best.extend(trace.best[-1:] * len(points))
    tau = wander.profile_median([p[wander.TAU] for p in points], totals)
    chosen = next(p for p in points if p[wander.TAU] == tau)
    lo = min(t for t in totals if math.isfinite(t))
    inside = [p[wander.TAU] for p, t in zip(points, totals, strict=True) if t - lo <= 2.0]
    note = (
        f"wander time constant: likelihood within 2 nats of its best from "
        f"{min(inside):g} s to {max(inside):g} s; the profile's median {tau:g} s "
        f"(the search's best was {best[wander.TAU]:g} s)"
    )
    return chosen, note


def search(
    ex: Executor,
    n_logs: int,
    keys: list[keys_mod.TunableKey],
    start: dict[str, float],
    base_value: float,
    args: argparse.Namespace,
    err: IO[str],
) -> tuple[dict[str, float], float, Trace]:
    x0 = np.array([k.to_unit(start[k.name]) for k in keys])
    es = CmaEs(x0, sigma=0.2, seed=args.seed)
    trace = Trace()
    best_f, best_vals = base_value, dict(start)
    t0 = time.monotonic()
    tty = err.isatty() and not args.quiet
    stall = 0
    while True:
        cands = es.ask()
        points = [
            {k.name: k.from_unit(float(u)) for k, u in zip(keys, c, strict=True)} for c in cands
        ]
        values = _score_all(ex, n_logs, points)
        es.tell(values)
        improved = False
        for p, v in zip(points, values, strict=True):
            trace.values.append(v)
            if v < best_f - 1e-9:
                improved = improved or v < best_f - 1e-4
                best_f, best_vals = v, p
            trace.best.append(best_f)
        stall = 0 if improved else stall + 1
        elapsed = time.monotonic() - t0
        line = (
            f"tune: {len(trace.values):5d} trials, best {best_f:.4f} (base {base_value:.4f}), "
            f"spread {es.spread():.4f}, {elapsed:5.0f} s"
        )
        if tty:
            err.write("\r" + line)
            err.flush()
        elif not args.quiet and es.generation % 10 == 0:
            err.write(line + "\n")
        if es.spread() < args.tolerance:
            trace.stop = f"converged (spread {es.spread():.4f} < {args.tolerance:g})"
        elif stall >= 10 + 3 * len(keys):
            trace.stop = f"no improvement for {stall} generations"
        elif len(trace.values) >= args.max_evals:
            trace.stop = f"{len(trace.values)} trials (--max-evals)"
        elif args.time_budget and elapsed >= args.time_budget:
            trace.stop = f"time budget {args.time_budget:g} s"
        if trace.stop:
            break
    if tty:
        err.write("\n")
    return best_vals, best_f, trace


# -- the command ----------------------------------------------------------------------------


def _check_log(path: str, d: obj.Decoded) -> None:
    missing = []
    if d.fixes == 0:
        missing.append("GPS fixes")
    if d.odometry == 0:
        missing.append("odometry")
    if missing:
        raise Refusal(f"{path}: no {' and no '.join(missing)} in the log; cannot tune on it")
    if d.span_s < MIN_SPAN_S or d.fixes < MIN_FIXES or d.odometry < MIN_ODOMETRY:
        raise Refusal(
            f"{path}: too short to tune on ({d.span_s:.0f} s, {d.fixes} fixes, "
            f"{d.odometry} odometry samples; needs {MIN_SPAN_S:.0f} s and {MIN_FIXES} fixes)"
        )


def _check_scored(path: str, s: obj.Score, objective: str) -> None:
    if not s.calibrated:
        raise Refusal(
            f"{path}: the heading is never calibrated in this log (no calibration or "
            "set-heading in it), so the calibrated noise set cannot be tuned on it"
        )
    if s.scored < MIN_SCORED:
        raise Refusal(
            f"{path}: too short after the calibration: {s.scored} fixes to score the "
            f"{objective} objective on (needs {MIN_SCORED})"
        )


def _table(before: list[obj.Score], after: list[obj.Score], bv: float, av: float) -> str:
    def mean(scores: list[obj.Score], attr: str) -> float:
        vals = [getattr(s, attr) for s in scores if math.isfinite(getattr(s, attr))]
        return float(np.mean(vals)) if vals else math.nan

    rows = [
        ("objective (NLL per fix)", bv, av, 4),
        (
            "held-out fix RMS error m",
            mean(before, "holdout_rms_m"),
            mean(after, "holdout_rms_m"),
            3,
        ),
        (
            "innovation NLL per fix",
            mean(before, "innovation_nll"),
            mean(after, "innovation_nll"),
            4,
        ),
        ("mean NIS (2 = consistent)", mean(before, "mean_nis"), mean(after, "mean_nis"), 3),
        ("position sigma m", mean(before, "sigma_pos_m"), mean(after, "sigma_pos_m"), 3),
        (
            "heading sigma deg",
            mean(before, "sigma_heading_deg"),
            mean(after, "sigma_heading_deg"),
            3,
        ),
        (
            "fixes rejected",
            float(sum(s.fixes_rejected for s in before)),
            float(sum(s.fixes_rejected for s in after)),
            0,
        ),
    ]
    lines = [f"{'':<27} {'base':>10} {'tuned':>10}"]
    for name, b, a, p in rows:
        if math.isnan(b) and math.isnan(a):
            continue
        lines.append(f"{name:<27} {b:10.{p}f} {a:10.{p}f}")
    return "\n".join(lines)


def _plot(trace: Trace, path: str, base_value: float) -> None:
    try:
        import matplotlib
    except ImportError:
        raise Refusal("plotting needs matplotlib: pip install 'msd700d[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5))
    n = np.arange(1, len(trace.values) + 1)
    vals = np.array(trace.values)
    ok = np.isfinite(vals)
    ax.scatter(n[ok], vals[ok], s=5, color="tab:blue", alpha=0.4, label="trial")
    ax.plot(n, trace.best, color="tab:red", label="best so far")
    ax.axhline(base_value, color="k", ls="--", lw=1, label="base config")
    lo = min(trace.best) if trace.best else base_value
    ax.set_ylim(lo - 0.1 * abs(base_value - lo) - 0.05, base_value + 2 * abs(base_value - lo) + 0.1)
    ax.set_xlabel("trial")
    ax.set_ylabel("objective: NLL per scored fix")
    ax.set_title(f"msd700d tune ({trace.stop})")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_tune(
    args: argparse.Namespace, out: IO[str] | None = None, err: IO[str] | None = None
) -> int:
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        return _run(args, out, err)
    except Refusal as e:
        err.write(f"msd700d tune: {e}\n")
        return 2


def _run(args: argparse.Namespace, out: IO[str], err: IO[str]) -> int:
    wall0, cpu0 = time.monotonic(), time.process_time()
    try:
        base = config_mod.load(args.config)
        base_text = Path(args.config).read_text(encoding="utf-8") if args.config else ""
    except config_mod.ConfigError as e:
        raise Refusal(f"config error: {e}") from None
    requested = None
    if args.keys is not None:
        try:
            requested = keys_mod.resolve_keys(args.keys.split(","))
        except config_mod.ConfigError as e:
            raise Refusal(str(e)) from None
    holdout = obj.Holdout(horizon_s=args.horizon, every_s=args.holdout_every, folds=args.folds)
    if not 0 < args.horizon < args.holdout_every:
        raise Refusal(f"--horizon {args.horizon:g} must be > 0 and below --holdout-every")

    decoded = []
    for path in args.logs:
        try:
            d = read_log(path, base)
        except OSError as e:
            raise Refusal(f"cannot read {path!r}: {e.strerror or e}") from None
        except LogFormatError as e:
            raise Refusal(f"{path}: {e}") from None
        _check_log(path, d)
        decoded.append(d)

    # The main process scores the base config itself (and finds the refusals) before
    # any worker starts.
    _DECODED[:] = decoded
    global _BASE, _SETTINGS
    _BASE, _SETTINGS = base, (args.objective, holdout)
    before = [_evaluate(i, {}) for i in range(len(decoded))]
    for path, s in zip(args.logs, before, strict=True):
        _check_scored(path, s, args.objective)
    base_value = obj.combine(before)
    sources: set[str] = set()
    for s in before:
        sources.update(k for k, v in s.sigma_sources.items() if v)
    keys = requested or keys_mod.default_keys(sorted(sources))
    start = {k.name: float(keys_mod.get_value(base, k.name)) for k in keys}

    jobs = args.jobs or os.cpu_count() or 1
    err.write(
        f"tuning {len(keys)} keys on {len(decoded)} log(s), {sum(s.scored for s in before)} "
        f"scored fixes, objective {args.objective}, {jobs} worker(s)\n"
    )

    def tune(ex: Executor) -> tuple[dict[str, float], float, Trace, str]:
        best_vals, best_f, trace = search(ex, len(decoded), keys, start, base_value, args, err)
        note = ""
        if not args.no_ridge and best_f < base_value:
            best_vals, note = walk_ridge(ex, len(decoded), best_vals, trace)
        return best_vals, best_f, trace, note

    if jobs == 1:
        best_vals, best_f, trace, note = tune(_InProcess())
    else:
        with ProcessPoolExecutor(
            max_workers=jobs,
            initializer=_init_worker,
            initargs=(list(args.logs), base, args.objective, holdout),
        ) as ex:
            best_vals, best_f, trace, note = tune(ex)

    changes = (
        {name: (start[name], v) for name, v in best_vals.items() if v != start[name]}
        if best_f < base_value
        else {}
    )
    tuned = keys_mod.with_values(base, {n: new for n, (_, new) in changes.items()})
    _DECODED[:] = decoded
    _BASE = tuned
    after_obj = [_evaluate(i, {}) for i in range(len(decoded))]
    after_val = obj.combine(after_obj)
    after = [_evaluate(i, {}, "innovations") for i in range(len(decoded))]
    _BASE = base
    before_full = [_evaluate(i, {}, "innovations") for i in range(len(decoded))]
    for b, bo in zip(before_full, before, strict=True):
        b.holdout_rms_m = bo.holdout_rms_m
    for a, ao in zip(after, after_obj, strict=True):
        a.holdout_rms_m = ao.holdout_rms_m

    try:
        text = set_keys(base_text, changes)
    except TomlEditError as e:
        raise Refusal(f"{args.config}: {e}") from None
    Path(args.out).write_text(text, encoding="utf-8")
    try:
        config_mod.load(args.out)
    except config_mod.ConfigError as e:  # pragma: no cover - set_keys verifies the values
        raise Refusal(f"the tuned config does not load: {e}") from None

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = time.process_time() - cpu0 + children.ru_utime + children.ru_stime
    out.write(f"stopped: {trace.stop}\n")
    if note:
        out.write(note + "\n")
    if changes:
        width = max(len(n) for n in changes)
        for name, (old, new) in changes.items():
            out.write(f"  {name:<{width}}  {old:g} → {new:g}\n")
    else:
        out.write("  no change improves on the base config\n")
    out.write(_table(before_full, after, base_value, after_val) + "\n")
    out.write(
        f"{len(trace.values)} trials in {time.monotonic() - wall0:.1f} s wall, "
        f"{cpu:.1f} s CPU; wrote {args.out}\n"
    )
    if args.plot:
        _plot(trace, args.plot, base_value)
        out.write(f"plot written to {args.plot}\n")
    return 0

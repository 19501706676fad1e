"""Accuracy against the simulator's ground truth: the numbers ``msd700d sim`` and
``tools/evaluate.py`` print (position RMSE / p95 / max, heading RMSE), the information
limit (the oracle), and the consistency measures: NEES of the pose against its own
covariance, NIS of the fixes, the calibration's error against its sigma, and the worst
30 s of the fused track against raw GPS."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import Config
from ..fusion import motion
from ..messages import Frame, Pose
from ..pipeline import Pipeline
from ..protocol.odom import OdomDecoder
from . import SimRun

# Runs without the A→B manoeuvre are scored from this long after the first motion: the
# heading must have come from the drive itself by then.
NO_CALIBRATION_GRACE_S = 60.0
# The fused track must not be worse than raw GPS over any window this long.
WORST_WINDOW_S = 30.0


@dataclass(frozen=True)
class Errors:
    name: str
    n: int
    rmse: float
    p95: float
    max: float
    heading_rmse_deg: float | None

    def row(self) -> str:
        h = "—" if self.heading_rmse_deg is None else f"{self.heading_rmse_deg:8.2f}"
        return (
            f"{self.name:<26} {self.n:>7} {self.rmse:8.2f} {self.p95:8.2f} {self.max:8.2f} {h:>8}"
        )


HEADER = f"{'source':<26} {'samples':>7} {'RMSE m':>8} {'p95 m':>8} {'max m':>8} {'hdg RMSE°':>8}"


def _stats(name: str, err: np.ndarray, herr: np.ndarray | None) -> Errors:
    if len(err) == 0:
        return Errors(name, 0, math.nan, math.nan, math.nan, None)
    h = None if herr is None else float(np.degrees(np.sqrt(np.mean(herr**2))))
    return Errors(
        name,
        len(err),
        float(np.sqrt(np.mean(err**2))),
        float(np.percentile(err, 95)),
        float(err.max()),
        h,
    )


def wrap_array(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [−π, π), element-wise."""
    out: np.ndarray = (a + np.pi) % (2 * np.pi) - np.pi  # typed: numpy 2.4 says Any
    return out


def track_errors(
    name: str, run: SimRun, t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray | None
) -> Errors:
    tx, ty, tyaw = run.truth_at(t)
    err = np.hypot(x - tx, y - ty)
    herr = None if yaw is None else wrap_array(yaw - tyaw)
    return _stats(name, err, herr)


def pose_errors(name: str, run: SimRun, poses: Sequence[Pose], t_from: float) -> Errors:
    ps = [p for p in poses if p.t >= t_from]
    t = np.array([p.t for p in ps])
    return track_errors(
        name,
        run,
        t,
        np.array([p.x for p in ps]),
        np.array([p.y for p in ps]),
        np.array([p.yaw for p in ps]),
    )


def gps_errors(run: SimRun, t_from: float) -> Errors:
    f = run.fixes
    m = f.t_arrival >= t_from
    # The raw fix against where the antenna truly was at the fix's epoch.
    return _stats("raw GPS fixes", np.hypot(f.x[m] - f.x_true[m], f.y[m] - f.y_true[m]), None)


def oracle_errors(run: SimRun, t_from: float) -> Errors:
    """What the best causal estimator would do with these fixes, on average (a single run
    can come out better by luck): the position error of a
    Kalman filter that knows the true motion (perfect odometry and heading), which fixes
    carry a multipath jump (and skips them) and the receiver's exact error model — per
    axis, a constant offset (the unknown start) plus the Gauss–Markov wander plus white
    noise, states [offset, wander]; an RTK receiver's float spells have a white noise and
    a wander of their own (a third state, observed only in the spells). What remains is
    the part of the receiver's error that no filter can tell from where the robot is: the
    slow wander, averaged down only as fast as it decorrelates. The fused track's RMSE
    divided by this one says how far from the information limit the estimator is."""
    f = run.fixes
    g = run.scenario.gps
    keep = ~f.multipath
    t = f.t_epoch[keep]
    if len(t) == 0:
        return _stats("oracle (true motion)", np.array([]), None)
    in_float = f.float_solution[keep]
    # Per regime (fixed/normal, float): white variance, wander variance and time constant.
    white = np.where(in_float, g.float_white_sigma_m**2, g.white_sigma_m**2)
    wanders = [(g.wander_sigma_m**2, g.wander_tau_s)]
    if in_float.any():
        wanders.append((g.float_wander_sigma_m**2, g.float_wander_tau_s))
    n = 1 + len(wanders)
    var = np.array([v for v, _ in wanders])
    tau = np.array([tt if tt > 0 else math.inf for _, tt in wanders])
    sq = []
    for z_all, true_all in ((f.x, f.x_true), (f.y, f.y_true)):
        z, true = z_all[keep], true_all[keep]
        y = z - (true - true[0])  # the fixes with the true motion taken out
        s = np.zeros(n)
        s[0] = float(y[0])
        P = np.diag([1e12, *var])  # offset unknown; the wanders stationary
        err = np.empty(len(y))
        for k in range(len(y)):
            if k:
                phi = np.exp(-(t[k] - t[k - 1]) / tau)
                s[1:] *= phi
                F = np.diag([1.0, *phi])
                P = F @ P @ F.T
                P[1:, 1:] += np.diag(var * (1.0 - phi * phi))
            H = np.zeros(n)
            H[0] = 1.0
            H[2 if in_float[k] else 1] = 1.0
            PH = P @ H
            gain = PH / (H @ PH + white[k])
            s += gain * (float(y[k]) - H @ s)
            P = P - np.outer(gain, PH)
            err[k] = s[0] - float(true[0])
        sq.append(err**2)
    m = f.t_arrival[keep] >= t_from
    return _stats("oracle (true motion)", np.sqrt(sq[0] + sq[1])[m], None)


def odometry_only(run: SimRun, t_from: float, wheel_base: float = 0.325) -> Errors:
    """Dead reckoning from the true pose at ``t_from``, wheel odometry alone."""
    dec = OdomDecoder(max_dt=0.5, max_wheel_speed=10.0)
    x: float | None = None
    y = yaw = 0.0
    ts, xs, ys, yaws = [], [], [], []
    for fr in run.frames:
        if fr.stream != "odo" or fr.t < t_from:
            continue
        for m in dec.decode(fr.t, fr.payload):
            if x is None:
                tx, ty, tyaw = run.truth_at(np.array([m.t]))
                x, y, yaw = float(tx[0]), float(ty[0]), float(tyaw[0])
            elif m.dt is not None:
                v, w = motion.body_rates(m.v_left, m.v_right, wheel_base)
                x, y, yaw = motion.predict_state(x, y, yaw, v, w, m.dt)
            ts.append(m.t)
            xs.append(x)
            ys.append(y)
            yaws.append(yaw)
    return track_errors(
        "odometry only (dead reck.)", run, np.array(ts), np.array(xs), np.array(ys), np.array(yaws)
    )


def table(rows: Sequence[Errors]) -> str:
    return "\n".join([HEADER, *(r.row() for r in rows)])


# -- scoring window -----------------------------------------------------------------------


def scoring_start(run: SimRun) -> float:
    """Where a run is scored from: 1 s after the A→B calibration's ``finish``, or, in a
    run without the manoeuvre, :data:`NO_CALIBRATION_GRACE_S` after the first motion."""
    finish = run.calibration.get("finish")
    if finish is not None:
        return finish + 1.0
    return run.first_motion_t + NO_CALIBRATION_GRACE_S


# -- the filter under test, with what it says about itself --------------------------------


@dataclass
class FilterRun:
    """The estimator on a simulated run's frames (``msd700d replay``'s code path).

    ``fix_nis``: (receive time, NIS) of every fix that reached the position update,
    gated out or not; ``heading_nis`` likewise for course and chord updates. Empty when
    the estimator does not expose them. ``calibration``: the A→B result as the
    estimator reported it at ``finish`` (None: refused or no calibration), with
    ``calibration_error`` the text of a refusal.
    """

    poses: list[Pose] = field(default_factory=list)
    status: dict[str, Any] = field(default_factory=dict)
    fix_nis: list[tuple[float, float]] = field(default_factory=list)
    heading_nis: list[tuple[float, float]] = field(default_factory=list)
    calibration: dict[str, Any] | None = None
    calibration_error: str | None = None


_HEADING_EVENTS = ("crs", "yaw")


def run_filter(frames: Iterable[Frame], cfg: Config) -> FilterRun:
    """Feed ``frames`` through a fresh :class:`Pipeline`, as ``replay`` does, keeping the
    poses and, read from the outside, each update's NIS and the calibration's result."""
    pipe = Pipeline(cfg)
    est = pipe.estimator
    out = FilterRun()
    now = [0.0]
    apply = getattr(est, "_apply", None)
    if apply is not None and hasattr(est.ekf, "nis"):
        # Every measurement goes through the history's apply; the first application of
        # an event is its update (later ones re-apply it after a late fix).
        def observed(e: Any, first: bool) -> Any:
            result = apply(e, first)
            if first:
                if e.kind == "pos":
                    out.fix_nis.append((now[0], float(est.ekf.nis)))
                elif e.kind in _HEADING_EVENTS:
                    out.heading_nis.append((now[0], float(est.ekf.nis)))
            return result

        est._apply = observed
    last_t = 0.0
    for frame in frames:
        now[0] = last_t = frame.t
        out.poses.extend(pipe.feed(frame))
        if frame.stream == "ctl" and b'"finish"' in frame.payload:
            cal = est.status().get("calibration", {})
            out.calibration = cal.get("result")
            if out.calibration is None:
                out.calibration_error = "refused"
    pipe.finish(last_t)
    out.status = est.status()
    return out


# -- consistency --------------------------------------------------------------------------


def chi2_quantile(p: float, dof: float) -> float:
    """The ``p`` quantile of χ² with ``dof`` degrees of freedom (Wilson–Hilferty; within
    1 % of the exact value from 3 dof on, which is where the bands below use it)."""
    z = math.sqrt(2.0) * _erfinv(2.0 * p - 1.0)
    a = 2.0 / (9.0 * dof)
    return dof * max(1.0 - a + z * math.sqrt(a), 0.0) ** 3


def _erfinv(y: float) -> float:
    # Newton on erf, from Winitzki's approximation: exact to double precision in a few steps.
    a = 0.147
    ln = math.log(1.0 - y * y)
    t = 2.0 / (math.pi * a) + ln / 2.0
    x = math.copysign(math.sqrt(math.sqrt(t * t - ln / a) - t), y)
    for _ in range(3):
        x -= (math.erf(x) - y) / (2.0 / math.sqrt(math.pi) * math.exp(-x * x))
    return x


def chi2_band(dof: int, runs: int, p: float = 0.95) -> tuple[float, float]:
    """The two-sided ``p`` band of the mean of ``runs`` independent χ²(``dof``) values
    (Bar-Shalom's test of a Monte-Carlo average NEES / NIS)."""
    m = dof * max(runs, 1)
    lo, hi = (1.0 - p) / 2.0, 1.0 - (1.0 - p) / 2.0
    return chi2_quantile(lo, m) / max(runs, 1), chi2_quantile(hi, m) / max(runs, 1)


@dataclass(frozen=True)
class Consistency:
    """Time-averaged NEES of the position (2 dof) and heading (1 dof) against the pose's
    own covariance, and the mean NIS of the fixes (2 dof) and heading updates (1 dof),
    in the scoring window; None where nothing was there to average."""

    nees_pos: float | None
    nees_heading: float | None
    nis_fix: float | None
    nis_heading: float | None
    fixes: int


def _mean_or_none(v: np.ndarray) -> float | None:
    return float(np.mean(v)) if len(v) else None


def consistency(run: SimRun, fr: FilterRun, t_from: float) -> Consistency:
    ps = [p for p in fr.poses if p.t >= t_from]
    nees_pos = nees_hdg = None
    if ps:
        t = np.array([p.t for p in ps])
        tx, ty, tyaw = run.truth_at(t)
        ex = np.array([p.x for p in ps]) - tx
        ey = np.array([p.y for p in ps]) - ty
        eh = wrap_array(np.array([p.yaw for p in ps]) - tyaw)
        c = np.array([p.cov for p in ps])
        det = c[:, 0] * c[:, 4] - c[:, 1] * c[:, 3]
        ok = det > 0
        q = (c[:, 4] * ex * ex - (c[:, 1] + c[:, 3]) * ex * ey + c[:, 0] * ey * ey)[ok] / det[ok]
        nees_pos = _mean_or_none(q)
        okh = c[:, 8] > 0
        nees_hdg = _mean_or_none((eh * eh)[okh] / c[okh, 8])
    # Fixes carrying a multipath jump are outliers by construction: left out of the NIS.
    jumps = run.fixes.t_arrival[run.fixes.multipath]

    def clean(rows: list[tuple[float, float]]) -> np.ndarray:
        keep = [
            v
            for t, v in rows
            if t >= t_from and math.isfinite(v) and not np.any(np.abs(jumps - t) < 1e-3)
        ]
        return np.array(keep)

    fix = clean(fr.fix_nis)
    return Consistency(
        nees_pos,
        nees_hdg,
        _mean_or_none(fix),
        _mean_or_none(clean(fr.heading_nis)),
        len(fix),
    )


def worst_window(
    run: SimRun, poses: Sequence[Pose], t_from: float, window_s: float = WORST_WINDOW_S
) -> float | None:
    """The largest ratio of fused RMSE to raw-GPS RMSE over any ``window_s`` window
    (stepped by 1 s) from ``t_from``, against ground truth: above 1, the fused track was
    worse than the fixes it fuses for that long. None if the run is too short."""
    ps = [p for p in poses if p.t >= t_from]
    f = run.fixes
    m = f.t_arrival >= t_from
    if not ps or not m.any():
        return None
    t = np.array([p.t for p in ps])
    tx, ty, _ = run.truth_at(t)
    e2 = (np.array([p.x for p in ps]) - tx) ** 2 + (np.array([p.y for p in ps]) - ty) ** 2
    ft = f.t_arrival[m]
    g2 = (f.x[m] - f.x_true[m]) ** 2 + (f.y[m] - f.y_true[m]) ** 2
    c_e = np.concatenate([[0.0], np.cumsum(e2)])
    c_g = np.concatenate([[0.0], np.cumsum(g2)])
    worst = None
    for a in np.arange(t_from, t[-1] - window_s + 1e-9, 1.0):
        i0, i1 = np.searchsorted(t, [a, a + window_s])
        j0, j1 = np.searchsorted(ft, [a, a + window_s])
        if i1 <= i0 or j1 <= j0:
            continue  # a GPS outage: nothing to compare with
        fused = math.sqrt((c_e[i1] - c_e[i0]) / (i1 - i0))
        gps = math.sqrt((c_g[j1] - c_g[j0]) / (j1 - j0))
        ratio = fused / gps if gps > 0 else math.inf
        worst = ratio if worst is None else max(worst, ratio)
    return worst


@dataclass(frozen=True)
class CalibrationCheck:
    """The A→B calibration's heading error against the truth, and its reported sigma."""

    error_deg: float
    sigma_deg: float

    @property
    def covered(self) -> bool:
        """|error| ≤ 2σ: the reported sigma covers the true error."""
        return abs(self.error_deg) <= 2.0 * self.sigma_deg


def calibration_check(run: SimRun, fr: FilterRun) -> CalibrationCheck | None:
    res = fr.calibration
    t = run.calibration.get("finish")
    if res is None or t is None:
        return None
    _, _, yaw = run.truth_at(np.array([t]))  # the robot stands at B from "b" to "finish"
    err = float(wrap_array(np.array([float(res["yaw"]) - float(yaw[0])]))[0])
    return CalibrationCheck(math.degrees(err), float(res["sigma_deg"]))

"""Accuracy against the simulator's ground truth: the numbers ``msd700d sim`` and
``tools/evaluate.py`` print (position RMSE / p95 / max, heading RMSE)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..fusion import motion
from ..messages import Pose
from ..protocol.odom import OdomDecoder
from . import SimRun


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
    return (a + np.pi) % (2 * np.pi) - np.pi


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
    noise, states [offset, wander]. What remains is the part of the receiver's error
    that no filter can tell from where the robot is: the slow wander, averaged down only
    as fast as it decorrelates. The fused track's RMSE divided by this one says how far
    from the information limit the estimator is."""
    f = run.fixes
    g = run.scenario.gps
    keep = ~f.multipath
    t = f.t_epoch[keep]
    if len(t) == 0:
        return _stats("oracle (true motion)", np.array([]), None)
    sw2 = g.white_sigma_m**2
    sb2 = g.wander_sigma_m**2
    tau = g.wander_tau_s if g.wander_tau_s > 0 else math.inf
    sq = []
    for z_all, true_all in ((f.x, f.x_true), (f.y, f.y_true)):
        z, true = z_all[keep], true_all[keep]
        y = z - (true - true[0])  # the fixes with the true motion taken out
        off, b = float(y[0]), 0.0
        p00, p01, p11 = 1e12, 0.0, sb2  # offset unknown; the wander stationary
        err = np.empty(len(y))
        for k in range(len(y)):
            if k:
                phi = math.exp(-(t[k] - t[k - 1]) / tau)
                b *= phi
                p01 *= phi
                p11 = phi * phi * p11 + sb2 * (1.0 - phi * phi)
            s = p00 + 2.0 * p01 + p11 + sw2  # H = [1, 1]
            k0, k1 = (p00 + p01) / s, (p01 + p11) / s
            innov = float(y[k]) - off - b
            off += k0 * innov
            b += k1 * innov
            p00, p01, p11 = p00 - k0 * (p00 + p01), p01 - k0 * (p01 + p11), p11 - k1 * (p01 + p11)
            err[k] = off - float(true[0])
        sq.append(err**2)
    m = f.t_arrival[keep] >= t_from
    return _stats("oracle (true motion)", np.sqrt(sq[0] + sq[1])[m], None)


def odometry_only(run: SimRun, t_from: float, wheel_base: float = 0.325) -> Errors:
    """Dead reckoning from the true pose at ``t_from``, wheel odometry alone."""
    dec = OdomDecoder(max_dt=0.5, max_wheel_speed=10.0)
    x = y = yaw = None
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

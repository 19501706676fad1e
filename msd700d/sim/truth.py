"""The true motion: wheel speed profiles from a route, integrated to a pose track.

Wheel speeds are piecewise linear (each command is reached through a ramp at the robot's
acceleration limit, both wheels ramping over the same time, as a controller ramps its
twist), so wheel distances are piecewise quadratic and known exactly at any time. The
yaw follows exactly from them; the position is integrated as exact arcs over 1 ms steps
(the only approximation is the speed change inside one millisecond).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msd700d.sim.model import RobotModel, Segment

__all__ = ["SlipBursts", "Truth", "WheelProfile", "integrate", "wrap_angle"]

_STEP_S = 0.001
_STORE_EVERY = 10  # keep the track at 100 Hz
_CHUNK = 200_000


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to (−π, π]."""
    out: np.ndarray | float = np.pi - np.mod(np.pi - a, 2 * np.pi)  # typed: numpy 2.4 says Any
    return out


class WheelProfile:
    """Commanded = true wheel ground speeds over run time (seconds from 0)."""

    def __init__(self, route: tuple[Segment, ...], accel: float) -> None:
        if accel <= 0:
            raise ValueError(f"accel_mps2 must be positive, got {accel!r}")
        ts, ls, rs = [0.0], [0.0], [0.0]
        start = 0.0
        for seg in route:
            if seg.duration <= 0:
                continue
            l0, r0 = ls[-1], rs[-1]
            ramp = max(abs(seg.v_left - l0), abs(seg.v_right - r0)) / accel
            if ramp > 0:
                tau = min(ramp, seg.duration)
                f = tau / ramp
                ts.append(start + tau)
                ls.append(l0 + (seg.v_left - l0) * f)
                rs.append(r0 + (seg.v_right - r0) * f)
            if ramp < seg.duration:
                ts.append(start + seg.duration)
                ls.append(ls[-1])
                rs.append(rs[-1])
            start += seg.duration
        self.t = np.asarray(ts)
        self.v_left = np.asarray(ls)
        self.v_right = np.asarray(rs)
        self._d_left = self._cumulative(self.v_left)
        self._d_right = self._cumulative(self.v_right)

    def _cumulative(self, v: np.ndarray) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(np.diff(self.t) * (v[1:] + v[:-1]) / 2)])

    def _distance(self, v: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        t = np.maximum(np.asarray(t, dtype=float), 0.0)
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1)
        dt = t - self.t[i]
        nxt = np.minimum(i + 1, len(self.t) - 1)
        span = self.t[nxt] - self.t[i]
        slope = np.divide(v[nxt] - v[i], span, out=np.zeros_like(span), where=span > 0)
        out: np.ndarray = d[i] + v[i] * dt + 0.5 * slope * dt * dt
        return out

    def distances(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance travelled by the (left, right) wheel from time 0 to ``t``."""
        return (
            self._distance(self.v_left, self._d_left, t),
            self._distance(self.v_right, self._d_right, t),
        )

    def speeds(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.interp(t, self.t, self.v_left), np.interp(t, self.t, self.v_right)


@dataclass(frozen=True, eq=False)
class SlipBursts:
    """Spells of run time (``start``, ``end``) in which the robot turns only
    ``1 − fraction`` as fast as its wheels say (the tracks slide in a turn)."""

    start: np.ndarray
    end: np.ndarray
    fraction: np.ndarray

    def yaw_factor(self, t: np.ndarray) -> np.ndarray:
        """The factor on the wheels' yaw rate at run time(s) ``t``."""
        t = np.asarray(t, dtype=float)
        f = np.ones_like(t)
        for a, b, s in zip(
            self.start.tolist(), self.end.tolist(), self.fraction.tolist(), strict=True
        ):
            f[(t >= a) & (t < b)] = 1.0 - s
        return f


@dataclass(frozen=True, eq=False)
class Truth:
    """The true pose of the axle centre at 100 Hz on the host's monotonic clock:
    x east, y north (metres from the datum), yaw CCW from east (radians, unwrapped;
    :attr:`yaw` gives it wrapped to (−π, π])."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw_unwrapped: np.ndarray

    @property
    def yaw(self) -> np.ndarray:
        return np.asarray(wrap_angle(self.yaw_unwrapped))

    def at(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, yaw wrapped) at monotonic time(s) ``t``, linearly interpolated (the
        error of that on a 10 ms grid is micrometres)."""
        x = np.interp(t, self.t, self.x)
        y = np.interp(t, self.t, self.y)
        yaw = np.asarray(wrap_angle(np.interp(t, self.t, self.yaw_unwrapped)))
        return x, y, yaw


def integrate(
    profile: WheelProfile,
    robot: RobotModel,
    duration: float,
    start_xy: tuple[float, float],
    start_yaw: float,
    clock_start: float,
    slip: SlipBursts | None = None,
) -> Truth:
    """Integrate the profile from run time 0 to ``duration``; ``slip`` takes part of
    the wheels' turn away in its spells."""
    track = robot.skid_factor * robot.wheel_base_m
    if track <= 0:
        raise ValueError("skid_factor * wheel_base_m must be positive")
    n = round(duration / _STEP_S)
    x0, y0 = start_xy
    yaw0 = start_yaw
    xs, ys, yaws, ts = [], [], [], []
    for i0 in range(0, n + 1, _CHUNK):
        i1 = min(i0 + _CHUNK, n)
        t = np.arange(i0, i1 + 1) * _STEP_S
        d_left, d_right = profile.distances(t)
        if slip is None:
            yaw = start_yaw + (d_right - d_left) / track
        else:
            turn = np.diff(d_right - d_left) / track * slip.yaw_factor(t[:-1] + _STEP_S / 2)
            yaw = yaw0 + np.concatenate([[0.0], np.cumsum(turn)])
            yaw0 = float(yaw[-1])
        s = (d_left + d_right) / 2
        ds, dyaw = np.diff(s), np.diff(yaw)
        # Exact arc over each step: chord = ds * sin(dyaw/2) / (dyaw/2), along the mid yaw.
        chord = ds * np.sinc(dyaw / (2 * np.pi))
        mid = yaw[:-1] + dyaw / 2
        x = np.concatenate([[x0], x0 + np.cumsum(chord * np.cos(mid))])
        y = np.concatenate([[y0], y0 + np.cumsum(chord * np.sin(mid))])
        keep = (np.arange(i0, i1 + 1) % _STORE_EVERY == 0) & (np.arange(i0, i1 + 1) < i1)
        if i1 == n:
            keep[-1] = True
        xs.append(x[keep])
        ys.append(y[keep])
        yaws.append(yaw[keep])
        ts.append(t[keep])
        x0, y0 = float(x[-1]), float(y[-1])
        if i1 == n:
            break
    return Truth(
        t=clock_start + np.concatenate(ts),
        x=np.concatenate(xs),
        y=np.concatenate(ys),
        yaw_unwrapped=np.concatenate(yaws),
    )

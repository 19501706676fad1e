"""Heading from a fix-to-fix chord, for receivers that send no course over ground.

Two accepted fixes a few metres apart on a straight drive say which way the robot went:
the chord between them, atan2(Δn, Δe), is the direction of travel. The odometry knows
the shape of the path between the two epochs precisely (over seconds its relative
motion is good to centimetres), so instead of assuming a straight line the tracker
dead-reckons the path in a frame of its own and compares: the chord's direction in the
world minus its direction in the body frame at the first fix is the yaw at that fix.
That takes care of the lever arm (the antenna chord, not the axle's), of the small
heading change over the interval (the chord of an arc points along its mid-yaw, which
falls out of the geometry), and of driving backwards (the body-frame chord then points
backwards, and so does the world one).

Its uncertainty, with the filter's error model (per axis: white variance w, Gauss–Markov
wander of variance b and time constant τ): the chord's error across the track is
e_b − e_a, of variance w_a + w_b + b_a + b_b − 2ρ√(b_a b_b) with ρ = exp(−Δt/τ) — the
wander mostly cancels between close fixes, the white part never does — and an error d
across a chord of length L turns it by d/L, so σ² = that variance / L². For two fixes
1.1 m white apart 6 m, ~15°: a chord is weak alone, which is why it must be long and why
consecutive chords share no interval (each new one starts where the last ended), so they
are not counted twice.

Pure and deterministic; time arrives with each call.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from dataclasses import dataclass

__all__ = ["Chord", "ChordTracker"]


@dataclass(frozen=True, slots=True)
class Chord:
    """A heading measurement from the fixes at ``t_a`` and ``t_b``.

    ``yaw_a``: the yaw (rad, CCW from east) at ``t_a`` that makes the odometry's path
    between the fixes line up with their chord; ``var`` its variance (rad²); ``length``
    the antenna's chord (m, from odometry); ``turn_since_a`` the odometry's heading
    change from ``t_a`` to its latest sample, so ``yaw_a + turn_since_a`` is the yaw now.
    """

    t_a: float
    t_b: float
    yaw_a: float
    var: float
    length: float
    turn_since_a: float


@dataclass(frozen=True, slots=True)
class _Anchor:
    t: float
    x: float
    y: float
    white_var: float
    bias_var: float


class ChordTracker:
    """Dead-reckons the odometry in its own frame and pairs fixes into chords.

    ``max_yaw_rate``: the odometry may turn by at most this × 1 s in any second between
    the two fixes (a 1-s window, because a single sample's yaw rate is mostly encoder
    noise); ``min_length`` (m) and ``max_span_s`` bound the chord; ``lever_arm`` is the
    antenna's distance ahead of the axle (m); ``tau_s`` the wander's time constant.
    """

    __slots__ = (
        "_anchors",
        "_bend_t",
        "_i1",
        "_pending",
        "_psi",
        "_t",
        "_x",
        "_y",
        "lever_arm",
        "max_span_s",
        "max_yaw_rate",
        "min_length",
        "tau_s",
    )

    def __init__(
        self,
        lever_arm: float,
        min_length: float,
        max_span_s: float,
        max_yaw_rate: float,
        tau_s: float,
    ) -> None:
        self.lever_arm = lever_arm
        self.min_length = min_length
        self.max_span_s = max_span_s
        self.max_yaw_rate = max_yaw_rate
        self.tau_s = tau_s
        self._t: list[float] = []
        self._x: list[float] = []
        self._y: list[float] = []
        self._psi: list[float] = []
        self._i1 = 0  # first sample of the 1-s window ending at the latest one
        self._bend_t = -math.inf  # the latest time the path turned faster than allowed
        self._anchors: list[_Anchor] = []
        self._pending: tuple[_Anchor, _Anchor] | None = None  # the chord so far

    def clear(self) -> None:
        """Forget the path and the fixes (an odometry gap, a reset)."""
        self._t.clear()
        self._x.clear()
        self._y.clear()
        self._psi.clear()
        self._i1 = 0
        self._bend_t = -math.inf
        self._anchors.clear()
        self._pending = None

    def on_odometry(self, t: float, v: float, w: float, dt: float) -> None:
        """One odometry step ending at ``t``: speed ``v`` (m/s) and yaw rate ``w``
        (rad/s), both already scaled by the filter's speed and yaw-rate scales."""
        ts = self._t
        if ts and t < ts[-1]:
            t = ts[-1]
        if not ts:
            ts.append(t - dt)
            self._x.append(0.0)
            self._y.append(0.0)
            self._psi.append(0.0)
        psi = self._psi[-1]
        half = 0.5 * w * dt
        step = v * dt * (math.sin(half) / half if half != 0.0 else 1.0)
        ts.append(t)
        self._x.append(self._x[-1] + step * math.cos(psi + half))
        self._y.append(self._y[-1] + step * math.sin(psi + half))
        self._psi.append(psi + w * dt)
        i1 = self._i1
        while ts[i1] < t - 1.0:
            i1 += 1
        self._i1 = i1
        if abs(self._psi[-1] - self._psi[i1]) > self.max_yaw_rate * 1.0:
            self._bend_t = t
        self._trim(t)

    def _trim(self, t: float) -> None:
        # Keep what the oldest possible anchor needs, plus margin for the fix delay.
        cut = t - self.max_span_s - 5.0
        ts = self._t
        if len(ts) > 64 and ts[0] < cut:
            n = min(bisect_left(ts, cut), self._i1)
            if n > 0:
                del ts[:n], self._x[:n], self._y[:n], self._psi[:n]
                self._i1 -= n

    def pose_at(self, t: float) -> tuple[float, float, float] | None:
        """The dead-reckoned (x, y, psi) at ``t``, interpolated; None outside the path
        (a little past its end is extrapolated: a fix epoch can follow the last sample)."""
        ts = self._t
        if len(ts) < 2 or t < ts[0] or t > ts[-1] + 0.2:
            return None
        i = min(max(bisect_left(ts, t), 1), len(ts) - 1)
        t0, t1 = ts[i - 1], ts[i]
        f = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        xs, ys, ps = self._x, self._y, self._psi
        return (
            xs[i - 1] + f * (xs[i] - xs[i - 1]),
            ys[i - 1] + f * (ys[i] - ys[i - 1]),
            ps[i - 1] + f * (ps[i] - ps[i - 1]),
        )

    def turn_since(self, psi: float) -> float:
        """The odometry's turn from a dead-reckoned ``psi`` to the latest sample."""
        return self._psi[-1] - psi if self._psi else 0.0

    def on_fix(
        self, t: float, zx: float, zy: float, white_var: float, bias_var: float
    ) -> Chord | None:
        """An accepted fix at its epoch ``t`` (local metres, per-axis white and wander
        variances); returns a chord when one has ended.

        A chord grows while the drive stays straight: it starts at the first fix after
        the last chord (or bend) and ends at the last fix before the drive bends or the
        span runs out — the longest chord carries the most heading per metre, because
        its white error is divided by its length. So a chord is returned one fix late.
        """
        here = _Anchor(t, zx, zy, white_var, bias_var)
        if self.pose_at(t) is None:
            self._anchors.clear()
            self._pending = None
            return None
        anchors = self._anchors
        if anchors and anchors[0].t >= self._bend_t and t - anchors[0].t <= self.max_span_s:
            if self._measure(anchors[0], here) is not None:
                self._pending = (anchors[0], here)
            anchors.append(here)
            return None
        out = None
        if self._pending is not None:
            a, p = self._pending
            out = self._measure(a, p)
            # The next chord starts where this one ended (if that was still straight).
            keep = [p] if p.t >= self._bend_t and t - p.t <= self.max_span_s else []
        else:
            keep = [x for x in anchors if x.t >= self._bend_t and t - x.t <= self.max_span_s]
        self._pending = None
        self._anchors = [*keep, here]
        if len(self._anchors) > 1 and self._measure(self._anchors[0], here) is not None:
            self._pending = (self._anchors[0], here)
        return out

    def _measure(self, a: _Anchor, b: _Anchor) -> Chord | None:
        """The chord from fix ``a`` to fix ``b``, or None if it is too short."""
        pa, pb = self.pose_at(a.t), self.pose_at(b.t)
        if pa is None or pb is None:
            return None
        # The antenna's displacement in the body frame at the first fix.
        ca, sa = math.cos(pa[2]), math.sin(pa[2])
        dx, dy = pb[0] - pa[0], pb[1] - pa[1]
        dpsi = pb[2] - pa[2]
        l1 = self.lever_arm
        rx = ca * dx + sa * dy + l1 * (math.cos(dpsi) - 1.0)
        ry = -sa * dx + ca * dy + l1 * math.sin(dpsi)
        length = math.hypot(rx, ry)
        if length < self.min_length:
            return None
        rho = math.exp(-(b.t - a.t) / self.tau_s) if self.tau_s > 0 else 0.0
        wander = a.bias_var + b.bias_var - 2.0 * rho * math.sqrt(a.bias_var * b.bias_var)
        var_across = a.white_var + b.white_var + max(wander, 0.0)
        chord = math.atan2(b.y - a.y, b.x - a.x)
        return Chord(
            t_a=a.t,
            t_b=b.t,
            yaw_a=chord - math.atan2(ry, rx),
            var=var_across / (length * length),
            length=length,
            turn_since_a=self._psi[-1] - pa[2],
        )

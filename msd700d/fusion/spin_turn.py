"""A turn in place and what it may have got wrong.

A skid-steer spinning on the spot turns by what its tracks grip, not by what its wheels
say: the yaw-rate scale k covers the mean (once a turn has taught it), but a spin's
slide varies from one spin to the next (docs/accuracy.md, "Spins"). While the robot
spins and stands afterwards nothing observes the heading (no course without speed, the
fixes do not move), so an error made there is held until the robot drives off, and the
first course then has to correct it. With the heading's sigma at what the odometry's
noise set says (a few degrees) a 30-50° slide is gated out by that course and the next
ones, and the heading stays wrong until the heading watch resets it (slip, seed 7009:
54° for 7 s). :class:`SpinTurn` adds the spin's own uncertainty, a fraction of the turn
so far, to the heading's variance as the spin goes, correlations kept, so the course
after it is weighed against an honest sigma.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from .augmented import IK
from .augmented import PyAugmentedEkf as Filter  # the static type of either core

__all__ = ["SpinTurn", "k_rel_var"]

# A spin: the turn's centre within half the half-track of the axle's centre (|v| below
# half of |ω|·L/2; a pivot on one track has |v| = |ω|·L/2, an arc of 2 m radius ~12×),
# turning faster than the wheels' noise at standstill (0.01 m/s a wheel is ~0.06 rad/s).
_SPIN_RATIO = 0.5
_MIN_RATE_RAD_S = 0.2
# The variance is added in steps of this much more turn, not every sample: each step is
# an event the history re-applies after a late fix.
_STEP_RAD = math.radians(3.0)


def k_rel_var(ekf: Filter) -> float:
    """The yaw-rate scale's variance over its value squared (its relative sigma²)."""
    k = ekf.s[IK]
    return float(ekf.P[IK, IK]) / (k * k)


class SpinTurn:
    """Follows the odometry's samples; :meth:`on_step` returns the heading variance to
    add for the step (0 almost always): (``frac``² − σk²) × (turn² − turn already
    covered²), ``turn`` the spin's turn since it began (by the filter's k), σk the
    yaw-rate scale's relative sigma. A sample that is not a spin ends it.

    The scale's own uncertainty already widens the heading by σk × turn, correlated
    with k, so the course after the spin teaches k what the spin got wrong; only what
    exceeds it is added. On the first spin (k not learnt, σk 0.25 by default) nothing
    is: widened there, the course's correction went to the heading alone, k learnt
    half of it and the next spin turned 28° wrong (skid_2_0, seed 7002, 5.5° -> 8.5°)."""

    __slots__ = ("_covered", "_half_track", "frac", "pending", "spins", "turn")

    def __init__(self, frac: float, wheel_base_m: float) -> None:
        self.frac = frac
        self._half_track = 0.5 * wheel_base_m
        self.turn = 0.0
        self._covered = 0.0
        self.spins = 0  # spins seen (counted at their first step)
        # A spin since the last course: the next course may be a spin exit's
        # (heading_aiding.spin_exit_course_ratio). The caller clears it.
        self.pending = False

    def clear(self) -> None:
        self.turn = 0.0
        self._covered = 0.0

    def on_step(self, v: float, w: float, turn: float, k_rel_var: Callable[[], float]) -> float:
        """``v``, ``w``: the odometry's speed and yaw rate for the step; ``turn``: the
        heading change the filter predicted for it (k·ω·dt); ``k_rel_var``: the yaw-rate
        scale's variance over its value squared, asked only when variance is added."""
        a = w if w >= 0.0 else -w
        if a < _MIN_RATE_RAD_S or (v if v >= 0.0 else -v) >= _SPIN_RATIO * a * self._half_track:
            if self.turn:
                self.turn = 0.0
                self._covered = 0.0
            return 0.0
        if turn * self.turn < 0.0:
            # Turned back the other way: a spin of its own (skid_2_0, seed 5002: 40°
            # one way, 90° back, a course fused between the two).
            self.turn = 0.0
            self._covered = 0.0
        self.turn += turn
        done = self.turn if self.turn >= 0.0 else -self.turn
        if done - self._covered < _STEP_RAD:
            return 0.0
        if not self._covered:
            self.spins += 1
        self.pending = True  # even if a course was fused since this spin began
        f = self.frac
        if not f:
            self._covered = done
            return 0.0
        extra = f * f - k_rel_var()
        q = extra * (done * done - self._covered * self._covered) if extra > 0.0 else 0.0
        self._covered = done
        return q

"""Whether an RTK fix may correct the heading.

A consumer fix only moves the position and the wander (a Schmidt update) while the
course is fused: its slow error of metres would be read as a heading error. An RTK
fixed fix (GGA quality 4) is good to a centimetre or two, five times a second, and its
wander is millimetres: the cross-track drift of the dead reckoning between such fixes
says as much about the heading as the course does (on the simulated ZED-F9P the heading
went 0.71 -> 0.58 deg RMSE, docs/rtk.md), so it corrects the heading too, once the
heading is known well enough for the EKF's linearisation (below
``heading_aiding.rtk_fix_heading_max_sigma_deg``; from a heading tens of degrees off,
the fixes settle it on a wrong one before the course can).

While both wheels stand, no RTK fix corrects the heading (nor the scales): the robot
does not move, so the fixes only see the antenna, and with the antenna off the axle
the EKF reads the guess of its lever arm's direction as knowledge — from the first
fixes at rest, the heading's sigma shrank from 100 deg to 15 deg while it was 135 deg
wrong, and the course then reset it and distrusted the odometry for the run.
"""

from __future__ import annotations

from .augmented import IK, N
from .history import Event

__all__ = [
    "K_LEARNT_SIGMA",
    "STANDING_MPS",
    "RtkRetrust",
    "fix_corrects_heading",
    "scales_learnt",
    "standing",
]

# Both wheels slower than this: standing (encoders at rest count no pulses).
STANDING_MPS = 1e-3
# The yaw-rate scale counts as learnt (the first turns have shown it) below this sigma.
K_LEARNT_SIGMA = 0.05


def scales_learnt(p_flat: list[float]) -> bool:
    """Whether the yaw-rate scale is known (a turn has shown it; its sigma starts at
    0.25): before, an RTK fixed fix correcting the heading moved the unobservable k on
    a straight, 1.0 -> 0.93 in 40 s (0.955 without), which the first turn paid for."""
    return p_flat[IK * (N + 1)] < K_LEARNT_SIGMA * K_LEARNT_SIGMA


def standing(odo: Event | None) -> bool:
    """Whether the odometry step ``odo`` (an ``odo`` history event) had both wheels
    standing; False without one."""
    if odo is None:
        return False
    d = odo.data
    return bool(abs(d[3]) < STANDING_MPS and abs(d[4]) < STANDING_MPS)


def fix_corrects_heading(
    regime: int, default: bool, yaw_var: float, max_var: float, at_rest: bool, learnt: bool
) -> bool:
    """Whether a fix of ``regime`` (4 RTK fixed, 5 RTK float, 1 any other) corrects the
    heading: ``default`` (the rule for every fix: not while a course is fused) for
    other fixes, never for RTK ones while standing (``at_rest``), always for RTK fixed
    ones while the heading's variance is below ``max_var`` and the yaw-rate scale is
    ``learnt`` (:func:`scales_learnt`)."""
    if regime == 1:
        return default
    if at_rest:
        return False
    if regime == 4 and yaw_var < max_var and learnt:
        return True
    return default


class RtkRetrust:
    """When distrusted odometry turns are trusted again on RTK fixed fixes.

    A reset of a known heading (its course rejected or one-sided) distrusts the
    odometry's turns for the run: the before-calibration noise set (0.1 m/s + 20 % a
    wheel) stays in use. With a consumer receiver that is the safe side; with RTK it
    loses the heading it was meant to protect. Its heading sigma stays at 10-30 deg,
    above ``heading_aiding.rtk_fix_heading_max_sigma_deg``, so the centimetre fixes
    stop steering the heading and teaching the scales, and the next float spell
    dead-reckons on wheels believed to 20 %: on the simulated F9P a distrusting reset
    at the first minute left the heading 2-12 deg RMSE over the run and the track
    decimetres off, its heading NEES 0.01. RTK fixed fixes, five a second, check the
    heading far better than the distrust can; after ``retrust_s`` of them, each one
    accepted and no heading reset, the odometry is trusted again (a wheel that really
    turns wrong soon trips the watch again, and the distrust returns).

    Pure: time arrives with each call.
    """

    __slots__ = ("_since", "retrust_s")

    def __init__(self, retrust_s: float) -> None:
        self.retrust_s = retrust_s
        self._since: float | None = None

    def clear(self) -> None:
        """Start the stretch afresh (a heading reset, a distrust)."""
        self._since = None

    def on_fix(self, t: float, regime: int, accepted: bool, distrusted: bool) -> bool:
        """A fix of ``regime`` at ``t`` (s), ``accepted`` or refused, while the
        odometry's turns are ``distrusted`` or not; True when they are to be trusted
        again now."""
        if not distrusted or self.retrust_s <= 0.0 or regime != 4 or not accepted:
            self._since = None
            return False
        if self._since is None:
            self._since = t
            return False
        if t - self._since < self.retrust_s:
            return False
        self._since = None
        return True

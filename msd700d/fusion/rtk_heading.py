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

__all__ = ["K_LEARNT_SIGMA", "STANDING_MPS", "fix_corrects_heading", "scales_learnt", "standing"]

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

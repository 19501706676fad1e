"""Odometry that reports a turn at standstill: a broken sensor, counted, not learnt.

A wheel asymmetry makes the odometry's yaw rate wrong in proportion to the speed, and the
filter learns it (the ``asym`` state). A controller that reports the wheels turning in
opposite directions while the robot stands still (vL = −vR, small), or one wheel creeping
while the other stands, has a constant yaw-rate offset instead: at standstill nothing in
GPS can tell the filter the robot is not turning, so learning it would only teach the
filter to spin. It is counted and shown in status; the operator fixes the controller.

The test runs on one-second windows of slow samples, so per-sample encoder noise (a few
cm/s at 50 Hz) averages out: a window counts as "turning at standstill" when both wheels'
means stay below :data:`STANDSTILL_WHEEL_MPS` and their mean difference exceeds
:data:`TURN_DIFF_MPS` (0.02 m/s: 0.06 rad/s, 3.5 °/s on the MSD700's 0.325 m track; the
one-second mean of the wheel noise, ~0.003 m/s per wheel, stays 5 sigma below it). A real
manoeuvre this slow is unusual for a field robot; a driven spin turns tens of degrees a
second. Any faster sample restarts the window.
"""

from __future__ import annotations

STANDSTILL_WHEEL_MPS = 0.05  # both wheels' one-second means below this: standing (or creeping)
TURN_DIFF_MPS = 0.02  # their mean difference above this: the odometry says it turns
SAMPLE_MAX_MPS = 0.15  # a sample faster than this is driving: the window restarts
WINDOW_S = 1.0


class StandstillTurn:
    """Counts the one-second windows in which the odometry turns a standing robot."""

    __slots__ = ("_dl", "_dr", "_t", "last_yaw_rate", "windows")

    def __init__(self) -> None:
        self._t = self._dl = self._dr = 0.0
        self.windows = 0  # windows counted so far
        self.last_yaw_rate: float | None = None  # rad/s of the last counted window

    def on_wheels(self, v_left: float, v_right: float, dt: float, wheel_base: float) -> bool:
        """Feed one odometry step; True when it completes a window that turns at standstill."""
        if abs(v_left) > SAMPLE_MAX_MPS or abs(v_right) > SAMPLE_MAX_MPS:
            self._t = self._dl = self._dr = 0.0
            return False
        self._t += dt
        self._dl += v_left * dt
        self._dr += v_right * dt
        if self._t < WINDOW_S:
            return False
        t = self._t
        ml, mr = self._dl / t, self._dr / t
        self._t = self._dl = self._dr = 0.0
        if max(abs(ml), abs(mr)) < STANDSTILL_WHEEL_MPS and abs(mr - ml) > TURN_DIFF_MPS:
            self.windows += 1
            self.last_yaw_rate = (mr - ml) / wheel_base
            return True
        return False

"""``calibrate auto``: the A→B procedure without an operator stepping through it.

It watches the odometry and drives :class:`~msd700d.fusion.calibration.Calibration`:

    waiting ──stop──▶ at A (fixes collected) ──drive──▶ moving ──stop──▶ at B ──▶ finish

- a *stop* is both wheels slower than ``stop_speed`` for ``stop_s`` seconds;
- at A, driving off with fewer than ``min_fixes`` fixes collected starts over;
- a drive that turns more than ``max_turn`` (integrated odometry yaw), or ends before
  ``min_baseline`` metres of odometry distance, is not a baseline: the stop where it
  ended becomes the new A;
- at B, ``finish`` is sent once ``min_fixes`` fixes are in; if it is refused (GPS
  baseline too short) or the robot drives off first, B becomes the new A.

Pure: time comes from the odometry samples. Each transition is recorded in ``events``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import Enum

from .calibration import Calibration, CalibrationError


class AutoState(Enum):
    OFF = "off"
    WAITING = "waiting_for_stop"
    AT_A = "at_a"
    MOVING = "moving"
    AT_B = "at_b"
    DONE = "done"


_OFF = AutoState.OFF
_DONE = AutoState.DONE


class AutoCalibration:
    __slots__ = (
        "_finish",
        "_moving_since",
        "_standing_since",
        "cal",
        "events",
        "max_turn",
        "min_baseline",
        "min_fixes",
        "state",
        "stop_s",
        "stop_speed",
    )

    def __init__(
        self,
        cal: Calibration,
        finish: Callable[[], object],
        *,
        stop_speed: float,
        stop_s: float,
        max_turn_rad: float,
        min_fixes: int,
        min_baseline: float,
    ) -> None:
        """``finish`` completes the calibration (the estimator's: it sets the heading) and
        raises CalibrationError when the calibration refuses."""
        self.cal = cal
        self._finish = finish
        self.stop_speed = stop_speed
        self.stop_s = stop_s
        self.max_turn = max_turn_rad
        self.min_fixes = min_fixes
        self.min_baseline = min_baseline
        self.state = AutoState.OFF
        self._standing_since: float | None = None
        self._moving_since: float | None = None
        self.events: list[str] = []

    @property
    def active(self) -> bool:
        # Read once per odometry sample: identity tests, no tuple of enum members.
        state = self.state
        return state is not _OFF and state is not _DONE

    def start(self) -> None:
        self.state = AutoState.WAITING
        self.events = ["started: waiting for a stop"]
        self.cal.step("abort")

    def stop(self) -> None:
        if self.active:
            self.events.append("stopped")
        self.state = AutoState.OFF

    def _log(self, text: str) -> None:
        self.events.append(text)
        del self.events[:-20]

    def _new_a(self, why: str) -> None:
        self._log(f"{why}: new A here")
        self.cal.step("a")
        self.state = AutoState.AT_A

    def on_odometry(self, t: float, v_left: float, v_right: float) -> None:
        """Feed every odometry sample (after the calibration has seen its motion)."""
        if not self.active:
            return
        standing = abs(v_left) < self.stop_speed and abs(v_right) < self.stop_speed
        if standing:
            if self._standing_since is None:
                self._standing_since = t
            self._moving_since = None
        else:
            self._standing_since = None
            if self._moving_since is None:
                self._moving_since = t
        stopped = standing and t - (self._standing_since or t) >= self.stop_s
        cal = self.cal
        st = self.state
        if st is AutoState.WAITING:
            if stopped:
                self._new_a("stopped")
        elif st is AutoState.AT_A:
            if not standing:
                if cal.a.n >= self.min_fixes:
                    cal.step("move")
                    self.state = AutoState.MOVING
                    self._log(f"driving off A with {cal.a.n} fixes")
                else:
                    cal.step("abort")
                    self.state = AutoState.WAITING
                    self._log(f"drove off A with {cal.a.n} fixes: waiting for a stop")
        elif st is AutoState.MOVING:
            if abs(cal.dyaw) > self.max_turn:
                cal.step("abort")
                self.state = AutoState.WAITING
                self._log(f"turned {math.degrees(cal.dyaw):.0f}°: not a baseline")
            elif stopped:
                if cal.distance_m >= self.min_baseline:
                    cal.step("b")
                    self.state = AutoState.AT_B
                    self._log(f"stopped at B after {cal.distance_m:.1f} m")
                else:
                    self._new_a(f"stopped after only {cal.distance_m:.1f} m")
        elif st is AutoState.AT_B:
            if not standing:
                cal.step("abort")
                self.state = AutoState.WAITING
                self._log("drove off B before enough fixes: waiting for a stop")
            elif cal.b.n >= self.min_fixes:
                try:
                    self._finish()
                except CalibrationError as e:
                    self._log(f"refused ({e})")
                    self._new_a("B")
                    return
                self.state = AutoState.DONE
                self._log("calibrated")

    def status(self) -> dict[str, object]:
        return {"state": self.state.value, "events": list(self.events[-5:])}

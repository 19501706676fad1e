"""Is each wheel's reading plausible? A broken encoder must not steer the pose.

A skid-steer's odometry turns a wheel that reads wrong into a turn that is not there: one
side reading zero (a cable off, an encoder dead) while the other drives makes the filter
spin at v/L2 rad/s. The sign of a broken side is that it stops changing while the other
side moves: a real wheel's speed, measured from encoder pulses, never repeats bit for bit
for seconds while the robot drives, whereas a dead or saturated encoder reads the same
value (zero, or its limit) sample after sample.

:class:`WheelHealth` watches that per side: a side whose reading has not changed for
``stuck_s`` while the other side moves (|v| ≥ ``min_speed_mps``) and keeps changing is
*implausible*. A pivot on one stopped track looks the same for a moment, hence a stuck
time of seconds, longer than any pivot of the route. The side is plausible again once it
has been changing for ``recover_s``. Two sides that both hold still are a robot standing
or a quantised constant cruise, never a fault.

While a side is implausible the estimator does not use the wheels for motion: it moves
the pose at the speed the fixes show (:class:`FixVelocity`, or the receiver's speed over
ground) along the current heading, with a noise set that lets the fixes steer it.
"""

from __future__ import annotations

import math
from collections import deque

SIDES = ("left", "right")


class WheelHealth:
    __slots__ = (
        "_changed",
        "_last",
        "_recovering",
        "bad",
        "events",
        "min_speed_mps",
        "onsets",
        "recover_s",
        "stuck_s",
    )

    def __init__(self, stuck_s: float = 3.0, min_speed_mps: float = 0.1, recover_s: float = 1.0):
        self.stuck_s = stuck_s
        self.min_speed_mps = min_speed_mps
        self.recover_s = recover_s
        self._last = [math.nan, math.nan]  # the last reading per side
        self._changed = [-math.inf, -math.inf]  # when it last changed
        self._recovering: float | None = None  # since when the bad side changes again
        self.bad: int | None = None  # 0 left, 1 right
        self.onsets = 0
        # What happened, for the log: (t, side, "implausible" | "plausible", reason).
        self.events: list[tuple[float, str, str, str]] = []

    @property
    def ok(self) -> bool:
        return self.bad is None

    def clear(self) -> None:
        """Forget the readings (an odometry gap); a side found implausible stays so."""
        self._last = [math.nan, math.nan]
        self._changed = [-math.inf, -math.inf]

    def on_wheels(self, t: float, v_left: float, v_right: float) -> bool:
        """One odometry sample; True while both sides are plausible."""
        last = self._last
        changed = self._changed
        if v_left != last[0]:
            last[0] = v_left
            changed[0] = t
        if v_right != last[1]:
            last[1] = v_right
            changed[1] = t
        bad = self.bad
        if bad is None:
            # Cheap first test: both sides changed within the stuck time.
            if t - changed[0] < self.stuck_s and t - changed[1] < self.stuck_s:
                return True
            for side in (0, 1):
                other = 1 - side
                if (
                    t - changed[side] >= self.stuck_s
                    and t - changed[other] < self.stuck_s
                    and abs(last[other]) >= self.min_speed_mps
                ):
                    self.bad = side
                    self.onsets += 1
                    self._recovering = None
                    reason = (
                        f"reads {last[side]:g} m/s unchanged for {t - changed[side]:.1f} s "
                        f"while the {SIDES[other]} wheel moves at {last[other]:.2f} m/s"
                    )
                    self._event(t, SIDES[side], "implausible", reason)
                    return False
            return True
        if changed[bad] == t:  # the bad side moves again
            if self._recovering is None:
                self._recovering = t
        elif t - changed[bad] > 0.5:
            self._recovering = None
        rec = self._recovering
        if rec is not None and t - rec >= self.recover_s:
            self._event(t, SIDES[bad], "plausible", f"changing again for {t - rec:.1f} s")
            self.bad = None
            self._recovering = None
            return True
        return False

    def _event(self, t: float, side: str, state: str, reason: str) -> None:
        if len(self.events) >= 100:  # nobody drains them (a replay): keep the latest
            del self.events[0]
        self.events.append((t, side, state, reason))

    def drain(self) -> list[tuple[float, str, str, str]]:
        """The transitions since the last call (the daemon logs them)."""
        out, self.events = self.events, []
        return out

    def status(self) -> str:
        return "ok" if self.bad is None else f"odometry side {SIDES[self.bad]} implausible"


class FixVelocity:
    """The robot's ground velocity from the last fixes (east, north m/s): a straight
    line fitted to the fixes of the last ``span_s``; or the receiver's own speed and
    course when it sends them (fresher and without the fixes' noise)."""

    __slots__ = ("_fixes", "_sog", "span_s")

    def __init__(self, span_s: float = 4.0) -> None:
        self.span_s = span_s
        self._fixes: deque[tuple[float, float, float]] = deque()
        self._sog: tuple[float, float, float] | None = None  # (t, ve, vn)

    def clear(self) -> None:
        self._fixes.clear()
        self._sog = None

    def on_fix(self, t: float, x: float, y: float) -> None:
        f = self._fixes
        f.append((t, x, y))
        while f and f[0][0] < t - self.span_s:
            f.popleft()

    def on_course(self, t: float, speed: float, yaw: float) -> None:
        """The receiver's speed (m/s) and course (rad CCW from east) at ``t``."""
        self._sog = (t, speed * math.cos(yaw), speed * math.sin(yaw))

    def _fit(self, t: float) -> tuple[float, float, float] | None:
        """(ve, vn, Σ(t − t̄)²) of the straight line through the recent fixes."""
        f = self._fixes
        if len(f) < 3 or t - f[-1][0] > self.span_s:
            return None
        n = len(f)
        tm = sum(p[0] for p in f) / n
        xm = sum(p[1] for p in f) / n
        ym = sum(p[2] for p in f) / n
        stt = sum((p[0] - tm) ** 2 for p in f)
        if stt <= 0:
            return None
        ve = sum((p[0] - tm) * (p[1] - xm) for p in f) / stt
        vn = sum((p[0] - tm) * (p[2] - ym) for p in f) / stt
        return ve, vn, stt

    def velocity(self, t: float) -> tuple[float, float]:
        sog = self._sog
        if sog is not None and t - sog[0] <= 2.0:
            return sog[1], sog[2]
        fit = self._fit(t)
        return (0.0, 0.0) if fit is None else (fit[0], fit[1])

    def along(self, t: float, yaw: float) -> float:
        """The velocity's component along the heading ``yaw`` (m/s)."""
        ve, vn = self.velocity(t)
        return ve * math.cos(yaw) + vn * math.sin(yaw)

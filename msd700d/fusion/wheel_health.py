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
ground) along the current heading, with a noise set that lets the fixes steer it. That
knows no turn; the course over ground brings the heading back while the robot drives,
but a spin on the spot has no course. The good wheel still turns in a spin, and the
speed over ground says it is one (:class:`Pivot`): the robot stands while the good
wheel drives, so the broken side is taken to run at minus the good one — a skid-steer's
spin — and the heading turns at the good wheel's rate.
"""

from __future__ import annotations

import math
from collections import deque

SIDES = ("left", "right")
SOG_FRESH_S = 2.0  # a speed over ground older than this is not used


class WheelHealth:
    __slots__ = (
        "_changed",
        "_hold",
        "_last",
        "_recovering",
        "bad",
        "events",
        "held",
        "hold_s",
        "min_speed_mps",
        "onsets",
        "recover_s",
        "stuck_s",
    )

    def __init__(
        self,
        stuck_s: float = 3.0,
        min_speed_mps: float = 0.1,
        recover_s: float = 1.0,
        hold_s: float = 0.5,
    ):
        self.stuck_s = stuck_s
        self.min_speed_mps = min_speed_mps
        self.recover_s = recover_s
        self._last = [math.nan, math.nan]  # the last reading per side
        self._changed = [-math.inf, -math.inf]  # when it last changed
        self._recovering: float | None = None  # since when the bad side changes again
        self.hold_s = hold_s
        # The shorter of the two, for the per-sample first test (both are fixed).
        self._hold = min(hold_s, stuck_s)
        self.held: int | None = None  # a side stuck for hold_s, not yet found implausible
        self.bad: int | None = None  # 0 left, 1 right
        self.onsets = 0
        # What happened, for the log: (t, side, "implausible" | "plausible", reason).
        self.events: list[tuple[float, str, str, str]] = []

    def held_for(self, t: float) -> float:
        """How long the held side has stood (s), 0 if none."""
        return 0.0 if self.held is None else t - self._changed[self.held]

    @property
    def ok(self) -> bool:
        return self.bad is None

    def clear(self) -> None:
        """Forget the readings (an odometry gap); a side found implausible stays so."""
        self._last = [math.nan, math.nan]
        self._changed = [-math.inf, -math.inf]
        self.held = None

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
            # Cheap first test: both sides changed within the hold (or stuck) time.
            hold = self._hold
            if t - changed[0] < hold and t - changed[1] < hold:
                self.held = None
                return True
            held = self._standing(t, hold)
            was = self.held
            if held is None and was is not None and t - changed[was] >= hold:
                # The other side stopped too, the held one still unchanged: still held.
                # A side stuck at its limit (2 m/s) while the robot stands would turn it
                # at 6 rad/s, never found implausible with the other side standing
                # (broken_encoder, seed 8009: 100° off in 2 s at a stop); a pivot's
                # standing side held on at a stop changes nothing (both read 0).
                held = was
            self.held = held
            if t - changed[0] < self.stuck_s and t - changed[1] < self.stuck_s:
                return True
            side = self._standing(t, self.stuck_s)
            if side is None:
                return True
            other = 1 - side
            self.bad = side
            self.held = None
            self.onsets += 1
            self._recovering = None
            reason = (
                f"reads {last[side]:g} m/s unchanged for {t - changed[side]:.1f} s "
                f"while the {SIDES[other]} wheel moves at {last[other]:.2f} m/s"
            )
            self._event(t, SIDES[side], "implausible", reason)
            return False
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

    def _standing(self, t: float, limit: float) -> int | None:
        """The side whose reading has not changed for ``limit`` s while the other's has
        and that other moves (at most one side can be so), or None."""
        last = self._last
        changed = self._changed
        for side in (0, 1):
            other = 1 - side
            if (
                t - changed[side] >= limit
                and t - changed[other] < limit
                and abs(last[other]) >= self.min_speed_mps
            ):
                return side
        return None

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

    __slots__ = ("_fixes", "_sog", "_var", "span_s")

    def __init__(self, span_s: float = 4.0) -> None:
        self.span_s = span_s
        self._fixes: deque[tuple[float, float, float]] = deque()
        self._sog: tuple[float, float, float] | None = None  # (t, ve, vn)
        self._var = 0.0  # the latest fix's white variance per axis (m²)

    def clear(self) -> None:
        self._fixes.clear()
        self._sog = None

    def on_fix(self, t: float, x: float, y: float, var: float = 0.0) -> None:
        """A fix at ``t`` with its white (epoch-to-epoch) variance per axis ``var``."""
        f = self._fixes
        if math.isfinite(var) and var > 0.0:
            self._var = var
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

    def sog(self, t: float) -> tuple[float, float, float] | None:
        """The receiver's last (epoch, ve, vn) if at most :data:`SOG_FRESH_S` old."""
        sog = self._sog
        return sog if sog is not None and t - sog[0] <= SOG_FRESH_S else None

    def velocity(self, t: float) -> tuple[float, float]:
        sog = self.sog(t)
        if sog is not None:
            return sog[1], sog[2]
        fit = self._fit(t)
        return (0.0, 0.0) if fit is None else (fit[0], fit[1])

    def along(self, t: float, yaw: float) -> float:
        """The velocity's component along the heading ``yaw`` (m/s)."""
        ve, vn = self.velocity(t)
        return ve * math.cos(yaw) + vn * math.sin(yaw)

    def along_known(self, t: float, yaw: float, z: float = 3.0) -> bool:
        """Whether :meth:`along` is known beyond its noise: from the receiver's own
        speed and course (Doppler, a few cm/s), or from the line through the fixes when
        it is ``z`` of its standard errors (the fixes' white sigma / √Σ(t − t̄)²) from
        zero. Four 1 Hz fixes of a consumer receiver (1.2 m white) give ±0.4 m/s, and
        across a start from standstill the line is not even one: believed, it turned a
        right heading round (broken_encoder, seed 8002: 180° off until the next course)."""
        if self.sog(t) is not None:
            return True
        fit = self._fit(t)
        if fit is None or not self._var > 0.0:
            return False
        ve, vn, stt = fit
        a = ve * math.cos(yaw) + vn * math.sin(yaw)
        return a * a * stt > z * z * self._var


class Pivot:
    """Whether a robot with one implausible side is spinning on the spot.

    At each speed over ground the good wheel's reading at that epoch (its own samples,
    kept for ``span_s``, so the receiver's latency does not mistake a start for a spin)
    is set against the speed along the heading: the good wheel moving at
    ``min_speed_mps`` or more while the robot moves less than ``ratio`` of it is a spin.
    The verdict holds until the next epoch, and only while the good wheel keeps doing
    what it did then (same direction, not much faster): a spin that turns into a drive
    between two epochs must not turn the heading at a drive's wheel speed.
    """

    __slots__ = ("_drive_t", "_samples", "_was", "min_speed_mps", "ratio", "span_s")

    def __init__(self, min_speed_mps: float = 0.1, ratio: float = 0.3, span_s: float = 3.0):
        self.min_speed_mps = min_speed_mps
        self.ratio = ratio
        self.span_s = span_s
        self._samples: deque[tuple[float, float]] = deque()
        self._was = False  # the last verdict
        self._drive_t = -math.inf  # the latest epoch that saw the good wheel drive it

    def clear(self) -> None:
        self._samples.clear()
        self._was = False
        self._drive_t = -math.inf

    def onset(self, t: float, v_good: float, spinning: bool) -> float:
        """Called with each verdict of :meth:`spinning`: at a spin's first verdict, the
        good wheel's travel (m, signed) since the spin began, which no turn was made for
        (the verdict comes at the first epoch inside the spin, up to a receiver period
        and its latency late: at 1 Hz most of a one-second spin); 0 otherwise. The spin
        began where the good wheel's run of motion in this direction at about this
        speed began (a drive that becomes a spin the same way is not part of it:
        broken_encoder, seed 8003, 15.3° -> 34.6° once the epochs closed at once put the
        last drive epoch half a second before the spin), and not before the latest
        epoch that saw the robot drive."""
        was, self._was = self._was, spinning
        if not spinning or was:
            return 0.0
        travel = 0.0
        later = t
        for ts, v in reversed(self._samples):
            if ts <= self._drive_t or v * v_good <= 0.0 or abs(v) < self.min_speed_mps:
                break
            if abs(v - v_good) > 0.5 * abs(v_good) + self.min_speed_mps:
                break  # another manoeuvre: a drive that became a spin the same way
            travel += v * (later - ts)
            later = ts
        return travel

    def on_good(self, t: float, v_good: float) -> None:
        """The good wheel's reading (odometry units) at ``t``."""
        s = self._samples
        s.append((t, v_good))
        while s and s[0][0] < t - self.span_s:
            s.popleft()

    def _good_at(self, t: float) -> float | None:
        best = None
        for ts, v in self._samples:
            if ts > t:
                break
            best = v
        return best

    def spinning(
        self, t: float, v_good: float, sog: tuple[float, float, float] | None, yaw: float
    ) -> bool:
        """``v_good`` the good wheel now; ``sog`` the receiver's (epoch, ve, vn) or None;
        ``yaw`` the heading (the speed is taken along it)."""
        if sog is None:
            return False
        then = self._good_at(sog[0])
        if then is None or abs(then) < self.min_speed_mps:
            return False
        if v_good * then <= 0.0 or abs(v_good) > 2.0 * abs(then) + self.min_speed_mps:
            return False  # the wheel does something else since the epoch
        along = sog[1] * math.cos(yaw) + sog[2] * math.sin(yaw)
        if abs(along) < self.ratio * abs(then):
            return True
        self._drive_t = max(self._drive_t, sog[0])
        return False

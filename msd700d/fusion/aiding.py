"""The aiding measurements: the course and speed over ground of a GPS epoch, the chord
between two fixes when a receiver sends no course, and the compass.

Each is fused as an event through the history (``_fuse_at``), so a late fix rewound to
before it re-applies it; the heading measurements are shown to the heading watch
(``fusion.heading_trust``), which may reset the heading to them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from ..messages import GpsEpoch, Heading
from ._generated import body_rates
from .augmented import IASYM, IC, IK
from .chord import Chord
from .estimator_state import LOST_YAW_VAR, EstimatorState, gps_regime
from .history import Event
from .motion import heading_to_yaw, wrap_angle
from .spin_turn import k_rel_var

# How long the odometry's yaw rate is averaged for the antenna's sideways speed in the
# course and speed over ground: ten 50 Hz samples, a 5 Hz receiver's period, short
# against a turn's onset (0.1 s, 0.5 s and 1 s did worse on the rtk, latency and
# random presets, docs/rtk.md).
_LEVER_RATE_SPAN_S = 0.2
# The largest lever-arm angle of a spin exit's course: beyond it the antenna's sideways
# speed, still turning and slow, is most of the course (latency, seed 7002: 1.5 -> 2.0°
# with them; the timing of a 5 Hz receiver 0.35 s late is not known to that).
_SPIN_EXIT_MAX_LEVER_RAD = math.radians(10.0)
# A track fit whose wheel asymmetry is this many of its sigmas from zero has seen one.
_ASYM_SEEN_Z = 3.0


class AidingMixin(EstimatorState):
    """The estimator's course, speed, chord and compass measurements."""

    def on_epoch(self, m: GpsEpoch) -> None:
        self.stats["epochs"] += 1
        if m.sigma_lat is not None and m.sigma_lon is not None:
            s = math.sqrt(0.5 * (m.sigma_lat**2 + m.sigma_lon**2))
            if math.isfinite(s) and s > 0:
                self._gst = (m.t, s)
                self._gst_by_regime[gps_regime(m.quality)] = s
        if m.lat is None or m.quality == 0 or m.status == "V":
            return
        h = self.cfg.heading_aiding
        if m.quality in (4, 5):
            self._gps_motion(
                m.t,
                m.speed_mps,
                m.course_deg,
                h.rtk_speed_sigma_mps,
                h.rtk_max_yaw_rate_rad_s,
                steady=True,
                # In a float spell the course alone holds the heading (docs/accuracy.md).
                course_sigma=h.rtk_float_course_sigma_mps if m.quality == 5 else None,
            )
        else:
            self._gps_motion(
                m.t, m.speed_mps, m.course_deg, h.speed_sigma_mps, h.turn_max_yaw_rate_rad_s
            )

    def _gps_motion(
        self,
        t: float,
        speed: float | None,
        course_deg: float | None,
        sigma: float,
        max_rate: float | None = None,
        steady: bool = False,
        course_sigma: float | None = None,
    ) -> None:
        """Fuse the epoch's speed and course over ground when they mean something: the
        robot drives straight (|ω| ≤ ``max_yaw_rate_rad_s``) or turns at most
        ``max_rate``, faster than ``min_speed_mps`` by the odometry at the epoch's time.
        ``steady``: with the antenna off the axle, only on a steady turn (RTK: a course
        of a degree, against which the lever arm's angle at a turn's change is a bias;
        a consumer course of 5-10° gained from the turns' changes too, random seeds
        8004 and 8015 4.3 / 4.6° against 6.0 / 5.3° without them).
        ``sigma``: the velocity's, per axis (m/s); ``course_sigma``: the course's, if
        not ``sigma``."""
        h = self.cfg.heading_aiding
        onset = h.max_yaw_rate_rad_s
        if max_rate is None:
            max_rate = onset
        if not h.enabled or not self.initialised or speed is None:
            return
        t_meas = t - self.cfg.gps.delay_s
        if course_deg is not None and math.isfinite(speed) and math.isfinite(course_deg):
            # Slow or turning too: a robot on one wheel needs it to tell a spin (standing).
            self.fix_velocity.on_course(t_meas, speed, heading_to_yaw(course_deg))
        if not math.isfinite(speed) or speed < h.min_speed_mps:
            return
        odo = self.history.event_before(t_meas, "odo")
        if odo is None:
            self.stats["course_late"] += 1
            return
        v, w = odo.data[0], odo.data[1]
        spin_exit = False
        if abs(v) < h.min_speed_mps or abs(w) > max_rate:
            # Slow or turning: only as the first course after a spin (spin_exit_var).
            spin_exit = (
                h.spin_exit_course_ratio > 0.0
                and abs(w) <= h.spin_exit_max_yaw_rate_rad_s
                and not steady
                and (
                    (self.spin.pending and abs(v) >= 0.5 * h.min_speed_mps)
                    or self._fallback_heading_lost()
                )
            )
            if not spin_exit:
                return
            if abs(v) < 0.5 * h.min_speed_mps:
                # The fallback's speed is the fixes' velocity along the lost heading:
                # the receiver's own says how fast the robot goes (forward: a robot
                # reversing is turned round by the fallback's own test).
                v = speed
                self.stats["course_at_receiver_speed"] += 1
        if self.cfg.robot.gps_offset_m:
            since = self._mean_yaw_rate_since(t_meas)
            w = self._mean_yaw_rate(t_meas, w)
            # A turn starting at the epoch (or, on a steady turn, changing): its lever-arm
            # angle is not known yet.
            if not spin_exit and (
                abs(since) > max_rate or (steady and max_rate > onset and abs(since - w) > onset)
            ):
                return
        if spin_exit:
            if course_deg is not None and math.isfinite(course_deg):
                self._course(t, t_meas, speed, course_deg, v, w, sigma, spin_exit=True)
            return
        if h.speed_enabled and self.cfg.filter.speed_scale_sigma > 0 and self.wheels.ok:
            self._speed(speed, v, w, sigma)
        if course_deg is not None and math.isfinite(course_deg):
            cs = sigma if course_sigma is None else course_sigma
            self._course(t, t_meas, speed, course_deg, v, w, cs)

    def _mean_yaw_rate(self, t_meas: float, w: float) -> float:
        """The odometry's yaw rate averaged over :data:`_LEVER_RATE_SPAN_S` up to
        ``t_meas`` (``w``, the last sample's, without history).

        With the antenna off the axle, the course and speed over ground see the turn
        as the antenna's sideways speed ω·l. One odometry sample's ω carries the wheels'
        noise (at 50 Hz, ~0.04 rad/s: 0.7° of predicted course at 1 m/s with the antenna
        0.3 m ahead), which the true course does not have; against a course of a degree
        that noise in the regressor drags the yaw-rate scale towards 0 (errors in
        variables) and puts degrees into the heading. The receiver's Doppler velocity is
        itself smoothed; so is the predicted ω·l."""
        return _mean_odo_rate(self.history.events_between(t_meas - _LEVER_RATE_SPAN_S, t_meas), w)

    def _mean_yaw_rate_since(self, t_meas: float) -> float:
        """The odometry's mean yaw rate from ``t_meas`` to now (0 without samples).

        At a turn's onset the sample before the epoch may still be under
        ``max_yaw_rate_rad_s`` while the antenna already swings sideways: with the
        antenna 0.3 m ahead, 0.3 rad/s at 0.7 m/s is 7° of course the averaged ω before
        the epoch does not see. Believed to 1.6°, such a course put 9° into the heading
        and, through the turn's correlation, moved the yaw-rate scale by 40 % (rtk
        preset, seed 7005). The samples since the epoch (a GPS delay's worth) show it."""
        return _mean_odo_rate(self.history.events_after(t_meas), 0.0)

    def _speed(self, speed: float, v: float, w: float, sigma: float) -> None:
        """The speed over ground (from Doppler: free of the position's wander) against
        the odometry's: the speed scale c. The scale changes slowly, so it is fused now."""
        h = self.cfg.heading_aiding
        t_now = self._last_odo_t
        assert t_now is not None  # an odometry event exists
        var = sigma * sigma
        self._fuse_at(t_now, "spd", (speed, var, v, w, h.gate_nis), "speed")

    def _fuse_at(self, t: float, kind: str, data: tuple[Any, ...], name: str) -> bool | None:
        """Fuse a measurement event at ``t`` (now, in practice) through the history, so a
        late fix rewound to before it re-applies it; counts ``{name}_used``,
        ``{name}_rejected`` (the gate) or ``{name}_late`` (older than the history)."""
        ok = self.history.insert(self.ekf, t, kind, data, self._apply)
        self.stats[
            f"{name}_late" if ok is None else f"{name}_used" if ok else f"{name}_rejected"
        ] += 1
        return ok

    def _course(
        self,
        t: float,
        t_meas: float,
        speed: float,
        course_deg: float,
        v: float,
        w: float,
        speed_sigma: float,
        spin_exit: bool = False,
    ) -> None:
        """Fuse the epoch's course over ground as a heading measurement (``spin_exit``:
        one outside the speed and turn limits, see :meth:`_spin_exit_var`)."""
        h = self.cfg.heading_aiding
        sigma = max(math.atan2(speed_sigma, speed), math.radians(h.sigma_floor_deg))
        # The course is ~one GPS period old when its epoch closes. Rather than rewinding a
        # whole period (~50 re-predictions, most of a replay's cost), carry it to now by
        # the heading change the filter itself predicted since then: the odometry turn
        # over a second of straight driving is known to a small fraction of a degree,
        # and a yaw correction fused now instead of then moves the position by
        # (speed × period × correction), ~3 cm for a 2° correction at 1 m/s.
        turn = 0.0  # predicted by the odometry alone, not by updates since then
        for e in self.history.events_after(t_meas):
            if e.kind == "odo":
                turn += e.turn  # k·(ω − asym·v/L2)·dt by the state before the step
        z = wrap_angle(heading_to_yaw(course_deg) + turn)
        var = sigma * sigma
        if spin_exit:
            widened = self._spin_exit_var(var, v, w, turn)
            if widened is None:
                return
            var = widened
        if w != 0.0 and self.cfg.robot.gps_offset_m:
            z, w = self._course_at_axle(z, v, w)
        t_now = self._last_odo_t if self._last_odo_t is not None else t
        if spin_exit:
            # The heading itself (a reversing robot's course is its heading's opposite),
            # fused with the position kept: see update_yaw_consider.
            yaw = wrap_angle(z + math.pi) if v < 0.0 else z
            ok = self._fuse_at(t_now, "yawc", (yaw, var, h.gate_nis), "course")
            if ok:
                self.stats["course_spin_exit"] += 1
        else:
            ok = self._fuse_at(t_now, "crs", (z, var, v, w, h.gate_nis), "course")
        if ok is None:
            return
        if ok:
            self._last_course_t = t
            self.spin.pending = False  # the heading is observed again
        reason = self._watch("course", ok, t_meas)
        if reason is not None:
            hp, _row = self.ekf.course_prediction(v, w)
            # Course and heading disagree for good: take the course (the heading may have
            # been set wrong by hand, or a spin with an unlearnt yaw-rate scale).
            yaw = self.ekf.yaw + wrap_angle(z - hp)
            self._reset_heading(t_now, "course", reason, yaw, sigma * sigma)

    def _fallback_heading_lost(self) -> bool:
        """A side of the odometry is implausible and the heading is lost: the fallback
        then moves the robot at the fixes' velocity along that heading, so the
        odometry's speed at a course is near zero however fast the robot goes, and the
        courses that would find the heading were refused as too slow (broken_encoder,
        seed 5002: 110° for 2 s more after driving off at 0.4 m/s)."""
        return not self.wheels.ok and self.ekf.cov3()[8] > LOST_YAW_VAR

    def _spin_exit_var(self, var: float, v: float, w: float, turn: float) -> float | None:
        """The variance of a course outside the speed and turn limits, or None if the
        heading is known well enough without it (its sigma below
        ``spin_exit_course_ratio`` times the course's).

        After a spin whose turn is not known (the skid not learnt yet, a slide) the robot
        drives off still turning, slower by the odometry than min_speed_mps at the first
        epoch that sees it move; the next epoch is a GPS period later, so waiting
        holds a heading 50-100° off for a second more (skid_2_0, seeds 7000 and
        7009). Such a course is worth having while the heading is that uncertain, with
        what the turn adds to its error: the rate times the epoch's timing, the yaw-rate
        scale's relative sigma times the turn it is carried forward by, and times the
        lever arm's angle taken out at that scale."""
        h = self.cfg.heading_aiding
        ekf = self.ekf
        k = ekf.s[IK]
        wt = k * w * h.spin_exit_timing_s
        rel = k_rel_var(ekf)
        var += wt * wt + rel * turn * turn
        if self.cfg.robot.gps_offset_m:
            lever = self._lever_angle(v, w)
            if abs(lever) > _SPIN_EXIT_MAX_LEVER_RAD:
                return None
            var += rel * lever * lever
        ratio = h.spin_exit_course_ratio
        if ekf.cov3()[8] < ratio * ratio * var:
            return None
        return var

    def _course_at_axle(self, z: float, v: float, w: float) -> tuple[float, float]:
        """(the course less the lever arm's sideways angle, 0): the course as the axle's.

        With the antenna L1 ahead, the course is the heading plus atan2(k·ω·L1, c·v).
        Left in the measurement function, its derivative by k is ω·L1/v, ω the averaged
        odometry yaw rate, wheel noise and all; the course's innovation carries the
        same noise (the predicted course has it, the true one not), so every course
        moved k towards 0 (errors in variables): with a course believed to the sim's
        honest 1.6° at 0.7 m/s, k fell 1.0 → 0.6 in 30 s of straight driving before
        the calibration. The angle is taken out here at the current k instead: the
        course then says nothing about k (it is driven straight, where its lever-arm
        term is a few degrees at most); the turns and the fixes learn k."""
        return wrap_angle(z - self._lever_angle(v, w)), 0.0

    def _lever_angle(self, v: float, w: float) -> float:
        """The course's sideways angle from the antenna ``gps_offset_m`` ahead of the
        axle, atan2(k·ω·L1, c·v) at the filter's scales and asymmetry (0 or π taken off
        for a robot reversing)."""
        s = self.ekf.s
        vb, wb = body_rates(s[IK], s[IC], s[IASYM], v, w, self._l2)
        return math.atan2(wb * self.cfg.robot.gps_offset_m, vb) - math.atan2(0.0, vb)

    def _course_recent(self, t: float) -> bool:
        """Whether a course over ground was fused within ``course_recent_s`` before ``t``:
        it then observes the heading, and the weaker heading sources stand aside."""
        last = self._last_course_t
        return last is not None and t - last <= self._course_recent_s

    def _chords_live(self, t: float) -> bool:
        """Whether the chord tracker follows the drive: only while a chord or the yaw
        estimator could be used (no course fused for ``course_recent_s``), so a receiver
        with a course pays nothing for it. It starts afresh each time it comes on."""
        live = self._chords_wanted and not self._course_recent(t)
        if live and not self._chords_were_live:
            self.chords.clear()
            if self.track_fit is not None:
                self.track_fit.clear()
        self._chords_were_live = live
        return live

    def _chord(self, t: float, c: Chord) -> None:
        """Fuse a fix-to-fix chord as a heading measurement, unless the course is in use.

        The chord gives the yaw at its first fix; the odometry's turn since then carries
        it to now (the same turn the filter predicted, so the innovation is the one at
        the first fix), where it is fused as a plain yaw measurement.
        """
        h = self.cfg.heading_aiding
        if not h.enabled or not h.chord_enabled:
            return
        if self._course_recent(t):
            return  # a course was fused recently: it says the same, better
        var = max(c.var, math.radians(h.sigma_floor_deg) ** 2)
        z = wrap_angle(c.yaw_a + c.turn_since_a)
        t_now = self._last_odo_t if self._last_odo_t is not None else t
        ekf = self.ekf
        pyy = ekf.cov3()[8]
        if pyy > h.chord_fuse_ratio**2 * var:
            ok = self._fuse_at(t_now, "yaw", (z, var, h.gate_nis), "chord")
            if ok is None:  # pragma: no cover - t_now is the latest event
                return
            reason = self._watch("chord", ok, t)
        else:
            # The filter has drawn the heading from these very fixes: the chord checks it
            # (the heading watch sees its innovation, a refusal counts towards a reset)
            # and is not fused a second time (docs/accuracy.md, "chords that check").
            y = wrap_angle(z - ekf.yaw)
            nis = y * y / (pyy + var)
            ok = nis <= h.gate_nis
            self.stats["chord_checked" if ok else "chord_rejected"] += 1
            reason = self.watch.on_innovation("chord", y, nis, ok, t)
        if reason is not None:
            self._reset_heading(t_now, "chord", reason, z, var)

    def _track_fit(self, t: float, zx: float, zy: float, white_var: float, bias_var: float) -> None:
        """Show the track fit an accepted fix (while the chords are live: no course); when
        a window closes, fuse what it says about the odometry's scales (k, c and the
        wheel asymmetry), its variance inflated by ``track_fit_variance_factor``."""
        tf = self.track_fit
        if tf is None:
            return
        fit = tf.on_fix(t, zx, zy, white_var, bias_var, self.chords.tau_s)
        if fit is None:
            return
        h = self.cfg.heading_aiding
        a, var_a = fit.scales[2], fit.cov[2][2]
        if a * a > _ASYM_SEEN_Z**2 * var_a:
            # The track's shape shows an asymmetry, which the heading's narrow start
            # (against the wander) would make the filter explain by the yaw-rate scale.
            self._open_asymmetry(self.cfg.filter.wheel_asymmetry_course_sigma, "track_fit")
        t_now = self._last_odo_t if self._last_odo_t is not None else t
        for m in fit.measurements:
            var = m.var * h.track_fit_variance_factor
            self._fuse_at(t_now, "scl", (m.h, m.z, var, h.gate_nis), "track_fit")

    def on_heading(self, m: Heading) -> None:
        """Fuse a compass heading as a yaw measurement (innovation-gated like the course).

        Unlike the course it needs no motion, and unlike the course it is never imposed
        after repeated rejections: a magnetometer next to motors and steel can be off for
        good, and a rejected compass is only counted (``compass_rejected``).
        """
        if not self.initialised:
            self.stats["compass_before_first_fix"] += 1
            return
        if not (math.isfinite(m.heading_deg) and math.isfinite(m.sigma_deg) and m.sigma_deg > 0):
            self.stats["compass_rejected:not_finite"] += 1
            return
        var = math.radians(m.sigma_deg) ** 2
        z = heading_to_yaw(m.heading_deg)
        gate = self.cfg.heading_aiding.gate_nis
        # Through the history, so a late fix fused before it does not drop its effect.
        t = max(m.t, self._last_odo_t) if self._last_odo_t is not None else m.t
        ok = self._fuse_at(t, "yaw", (z, var, gate), "compass")
        if ok is not None:
            self._watch("compass", ok, m.t)


def _mean_odo_rate(events: Iterable[Event], default: float) -> float:
    """The odometry events' yaw rate averaged by their dt (``default`` without any)."""
    num = den = 0.0
    for e in events:
        if e.kind == "odo":
            num += e.data[1] * e.data[2]
            den += e.data[2]
    return num / den if den > 0 else default

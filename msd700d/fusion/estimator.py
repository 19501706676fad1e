"""The estimator: messages in, poses out. Pure and synchronous.

It owns the filter (``fusion.augmented``: pose, yaw-rate and speed scales, GPS wander),
the datum, the heading calibration and the choice of noise set, and it turns each
message into at most one pose:

- ``WheelSpeeds`` → predict (the document's mode 0 when no fix follows) → a ``Pose``;
- ``GpsFix`` → gated on quality, satellites and HDOP; the first initialises the state
  (and the datum, if the config has none); later ones update it at their epoch
  (arrival − ``gps.delay_s``, by rewinding a short history) unless the innovation gate
  rejects them — and after ``reject_limit`` rejections in a row, or ``reject_timeout_s``
  of them, the position is reset to GPS so the filter can never lock GPS out; fixes also
  feed the calibration at A and B;
- ``GpsEpoch`` → its GST sigmas (used for the next fixes), its course over ground,
  fused as a heading measurement, and its speed over ground, a measurement of the
  odometry's speed scale, both while driving straight fast enough; a receiver that
  sends no course gets the chord between two fixes on a straight drive instead
  (``fusion.chord``);
- ``Heading`` → the optional compass, a gated yaw measurement;
- ``Command`` → calibration steps (``auto`` included), ``set_heading`` and ``reset``.

What it has learnt about the robot (the scales) can start a later run (``learned`` /
``start_from``; the daemon keeps it in ``filter.learned_state_file``).

Time comes only from the messages (``t``), so a replay reproduces a live run exactly.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from ..config import Config, NoiseConfig
from ..messages import Command, GpsEpoch, GpsFix, Heading, Message, Pose, WheelSpeeds
from ._generated import body_rates
from .augmented import (
    C_RANGE,
    IASYM,
    IBX,
    IBY,
    IC,
    IK,
    IX,
    IY,
    IYAW,
    K_RANGE,
    AugmentedEkf,
    AugmentedNoise,
    N,
)
from .autocal import AutoCalibration
from .calibration import Calibration, CalibrationError, CalState
from .chord import Chord, ChordTracker
from .consistency import NisMonitor
from .geodesy import Datum, LocalFrame
from .heading_watch import HeadingWatch, WatchParams
from .history import Event, History
from .motion import wrap_angle
from .odometry_check import StandstillTurn
from .receiver_model import ReceiverModel
from .wheel_health import FixVelocity, WheelHealth
from .yaw_gsf import GsfParams, MotionYaw

_HALF_PI = 0.5 * math.pi
# Heading variances (rad²) above which it counts as lost, and below which as found again.
_LOST_YAW_VAR = math.radians(20.0) ** 2
_FOUND_YAW_VAR = math.radians(8.0) ** 2


def heading_to_yaw(deg: float) -> float:
    """Degrees clockwise from north → radians CCW from east, in (−π, π]."""
    return wrap_angle(_HALF_PI - math.radians(deg))


def yaw_to_heading(yaw: float) -> float:
    """Radians CCW from east → degrees clockwise from north, in [0, 360)."""
    h = (90.0 - math.degrees(yaw)) % 360.0
    return 0.0 if h >= 360.0 else h


def _noise(n: NoiseConfig) -> AugmentedNoise:
    return AugmentedNoise(
        n.wheel_sigma_mps, n.wheel_sigma_frac, n.yaw_rate_density, n.yaw_rate_frac, n.document_sigma
    )


# How long the odometry's yaw rate is averaged for the antenna's sideways speed in the
# course and speed over ground: ten 50 Hz samples, a 5 Hz receiver's period, short
# against a turn's onset (0.1 s, 0.5 s and 1 s did worse on the rtk, latency and
# random presets, docs/rtk.md).
_LEVER_RATE_SPAN_S = 0.2


class Estimator:
    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        r = cfg.robot
        f = cfg.filter
        self._noise_before = _noise(cfg.noise.before)
        self._noise_after = _noise(cfg.noise.after)
        self.ekf = AugmentedEkf(
            r.wheel_base_m,
            r.gps_offset_m,
            self._noise_before,
            document_noise=f.process_noise == "document",
            tau_b=cfg.gps.bias_tau_s,
            k_density=f.yaw_rate_scale_density if f.yaw_rate_scale_sigma > 0 else 0.0,
            c_density=f.speed_scale_density if f.speed_scale_sigma > 0 else 0.0,
            asym_density=f.wheel_asymmetry_density if f.wheel_asymmetry_sigma > 0 else 0.0,
            asym_max=f.wheel_asymmetry_max,
        )
        self.history = History(f.history_s)
        d = cfg.datum
        self.frame: LocalFrame | None = None
        if d.lat is not None and d.lon is not None:
            self.frame = LocalFrame(Datum(d.lat, d.lon, d.alt or 0.0))
        bp = cfg.bandpass
        self._bp = (bp.low_rad_s, bp.high_rad_s, bp.gain) if bp.enabled else None
        self._l2 = r.wheel_base_m
        # The scales' start (value, sigma): the config's, or an earlier run's (start_from).
        self._k0 = (cfg.filter.yaw_rate_scale, cfg.filter.yaw_rate_scale_sigma)
        self._c0 = (1.0, cfg.filter.speed_scale_sigma)
        self._a0 = (0.0, cfg.filter.wheel_asymmetry_sigma)
        # The learnt states' physical bounds: one sitting on its bound is reported.
        self._bounded = [
            (name, i, lo, hi)
            for name, i, (lo, hi), sigma in (
                ("yaw_rate_scale", IK, K_RANGE, f.yaw_rate_scale_sigma),
                ("speed_scale", IC, C_RANGE, f.speed_scale_sigma),
                ("wheel_asymmetry", IASYM, self.ekf.asym_range, f.wheel_asymmetry_sigma),
            )
            if sigma > 0
        ]
        self.at_bound: set[str] = set()
        self.standstill = StandstillTurn()
        self.warnings: list[tuple[str, dict[str, Any]]] = []  # for the daemon's log
        self._apply = self._apply_event
        self._chords_were_live = False
        self.stats: Counter[str] = Counter()
        self._new_calibration()
        self.initialised = False
        self.calibrated = False
        self.last_fix_t: float | None = None
        self.last_fix: GpsFix | None = None
        self.last_pose: Pose | None = None
        self._last_odo_t: float | None = None
        self._gst: tuple[float, float] | None = None  # (t, per-axis sigma m)
        self._regime_q: int | None = None  # the last used fix's regime (4, 5 or 1)
        self._rejects = 0
        self._reject_since: float | None = None
        self._last_course_t: float | None = None
        h = cfg.heading_aiding
        self.chords = ChordTracker(
            r.gps_offset_m,
            h.chord_min_length_m,
            h.chord_max_span_s,
            h.chord_max_yaw_rate_rad_s,
            cfg.gps.bias_tau_s,
        )
        hw = cfg.heading_watch
        self.watch = HeadingWatch(
            WatchParams(
                window=hw.window,
                one_sided_z=hw.one_sided_z,
                gate=h.gate_nis,
                hold_s=hw.trust_hold_s,
                gsf_confident=math.radians(hw.gsf_confident_sigma_deg),
                gsf_handover=hw.gsf_handover_ratio,
                gsf_disagree_s=hw.gsf_disagree_s,
                lateral_window=hw.lateral_window,
                lateral_t=hw.lateral_t,
                lateral_min_m=hw.lateral_min_m,
            ),
            {"course": h.reject_limit, "chord": h.chord_reject_limit},
        )
        gsf = GsfParams(
            n_models=hw.gsf_models,
            yaw_noise_frac=hw.gsf_yaw_noise_frac,
            yaw_noise_per_m=math.radians(hw.gsf_yaw_noise_deg_per_sqrt_m),
            lever_arm=r.gps_offset_m,
        )
        self.motion_yaw = (
            MotionYaw(gsf, hw.gsf_min_interval_s, cfg.gps.bias_tau_s) if hw.gsf_enabled else None
        )
        self.heading_events: list[str] = []  # the latest few, for status and the log
        self.heading_events_total = 0
        self.implied_asymmetry: tuple[float, float | None] | None = None
        self.odometry_turn_distrusted = False
        rm = cfg.receiver_model
        self.receiver = ReceiverModel(
            cfg.gps.bias_fraction,
            cfg.gps.bias_tau_s,
            enabled=rm.enabled,
            window_s=rm.window_s,
            min_time_s=rm.min_time_s,
            prior_sd=rm.prior_sd,
            drift_frac=rm.drift_frac,
        )
        self.fix_nis = NisMonitor(rm.nis_window)
        self._fix_nis = math.nan
        wh = cfg.wheel_health
        self.wheels = WheelHealth(
            wh.stuck_s if wh.enabled else math.inf, wh.min_speed_mps, wh.recover_s
        )
        self.fix_velocity = FixVelocity()
        self._wheels_were_ok = True
        self._heading_lost = False
        self._noise_fallback = AugmentedNoise(
            wh.fallback_sigma_mps, 0.0, wh.fallback_yaw_rate_density, 0.0, 1.0
        )

    def _new_calibration(self) -> None:
        c = self.cfg.calibration
        self.cal = Calibration(
            min_fixes=c.min_fixes,
            min_baseline_m=c.min_baseline_m,
            gps_offset_m=self.cfg.robot.gps_offset_m,
            gps_sigma_m=self.cfg.noise.after.gps_sigma_m,
            odo_dyaw_frac=c.dyaw_sigma_frac,
            wheel_base_m=self.cfg.robot.wheel_base_m,
            asymmetry_sigma=c.asymmetry_sigma,
            max_sigma_deg=c.max_sigma_deg,
        )
        self.auto = AutoCalibration(
            self.cal,
            self._finish_calibration,
            stop_speed=c.auto_stop_speed_mps,
            stop_s=c.auto_stop_s,
            max_turn_rad=math.radians(c.auto_max_turn_deg),
            min_fixes=c.min_fixes,
            min_baseline=c.min_baseline_m,
        )

    @property
    def gps_sigma(self) -> float:
        """The configured fix sigma of the current noise set (no GST, no HDOP)."""
        n = self.cfg.noise.after if self.calibrated else self.cfg.noise.before
        return n.gps_sigma_m

    # -- dispatch -------------------------------------------------------------------------

    def handle(self, msg: Message) -> Pose | None:
        """Feed one message; a pose comes back for each odometry sample once initialised."""
        if isinstance(msg, WheelSpeeds):
            return self.on_wheels(msg)
        if isinstance(msg, GpsFix):
            self.on_fix(msg)
        elif isinstance(msg, GpsEpoch):
            self.on_epoch(msg)
        elif isinstance(msg, Command):
            self.on_command(msg)
        elif isinstance(msg, Heading):
            self.on_heading(msg)
        if self.initialised:
            self._check_bounds(msg.t)
        return None

    # -- history events -------------------------------------------------------------------

    def _apply_event(self, e: Event, first: bool) -> Any:
        kind = e[1]
        ekf = self.ekf
        d = e[2]
        if kind == "odo":
            ekf.predict(d[0], d[1], d[2], d[3], d[4])
            return None
        if kind == "pos":
            ok = ekf.update_position(d[0], d[1], d[2], d[3], d[4])
            if first:  # later events re-applied after it overwrite ekf.nis
                self._fix_nis = ekf.nis
            return ok
        if kind == "crs":
            return ekf.update_course(d[0], d[1], d[2], d[3], d[4])
        if kind == "yaw":
            return ekf.update_yaw(d[0], d[1], d[2])
        if kind == "spd":
            return ekf.update_speed(d[0], d[1], d[2], d[3], d[4])
        if kind == "wdr":
            ekf.restart_wander(d)
            return True
        return None  # pragma: no cover

    # -- odometry -------------------------------------------------------------------------

    def on_wheels(self, m: WheelSpeeds) -> Pose | None:
        if not self.initialised:
            self.stats["odometry_before_first_fix"] += 1
            return None
        # Once per odometry sample: attributes are read once into locals.
        t = m.t
        dt = m.dt
        if dt is None:
            self.stats["odometry_gaps"] += 1
            self.chords.clear()  # the motion over the gap is unknown
        elif dt <= 0.0:
            # Two csv lines with one receive stamp: the second covers no time, so no motion.
            self.stats["odometry_zero_dt"] += 1
        else:
            vl = m.v_left
            vr = m.v_right
            ok = self.wheels.on_wheels(t, vl, vr)
            if ok is not self._wheels_were_ok:
                self._wheels_switch(ok)
            if not ok:
                vl = vr = self._wheels_fallback(t, vr if self.wheels.bad == 0 else vl)
            v = 0.5 * (vr + vl)
            w = (vr - vl) / self._l2
            bp = self._bp
            if bp is not None:
                a = w if w >= 0.0 else -w
                if a < bp[0] or a > bp[1]:
                    w *= bp[2]
            ekf = self.ekf
            self.history.append(ekf, t, "odo", (v, w, dt, vl, vr))
            if self._chords_live(t):
                s = ekf.s
                self.chords.on_odometry(t, *body_rates(s[IK], s[IC], s[IASYM], v, w, self._l2), dt)
            ekf.predict(v, w, dt, vl, vr)
            self.stats["odometry_integrated"] += 1
            if self.standstill.on_wheels(vl, vr, dt, self._l2):
                self._standstill_turn(m.t)
            if self.cal.state is not CalState.IDLE:
                self.cal.on_motion(w * dt, abs(v) * dt)
        self._last_odo_t = t
        if self.auto.active:
            self.auto.on_odometry(t, m.v_left, m.v_right)
        return self._pose(t)

    def _wheels_switch(self, ok: bool) -> None:
        """A side became implausible, or plausible again: switch the noise set."""
        self._wheels_were_ok = ok
        # Back from the fixes alone with the heading lost (no course kept it): trust the
        # odometry as before a calibration until the heading is known again.
        self._heading_lost = ok and self.ekf.cov3()[8] > _LOST_YAW_VAR
        if not ok:
            self.stats[f"odometry_implausible:{self.wheels.status().split()[2]}"] += 1
            self.chords.clear()  # its turn came from the wheels
        self.receiver.restart()
        self.ekf.noise = self._noise_now()
        for t, side, state, reason in self.wheels.drain():  # for the daemon's log
            self.warnings.append((f"odometry side {side} {state}", {"t": t, "reason": reason}))

    def _wheels_fallback(self, t: float, v_good: float) -> float:
        """Both wheels' speed while a side is implausible: the fixes' velocity along the
        heading (so no turn: the course, or the fixes through the heading's correlation
        with the position, steer the heading). Along a heading half a turn off the
        motion is the same backwards, so a good wheel driving one way while the fixes
        go the other turns the heading round."""
        self.stats["odometry_fallback_steps"] += 1
        ekf = self.ekf
        speed = self.fix_velocity.along(t, ekf.yaw)
        if speed * v_good < 0.0 and abs(speed) > 0.3 and abs(v_good) > 0.3:
            ekf.set_yaw(ekf.yaw + math.pi, ekf.cov3()[8])
            self.history.clear()
            self.stats["odometry_fallback_heading_flips"] += 1
            speed = -speed
        return speed / ekf.s[IC]

    def _noise_now(self) -> AugmentedNoise:
        if not self.wheels.ok:
            return self._noise_fallback
        if self._heading_lost or self.odometry_turn_distrusted:
            return self._noise_before
        return self._noise_after if self.calibrated else self._noise_before

    # -- GPS ------------------------------------------------------------------------------

    def _fix_problem(self, m: GpsFix) -> str | None:
        g = self.cfg.gps
        q = m.quality
        if q is not None:
            if q == 0:
                return "no_fix"
            if q == 6 and not g.accept_estimated:
                return "estimated"
            if q < g.min_quality:
                return "low_quality"
        if m.satellites is not None and m.satellites < g.min_satellites:
            return "few_satellites"
        if m.hdop is not None and m.hdop > g.max_hdop:
            return "high_hdop"
        if not (math.isfinite(m.lat) and math.isfinite(m.lon)):
            return "not_finite"
        return None

    def fix_sigma(self, m: GpsFix) -> tuple[float, str]:
        """Per-axis 1-sigma (m) of a fix and where it came from: the fix's own GST, the
        last epoch's GST, HDOP × UERE, or the noise set's configured sigma; floored."""
        g = self.cfg.gps
        if m.sigma_lat is not None and m.sigma_lon is not None:
            sigma, src = math.sqrt(0.5 * (m.sigma_lat**2 + m.sigma_lon**2)), "gst"
        elif self._gst is not None and m.t - self._gst[0] <= g.gst_max_age_s:
            sigma, src = self._gst[1], "gst"
        elif m.hdop is not None and m.hdop > 0:
            sigma, src = m.hdop * g.uere_m, "hdop"
        else:
            sigma, src = self.gps_sigma, "config"
        if not math.isfinite(sigma):
            sigma, src = self.gps_sigma, "config"
        return max(sigma, self._regime(m)[0]), src

    def _wander_var(self) -> float:
        p = self.ekf.p_flat
        return max(p[IBX * N + IBX], p[IBY * N + IBY])

    def _regime(self, m: GpsFix) -> tuple[float, float, float]:
        """(sigma floor, wander share, wander tau) of the fix's receiver regime: RTK fixed
        (GGA quality 4), RTK float (5), or any other fix."""
        g = self.cfg.gps
        if m.quality == 4:
            return g.rtk_fixed_sigma_floor_m, g.rtk_fixed_bias_fraction, g.rtk_fixed_bias_tau_s
        if m.quality == 5:
            return g.rtk_float_sigma_floor_m, g.rtk_float_bias_fraction, g.rtk_float_bias_tau_s
        return g.sigma_floor_m, g.bias_fraction, g.bias_tau_s

    def on_fix(self, m: GpsFix) -> None:
        problem = self._fix_problem(m)
        if problem is not None:
            self.stats["fixes_rejected"] += 1
            self.stats[f"fixes_rejected:{problem}"] += 1
            return
        t_meas = m.t - self.cfg.gps.delay_s
        frame = self.frame
        if frame is None:
            frame = self.frame = LocalFrame(
                Datum(m.lat, m.lon, m.alt if m.alt is not None else 0.0)
            )
            self.stats["datum_from_first_fix"] += 1
        zx, zy = frame.to_local(m.lat, m.lon, m.alt)
        sigma, src = self.fix_sigma(m)
        self.stats[f"fix_sigma_from_{src}"] += 1
        g = self.cfg.gps
        floor, fraction, tau = self._regime(m)
        var = sigma * sigma
        regime = m.quality if m.quality in (4, 5) else 1
        if regime == 1:  # the learnt receiver model; RTK's regimes keep their configured
            r_white, bias_var = self.receiver.variances(var, floor)
            tau = self.receiver.tau_s
        else:
            bias_var = fraction * var
            r_white = max((1.0 - fraction) * var, floor**2)
        ekf = self.ekf
        ekf.bias_var = bias_var
        ekf.tau_b = self.chords.tau_s = tau
        before = self._antennas(t_meas) if regime == 1 else None
        live = self._chords_live(m.t)
        if not self.initialised:
            self._initialise(zx, zy, var, bias_var)
            accepted: bool | None = True
        else:
            changed = self._regime_q is not None and regime != self._regime_q
            # RTK fixed <-> float <-> none, or an RTK wander more than 2 sigma more
            # uncertain than this receiver's (the first fix came before its GST, with an
            # HDOP sigma of metres): the wander starts over, or it would hold a stale
            # offset for minutes (its tau) against centimetre fixes.
            if changed or (regime != 1 and self._wander_var() > 4.0 * bias_var):
                self.stats["gps_regime_changes" if changed else "gps_wander_restarts"] += 1
                if self.history.insert(ekf, t_meas, "wdr", bias_var, self._apply) is None:
                    ekf.restart_wander(bias_var)
                self.chords.clear()  # a chord across the change would mix two errors
                self.receiver.restart()  # its dead-reckoned track missed the RTK fixes
            hfp = self._heading_from_position(m.t)
            accepted = self.history.insert(
                ekf, t_meas, "pos", (zx, zy, r_white, g.gate_nis, hfp), self._apply
            )
            if accepted is None:  # older than the history: fuse it now
                self.stats["fixes_late"] += 1
                accepted = ekf.update_position(zx, zy, r_white, g.gate_nis, hfp)
        self._regime_q = regime
        if accepted:
            self.stats["fixes_used"] += 1
            if self._heading_lost and ekf.cov3()[8] < _FOUND_YAW_VAR:
                self._heading_lost = False
                ekf.noise = self._noise_now()
            if before is not None:
                self.fix_nis.add(self._fix_nis)
                now = self._antennas(None)
                if self.wheels.ok and now is not None:  # no dead reckoning to learn against
                    self.receiver.on_fix(t_meas, (zx, zy), sigma, *before, now[1])
            self._rejects = 0
            self._reject_since = None
            self.last_fix_t = m.t
            self.last_fix = m
            # RTK fixes carry a sigma the calibration may scale with; others do not.
            self.cal.on_fix(zx, zy, sigma if regime != 1 and src == "gst" else None)
            self.fix_velocity.on_fix(t_meas, zx, zy)
            chord = self.chords.on_fix(t_meas, zx, zy, r_white, bias_var) if live else None
            if chord is not None:
                self._chord(m.t, chord)
            self._watch_lateral(t_meas)
            self._motion_yaw(live, t_meas, zx, zy, r_white, bias_var)
            return
        self.stats["fixes_rejected"] += 1
        self.stats["fixes_rejected:innovation"] += 1
        self._rejects += 1
        if self._reject_since is None:
            self._reject_since = m.t
        if self._rejects >= g.reject_limit or (
            self._rejects >= 2 and m.t - self._reject_since >= g.reject_timeout_s
        ):
            # The filter and GPS disagree for good: believe GPS (ArduPilot's glitch reset).
            l1 = self.cfg.robot.gps_offset_m
            yaw = ekf.yaw
            ekf.reset_position(zx - l1 * math.cos(yaw), zy - l1 * math.sin(yaw), var, bias_var)
            # The chords' fixes are kept: they were accepted, and the reset says the filter,
            # not GPS, was wrong (a heading far off spends its fixes on resets like this).
            self.history.clear()
            self.receiver.restart()
            self.stats["position_resets"] += 1
            self._rejects = 0
            self._reject_since = None
            self.last_fix_t = m.t
            self.last_fix = m
        self._motion_yaw(live, t_meas, zx, zy, r_white, bias_var)

    def _antennas(
        self, t_meas: float | None
    ) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """The antenna position at ``t_meas`` and now, by the filter (None: no history
        there); ``t_meas`` None gives now twice."""
        l1 = self.cfg.robot.gps_offset_m
        s = self.ekf.s
        now = (s[IX] + l1 * math.cos(s[IYAW]), s[IY] + l1 * math.sin(s[IYAW]))
        if t_meas is None:
            return now, now
        e = self.history.event_before(t_meas, "odo") if self.initialised else None
        if e is None:
            return None
        v = self.ekf.snapshot_value
        x, y, yaw = v(e[3], IX), v(e[3], IY), v(e[3], IYAW)
        return (x + l1 * math.cos(yaw), y + l1 * math.sin(yaw)), now

    def _heading_from_position(self, t: float) -> bool:
        """Whether a fix may correct the heading (through its correlation with position).

        While the course over ground is being fused it observes the heading directly;
        a fix then only moves position and wander (a Schmidt update), because a fix's
        slow error, showing up as a position innovation after an outage or a long stop,
        would otherwise be read as a heading error and yank the heading by degrees.
        """
        last = self._last_course_t
        return last is None or t - last > self.cfg.heading_aiding.course_recent_s

    def on_epoch(self, m: GpsEpoch) -> None:
        self.stats["epochs"] += 1
        if m.sigma_lat is not None and m.sigma_lon is not None:
            s = math.sqrt(0.5 * (m.sigma_lat**2 + m.sigma_lon**2))
            if math.isfinite(s) and s > 0:
                self._gst = (m.t, s)
        if m.lat is None or m.quality == 0 or m.status == "V":
            return
        self._gps_motion(m.t, m.speed_mps, m.course_deg)

    def _gps_motion(self, t: float, speed: float | None, course_deg: float | None) -> None:
        """Fuse the epoch's speed and course over ground when they mean something: the
        robot drives straight (|ω| ≤ ``max_yaw_rate_rad_s``) faster than ``min_speed_mps``
        by the odometry at the epoch's time."""
        h = self.cfg.heading_aiding
        if not h.enabled or not self.initialised or speed is None:
            return
        if not math.isfinite(speed) or speed < h.min_speed_mps:
            return
        t_meas = t - self.cfg.gps.delay_s
        odo = self.history.event_before(t_meas, "odo")
        if odo is None:
            self.stats["course_late"] += 1
            return
        v, w = odo[2][0], odo[2][1]
        if abs(v) < h.min_speed_mps or abs(w) > h.max_yaw_rate_rad_s:
            return
        if self.cfg.robot.gps_offset_m:
            w = self._mean_yaw_rate(t_meas, w)
        if h.speed_enabled and self.cfg.filter.speed_scale_sigma > 0 and self.wheels.ok:
            self._speed(speed, v, w)
        if course_deg is not None and math.isfinite(course_deg):
            self.fix_velocity.on_course(t_meas, speed, heading_to_yaw(course_deg))
            self._course(t, t_meas, speed, course_deg, v, w)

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
        num = den = 0.0
        for e in self.history.events_between(t_meas - _LEVER_RATE_SPAN_S, t_meas):
            if e[1] == "odo":
                num += e[2][1] * e[2][2]
                den += e[2][2]
        return num / den if den > 0 else w

    def _speed(self, speed: float, v: float, w: float) -> None:
        """The speed over ground (from Doppler: free of the position's wander) against
        the odometry's: the speed scale c. The scale changes slowly, so it is fused now."""
        h = self.cfg.heading_aiding
        t_now = self._last_odo_t
        assert t_now is not None  # an odometry event exists
        var = h.speed_sigma_mps**2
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
        self, t: float, t_meas: float, speed: float, course_deg: float, v: float, w: float
    ) -> None:
        """Fuse the epoch's course over ground as a heading measurement."""
        h = self.cfg.heading_aiding
        sigma = max(math.atan2(h.speed_sigma_mps, speed), math.radians(h.sigma_floor_deg))
        # The course is ~one GPS period old when its epoch closes. Rather than rewinding a
        # whole period (~50 re-predictions, most of a replay's cost), carry it to now by
        # the heading change the filter itself predicted since then: the odometry turn
        # over a second of straight driving is known to a small fraction of a degree,
        # and a yaw correction fused now instead of then moves the position by
        # (speed × period × correction), ~3 cm for a 2° correction at 1 m/s.
        turn = 0.0  # predicted by the odometry alone, not by updates since then
        snap = self.ekf.snapshot_value
        for e in self.history.events_after(t_meas):
            if e[1] == "odo":
                ev, ew, edt = e[2][0], e[2][1], e[2][2]
                k, a = snap(e[3], IK), snap(e[3], IASYM)
                turn += body_rates(k, 1.0, a, ev, ew, self._l2)[1] * edt
        z = wrap_angle(heading_to_yaw(course_deg) + turn)
        t_now = self._last_odo_t if self._last_odo_t is not None else t
        ok = self._fuse_at(t_now, "crs", (z, sigma * sigma, v, w, h.gate_nis), "course")
        if ok is None:
            return
        if ok:
            self._last_course_t = t
        reason = self._watch("course", ok)
        if reason is not None:
            hp, _row = self.ekf.course_prediction(v, w)
            # Course and heading disagree for good: take the course (the heading may have
            # been set wrong by hand, or a spin with an unlearnt yaw-rate scale).
            yaw = self.ekf.yaw + wrap_angle(z - hp)
            self._reset_heading(t_now, "course", reason, yaw, sigma * sigma)

    def _chords_live(self, t: float) -> bool:
        """Whether the chord tracker follows the drive: only while a chord or the yaw
        estimator could be used (no course fused for ``course_recent_s``), so a receiver
        with a course pays nothing for it. It starts afresh each time it comes on."""
        h = self.cfg.heading_aiding
        last = self._last_course_t
        used = h.chord_enabled or self.motion_yaw is not None
        live = h.enabled and used and (last is None or t - last > h.course_recent_s)
        if live and not self._chords_were_live:
            self.chords.clear()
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
        last = self._last_course_t
        if last is not None and t - last <= h.course_recent_s:
            return  # a course was fused recently: it says the same, better
        var = max(c.var, math.radians(h.sigma_floor_deg) ** 2)
        z = wrap_angle(c.yaw_a + c.turn_since_a)
        t_now = self._last_odo_t if self._last_odo_t is not None else t
        ok = self._fuse_at(t_now, "yaw", (z, var, h.gate_nis), "chord")
        if ok is None:  # pragma: no cover - t_now is the latest event
            return
        reason = self._watch("chord", ok)
        if reason is not None:
            self._reset_heading(t_now, "chord", reason, z, var)

    # -- heading from motion, heading trust -------------------------------------------------

    def _watch(self, source: str, ok: bool) -> str | None:
        """Show the heading watch the innovation just fused (or refused) from ``source``;
        returns its reason to reset the heading, if any."""
        innov = self.ekf.innovation
        reason = self.watch.on_innovation(source, innov[0] if innov else 0.0, self.ekf.nis, ok)
        self._check_calibrated()
        return reason

    def _reset_heading(self, t: float, source: str, reason: str, yaw: float, var: float) -> None:
        """Replace a heading that is wrong (as PX4's EKF2 resets its yaw): to ``yaw`` with
        the variance of the measurement it comes from; counted and kept in the events."""
        old = self.ekf.yaw
        self.ekf.set_yaw(yaw, var)
        self.history.clear()
        self.watch.reset_done(t, source, reason)
        self.stats["heading_resets"] += 1
        self.stats[f"heading_resets:{source}"] += 1
        self._heading_event(
            f"t={t:.1f} heading reset from {source} ({reason}): "
            f"{yaw_to_heading(old):.1f}° → {yaw_to_heading(yaw):.1f}° "
            f"± {math.degrees(math.sqrt(var)):.1f}°"
        )
        wrong = reason in ("one-sided", "rejected") and source != "gsf"
        if wrong:
            self.stats["heading_resets:wrong"] += 1
        if wrong and self.stats["heading_resets:wrong"] >= self.cfg.heading_watch.distrust_after:
            self._distrust_odometry(t, f"the {source} reset a known heading")
        self._check_calibrated()

    def _distrust_odometry(self, t: float, why: str) -> None:
        """The odometry's turns drift (a wheel asymmetry the filter has not learnt, a skid
        it has not caught up with): they are not trusted as the after-calibration noise
        set would, so the before set stays in use."""
        if not self.odometry_turn_distrusted:
            self._heading_event(f"t={t:.1f} odometry turns distrusted: {why}")
            self.stats["odometry_turn_distrusted"] += 1
        self.odometry_turn_distrusted = True
        self.ekf.noise = self._noise_now()

    def _watch_lateral(self, t: float) -> None:
        """Show the heading watch the fix just fused, across the track, while driving
        on the after-calibration noise set (the fixes keep the before set's honest)."""
        if not self.calibrated or self.odometry_turn_distrusted:
            return
        odo = self.history.event_before(t, "odo")
        innov = self.ekf.innovation
        if odo is None or abs(odo[2][0]) < self.cfg.heading_aiding.min_speed_mps or len(innov) != 2:
            return
        yaw = self.ekf.yaw
        if self.watch.on_lateral(-math.sin(yaw) * innov[0] + math.cos(yaw) * innov[1]):
            self._distrust_odometry(t, "the fixes drift to one side of the track")

    def _heading_event(self, text: str) -> None:
        self.heading_events.append(text)
        del self.heading_events[:-10]
        self.heading_events_total += 1

    def _motion_yaw(
        self, live: bool, t: float, zx: float, zy: float, white_var: float, bias_var: float
    ) -> None:
        """Feed the Gaussian-sum yaw estimator a fix while no course is fused (it shares
        the chord tracker's dead reckoning); reset the heading to it when it is sure and
        the filter is not, or when the two disagree for good."""
        my = self.motion_yaw
        if my is None:
            return
        if not live:
            my.stop()
            return
        ekf = self.ekf
        p = ekf.p_flat
        k = ekf.s[IK]
        my.tau_s = self.chords.tau_s  # the wander's, of this fix's regime
        yaw = my.on_fix(t, self.chords, zx, zy, white_var, bias_var, p[IK * (N + 1)] / (k * k))
        if yaw is None:
            return
        self.stats["gsf_updates"] += 1
        if self.odometry_turn_distrusted:
            return  # its hypotheses turn with the odometry: no better than the filter's
        gvar = my.bank.var
        t_now = self._last_odo_t if self._last_odo_t is not None else t
        reason = self.watch.on_gsf(t_now, ekf.yaw, p[IYAW * (N + 1)], yaw, gvar)
        if reason is not None:
            self._reset_heading(t_now, "gsf", reason, yaw, gvar)
        else:
            self._check_calibrated()

    def _check_calibrated(self) -> None:
        """Calibrated once the heading sigma is below ``calibration.calibrated_sigma_deg``,
        whichever measurement brought it there."""
        if self.calibrated or not self.initialised:
            return
        p = self.ekf.p_flat
        if p[IYAW * (N + 1)] >= math.radians(self.cfg.calibration.calibrated_sigma_deg) ** 2:
            return
        self.stats["calibrated_by_sigma"] += 1
        self._mark_calibrated()

    # -- compass ---------------------------------------------------------------------------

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
            self._watch("compass", ok)

    # -- what outlives a restart --------------------------------------------------------

    def learned(self) -> dict[str, float] | None:
        """The robot's learnt scales (see ``learned_state``), once they are learnt: the
        yaw-rate scale's sigma is at most half the configured start sigma (a fixed scale,
        sigma 0, counts as learnt: it is what the operator set). None before that."""
        if not self.initialised:
            return None
        f = self.cfg.filter
        s = self.ekf.s
        P = self.ekf.P
        sk = math.sqrt(max(float(P[IK, IK]), 0.0))
        sc = math.sqrt(max(float(P[IC, IC]), 0.0))
        sa = math.sqrt(max(float(P[IASYM, IASYM]), 0.0))
        if f.yaw_rate_scale_sigma > 0 and sk > 0.5 * f.yaw_rate_scale_sigma:
            return None
        return {
            "yaw_rate_scale": s[IK],
            "yaw_rate_scale_sigma": sk,
            "speed_scale": s[IC],
            "speed_scale_sigma": sc,
            "wheel_asymmetry": s[IASYM],
            "wheel_asymmetry_sigma": sa,
        } | (self.receiver.learned() or {})

    def start_from(self, learned: dict[str, float]) -> None:
        """Start the scales from what an earlier run learnt (``learned()`` of that run)
        instead of the config's initial values. Their start sigma is twice the learnt one,
        at least 0.05 and at most the configured one, so the filter still adapts to a new
        ground; a scale the config fixes (sigma 0) stays as configured."""
        f = self.cfg.filter

        def start(
            value: float, sigma: float, cfg_value: float, cfg_sigma: float, floor: float = 0.05
        ) -> tuple[float, float]:
            if cfg_sigma <= 0:
                return cfg_value, 0.0
            return value, min(cfg_sigma, max(2.0 * sigma, floor))

        self._k0 = start(
            learned["yaw_rate_scale"],
            learned["yaw_rate_scale_sigma"],
            f.yaw_rate_scale,
            f.yaw_rate_scale_sigma,
        )
        self._c0 = start(
            learned["speed_scale"], learned["speed_scale_sigma"], 1.0, f.speed_scale_sigma
        )
        if "wheel_asymmetry" in learned:  # files from before it was learnt lack it
            # Its floor is a fifth of the configured sigma, not 0.05: that is the bound.
            self._a0 = start(
                learned["wheel_asymmetry"],
                learned["wheel_asymmetry_sigma"],
                0.0,
                f.wheel_asymmetry_sigma,
                0.2 * f.wheel_asymmetry_sigma,
            )
        if "gps_white_share" in learned:
            self.receiver.start_from(learned)
        self.stats["started_from_learned"] += 1

    def _initialise(self, zx: float, zy: float, var: float, bias_var: float) -> None:
        f = self.cfg.filter
        yaw = heading_to_yaw(f.initial_heading_deg)
        l1 = self.cfg.robot.gps_offset_m
        ekf = self.ekf
        (k0, sk0), (c0, sc0), (a0, sa0) = self._k0, self._c0, self._a0
        ekf.reset(
            [zx - l1 * math.cos(yaw), zy - l1 * math.sin(yaw), yaw, k0, c0, 0, 0, a0],
            [
                var,
                var,
                math.radians(f.initial_heading_sigma_deg) ** 2,
                sk0**2,
                sc0**2,
                bias_var,
                bias_var,
                sa0**2,
            ],
        )
        self.at_bound.clear()
        # One fix pins position + wander, not each alone: they are anti-correlated.
        P = ekf.P
        P[IX, IBX] = P[IBX, IX] = -bias_var
        P[IY, IBY] = P[IBY, IY] = -bias_var
        ekf.P = P
        self.history.clear()
        self.receiver.restart()
        self.fix_nis.clear()
        self.initialised = True

    # -- what the filter must not hide ---------------------------------------------------

    def _check_bounds(self, t: float) -> None:
        """Report a learnt state that sits on its physical bound (the core holds it there):
        counted once per arrival (``bound_hit:<name>``), listed in status ``at_bound`` while
        it stays, and a warning for the log."""
        s = self.ekf.s
        for name, i, lo, hi in self._bounded:
            v = s[i]
            # Within 1 % of the range of a bound is on it; it has left beyond 5 %: an
            # estimate pressing on its bound moves by a hair between clamps, and that is
            # one arrival, not one per fix.
            margin = (hi - lo) * (0.01 if name not in self.at_bound else 0.05)
            on = v <= lo + margin or v >= hi - margin
            if on and name not in self.at_bound:
                self.at_bound.add(name)
                self.stats[f"bound_hit:{name}"] += 1
                self.warnings.append(
                    (f"{name} reached its bound", {"t": t, "value": v, "bound": [lo, hi]})
                )
                del self.warnings[:-20]  # nobody drains them in a replay
            elif not on and name in self.at_bound:
                self.at_bound.discard(name)

    def _standstill_turn(self, t: float) -> None:
        """The odometry turns a standing robot: a broken sensor, counted, warned once."""
        self.stats["odometry_turning_at_standstill"] += 1
        if self.stats["odometry_turning_at_standstill"] == 1:
            w = self.standstill.last_yaw_rate
            self.warnings.append(
                ("odometry reports turning at standstill", {"t": t, "yaw_rate_rad_s": w})
            )

    def take_warnings(self) -> list[tuple[str, dict[str, Any]]]:
        """The warnings since the last call (message, fields), for the daemon to log."""
        out, self.warnings = self.warnings, []
        return out

    # -- commands -------------------------------------------------------------------------

    def on_command(self, m: Command) -> dict[str, Any]:
        """Apply a validated control request (see protocol.control); returns the reply."""
        body = m.body
        cmd = body.get("cmd")
        self.stats["commands"] += 1
        try:
            if cmd == "calibrate":
                return self._calibrate(str(body["step"]))
            if cmd == "set_heading":
                deg = float(body["deg"])
                sigma = math.radians(self.cfg.calibration.set_heading_sigma_deg)
                if not self.initialised:
                    raise CalibrationError("no fix yet: the position is unknown")
                self.ekf.set_yaw(heading_to_yaw(deg), sigma * sigma)
                self.history.clear()
                self.watch.clear()
                self._mark_calibrated()
                return {"ok": True, "heading": round(yaw_to_heading(self.ekf.yaw), 3)}
            if cmd == "reset":
                self.reset()
                return {"ok": True}
            if cmd == "status":
                return {"ok": True, **self.status()}
        except CalibrationError as e:
            self.stats["commands_refused"] += 1
            return {"ok": False, "error": str(e)}
        self.stats["commands_refused"] += 1
        return {"ok": False, "error": f"unknown cmd {cmd!r}"}

    def _calibrate(self, step: str) -> dict[str, Any]:
        cal = self.cal
        if step == "auto":
            if not self.initialised:
                raise CalibrationError("no fix yet: wait for the GPS before calibrating")
            self.auto.start()
            return {"ok": True, "calibration": self._cal_status()}
        self.auto.stop()  # a manual step takes over from the automatic procedure
        if step != "finish":
            if step in ("a",) and not self.initialised:
                raise CalibrationError("no fix yet: wait for the GPS before calibrating")
            cal.step(step)
            return {"ok": True, "calibration": self._cal_status()}
        self._finish_calibration()
        return {"ok": True, "calibration": self._cal_status()}

    def _finish_calibration(self) -> None:
        cal = self.cal
        result = cal.finish()
        # Fused, not imposed: if GPS course aiding already knows the heading better, the
        # calibration refines it; if the heading was a guess, this replaces it.
        if result.implied_asymmetry is not None:
            # The odometry's turn disagreed with the fix track: kept to seed the filter's
            # wheel asymmetry (value, sigma; fraction of the speed).
            self.implied_asymmetry = (result.implied_asymmetry, result.implied_asymmetry_sigma)
            self.stats["calibration_odometry_disagrees"] += 1
            self._seed_asymmetry(result.implied_asymmetry, result.implied_asymmetry_sigma)
        yaw = result.yaw + cal.dyaw_since_b
        ekf = self.ekf
        if not ekf.update_yaw(yaw, result.sigma_yaw**2):  # pragma: no cover - gate is inf
            ekf.set_yaw(yaw, result.sigma_yaw**2)
        self.history.clear()
        self.watch.clear()
        self._mark_calibrated()

    def _seed_asymmetry(self, value: float, sigma: float | None) -> None:
        """Fuse the asymmetry the calibration's disagreement implies as a measurement of
        the state (it is learnt: the course and the fixes go on refining it); held in its
        bound like any update."""
        if sigma is None or not sigma > 0 or self.cfg.filter.wheel_asymmetry_sigma <= 0:
            return
        ekf = self.ekf
        ekf.update_state(IASYM, value, sigma * sigma)
        lo, hi = ekf.asym_range
        s = ekf.s
        s[IASYM] = min(max(s[IASYM], lo), hi)
        ekf.s = s
        self.stats["asymmetry_from_calibration"] += 1

    def _mark_calibrated(self) -> None:
        if not self.calibrated:
            self.calibrated = True
            self.ekf.noise = self._noise_now()

    def reset(self) -> None:
        """Forget the state: wait for a fix, heading uncalibrated (the datum is kept)."""
        self.initialised = False
        self.calibrated = False
        self.odometry_turn_distrusted = False
        self.ekf.noise = self._noise_now()
        self.auto.stop()
        self._new_calibration()
        self.history.clear()
        self.last_fix_t = None
        self.last_fix = None
        self.last_pose = None
        self._rejects = 0
        self._reject_since = None
        self.watch.clear()
        if self.motion_yaw is not None:
            self.motion_yaw.stop()
        self.chords.clear()

    # -- output ---------------------------------------------------------------------------

    def _pose(self, t: float) -> Pose:
        ekf = self.ekf
        s = ekf.s
        x, y, yaw = s[IX], s[IY], s[IYAW]
        frame = self.frame
        assert frame is not None  # initialised implies a frame
        lat, lon = frame.to_geodetic(x, y)
        # yaw_to_heading, inline: this runs once per odometry sample.
        heading = (90.0 - math.degrees(yaw)) % 360.0
        if heading >= 360.0:
            heading = 0.0
        lf = self.last_fix_t
        pose = Pose(
            t,
            lat,
            lon,
            x,
            y,
            yaw,
            heading,
            ekf.cov3(),
            self.calibrated,
            None if lf is None else t - lf,
        )
        self.last_pose = pose
        return pose

    def _sigma_now(self) -> float | None:
        return None if self.last_fix is None else self.fix_sigma(self.last_fix)[0]

    def _cal_status(self) -> dict[str, Any]:
        st = self.cal.status()
        st["auto"] = self.auto.status()
        return st

    def _standstill_status(self) -> dict[str, Any] | None:
        n = self.stats["odometry_turning_at_standstill"]
        if not n:
            return None
        w = self.standstill.last_yaw_rate
        return {
            "windows": n,
            "last_yaw_rate_deg_s": None if w is None else round(math.degrees(w), 2),
        }

    def _heading_status(self) -> dict[str, Any]:
        my = self.motion_yaw
        w = self.watch.status(self._last_odo_t if self._last_odo_t is not None else self.last_fix_t)
        return {
            "heading_trust": w.pop("heading_trust"),
            "heading_watch": {
                **w,
                "resets": self.stats["heading_resets"],
                "odometry_turn_distrusted": self.odometry_turn_distrusted,
                "yaw_estimator": None if my is None else my.bank.status(),
                "events": list(self.heading_events[-5:]),
            },
        }

    def status(self) -> dict[str, Any]:
        e = self.ekf
        P = e.P
        s = e.s

        def sd(i: int) -> float:
            return math.sqrt(max(float(P[i, i]), 0.0))

        return {
            "initialised": self.initialised,
            "calibrated": self.calibrated,
            "sigma_x_m": round(sd(IX), 4),
            "sigma_y_m": round(sd(IY), 4),
            "sigma_heading_deg": round(math.degrees(sd(IYAW)), 3),
            "yaw_rate_scale": round(s[IK], 4),
            "effective_track_m": round(self._l2 / s[IK], 4),
            "speed_scale": round(s[IC], 4),
            "wheel_asymmetry": round(s[IASYM], 5),
            "sigma_wheel_asymmetry": round(sd(IASYM), 5),
            "at_bound": sorted(self.at_bound),
            "odometry_turning_at_standstill": self._standstill_status(),
            "gps_wander_m": [round(s[IBX], 3), round(s[IBY], 3)],
            "odometry": self.wheels.status(),
            "receiver_model": self.receiver.status(self._sigma_now()),
            "consistency": self.fix_nis.status(),
            "calibration": self._cal_status(),
            **self._heading_status(),
            "counters": dict(sorted(self.stats.items())),
        }

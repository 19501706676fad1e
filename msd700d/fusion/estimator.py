"""The estimator: messages in, poses out. Pure and synchronous.

It owns the filter (``fusion.augmented``: pose, yaw-rate and speed scales, GPS wander),
the datum, the heading calibration and the choice of noise set, and it turns each
message into at most one pose:

- ``WheelSpeeds`` → predict (the document's mode 0 when no fix follows) → a ``Pose``;
- ``GpsFix`` → gated, fused at its epoch (arrival − ``gps.delay_s``, by rewinding a short
  history), imposed after repeated rejections (``fusion.fixes``); fixes also feed the
  calibration at A and B;
- ``GpsEpoch`` → its GST sigmas (used for the next fixes), its course and speed over
  ground, or the chord between two fixes when it sends no course (``fusion.aiding``);
- ``Heading`` → the optional compass, a gated yaw measurement (``fusion.aiding``);
- ``Command`` → calibration steps, ``set_heading``, ``reset`` and ``status``
  (``fusion.estimator_commands``, ``fusion.estimator_status``).

The heading watch's verdicts become heading resets in ``fusion.heading_trust``; what it
has learnt about the robot (the scales) can start a later run (``fusion.learning``).
This module keeps the construction, the dispatch, the odometry and the history's events;
the shared state is declared in ``fusion.estimator_state``.

Time comes only from the messages (``t``), so a replay reproduces a live run exactly.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from ..config import Config, NoiseConfig
from ..messages import Command, GpsEpoch, GpsFix, Heading, Message, Pose, WheelSpeeds
from ._generated import body_rates, wheel_yaw_rate_var
from .aiding import AidingMixin
from .augmented import (
    C_RANGE,
    IASYM,
    IC,
    IK,
    K_RANGE,
    AugmentedEkf,
    AugmentedNoise,
)
from .augmented import PyAugmentedEkf as Filter  # the static type of either core
from .autocal import AutoCalibration
from .calibration import Calibration, CalState
from .chord import ChordTracker
from .consistency import NisMonitor
from .estimator_commands import CommandsMixin
from .estimator_state import LOST_YAW_VAR
from .estimator_status import StatusMixin
from .fix_watch import FixWatch
from .fixes import FixesMixin
from .geodesy import Datum, LocalFrame
from .heading_trust import HeadingTrustMixin
from .heading_watch import HeadingWatch, WatchParams
from .history import Event, History
from .learning import LearningMixin
from .motion import heading_to_yaw, yaw_to_heading
from .odometry_check import StandstillTurn
from .position_trust import PositionTrustMixin
from .receiver_model import ReceiverModel
from .rtk_heading import RtkRetrust
from .scale_regressor import ScaleRegressor, sharpened
from .spin_turn import SpinTurn, k_rel_var
from .track_fit import FitParams, TrackFit
from .wheel_health import FixVelocity, Pivot, WheelHealth
from .yaw_gsf import GsfParams, MotionYaw
from .yaw_only import update_yaw_only

__all__ = ["Estimator", "heading_to_yaw", "yaw_to_heading"]

_CAL_IDLE = CalState.IDLE  # read per odometry sample: a global, not the enum's attribute


def _noise(n: NoiseConfig) -> AugmentedNoise:
    return AugmentedNoise(
        n.wheel_sigma_mps, n.wheel_sigma_frac, n.yaw_rate_density, n.yaw_rate_frac, n.document_sigma
    )


class Estimator(
    FixesMixin,
    AidingMixin,
    HeadingTrustMixin,
    PositionTrustMixin,
    LearningMixin,
    CommandsMixin,
    StatusMixin,
):
    def __init__(self, cfg: Config, core: type[Filter] | None = None) -> None:
        """``core``: the filter class (default ``AugmentedEkf``, the compiled core when
        there is one; tests pass ``PyAugmentedEkf`` to hold the cores to each other)."""
        self.cfg = cfg
        r = cfg.robot
        f = cfg.filter
        self._noise_before = _noise(cfg.noise.before)
        self._noise_after = _noise(cfg.noise.after)
        self._noise_rtk = _noise(cfg.noise.rtk)
        self.ekf = (AugmentedEkf if core is None else core)(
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
        self.frame = None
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
        # Each with its edges (lo + margin, hi - margin) for arriving (1 % of the range)
        # and for leaving (5 %), worked out once: they are checked after every fix.
        self._bounded_edges = [
            (name, i, lo, hi, (lo + m1, hi - m1), (lo + m5, hi - m5))
            for name, i, lo, hi in self._bounded
            for m1, m5 in [((hi - lo) * 0.01, (hi - lo) * 0.05)]
        ]
        self.at_bound = set()
        self.standstill = StandstillTurn()
        self.warnings = []
        self._apply = self._apply_event
        self._chords_were_live = False
        self.stats = Counter()
        self._new_calibration()
        self.initialised = False
        self.calibrated = False
        self.last_fix_t = None
        self.last_fix = None
        self.last_pose = None
        self._last_odo_t = None
        self._gst = None
        self._gst_by_regime = {}
        self._regime_q = None
        self._rejects = 0
        self._reject_since = None
        self._last_course_t = None
        h = cfg.heading_aiding
        self.chords = ChordTracker(
            r.gps_offset_m,
            h.chord_min_length_m,
            h.chord_max_span_s,
            h.chord_max_yaw_rate_rad_s,
            cfg.gps.bias_tau_s,
        )
        f = cfg.filter
        fit_on = (
            h.track_fit_enabled
            and min(f.yaw_rate_scale_sigma, f.speed_scale_sigma, f.wheel_asymmetry_sigma) > 0
        )
        self.track_fit = (
            TrackFit(
                FitParams(
                    window_s=h.track_fit_window_s,
                    l2=self._l2,
                    lever_arm=r.gps_offset_m,
                    prior=(f.yaw_rate_scale, 1.0, 0.0),
                    # The asymmetry's prior as wide as a course opens it: the fit's
                    # heading is free, so the wander cannot lean it through the heading.
                    prior_sigma=(
                        f.yaw_rate_scale_sigma,
                        f.speed_scale_sigma,
                        max(f.wheel_asymmetry_sigma, f.wheel_asymmetry_course_sigma),
                    ),
                )
            )
            if fit_on
            else None
        )
        hw = cfg.heading_watch
        self.watch = HeadingWatch(
            WatchParams(
                window=hw.window,
                one_sided_z=hw.one_sided_z,
                block_s=hw.one_sided_block_s,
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
        # What _chords_live asks per odometry sample, from the (frozen) config once.
        self._chords_wanted = h.enabled and (h.chord_enabled or self.motion_yaw is not None)
        self._course_recent_s = h.course_recent_s
        self.heading_events = []
        self.heading_events_total = 0
        self.implied_asymmetry = None
        self.odometry_turn_distrusted = False
        self.rtk_retrust = RtkRetrust(hw.rtk_retrust_s)
        self._course_opened = False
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
        fw = cfg.fix_watch
        self.fix_watch = FixWatch(fw.window_s, fw.min_fixes, fw.ratio, fw.enabled, fw.min_nis)
        self._fix_nis = math.nan
        wh = cfg.wheel_health
        self.wheels = WheelHealth(
            wh.stuck_s if wh.enabled else math.inf,
            wh.min_speed_mps,
            wh.recover_s,
            wh.hold_s if wh.enabled else math.inf,
        )
        self.fix_velocity = FixVelocity()
        self.pivot = Pivot(wh.min_speed_mps)
        self._held_turn = 0.0
        self.scale_regressor = ScaleRegressor()
        self.spin = SpinTurn(cfg.filter.spin_turn_sigma_frac, r.wheel_base_m)
        self._spin_watched = bool(
            cfg.filter.spin_turn_sigma_frac or cfg.heading_aiding.spin_exit_course_ratio
        )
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
        kind = e.kind
        ekf = self.ekf
        d = e.data
        if kind == "odo":
            e.turn = ekf.predict_averaged(*d)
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
        if kind == "hdg":
            return update_yaw_only(ekf, d[0], d[1], d[2])
        if kind == "spd":
            return ekf.update_speed(d[0], d[1], d[2], d[3], d[4])
        if kind == "scl":
            return ekf.update_linear((IK, IC, IASYM), d[0], d[1], d[2], d[3])
        if kind == "wdr":
            ekf.restart_wander(d)
            return True
        if kind == "yawc":
            return ekf.update_yaw_consider(d[0], d[1], d[2])
        if kind == "yvar":
            ekf.add_yaw_variance(d)
            return None
        return None  # pragma: no cover

    # -- odometry -------------------------------------------------------------------------

    def on_wheels(self, m: WheelSpeeds) -> Pose | None:
        return self.on_wheel_speeds(m.t, m.v_left, m.v_right, m.dt)

    def on_wheel_speeds(
        self, t: float, v_left: float, v_right: float, dt: float | None
    ) -> Pose | None:
        """:meth:`on_wheels` of the sample's numbers (``msd700d replay``'s odometry fast
        path builds no ``WheelSpeeds``)."""
        if not self.initialised:
            self.stats["odometry_before_first_fix"] += 1
            return None
        if dt is None:
            self.stats["odometry_gaps"] += 1
            self.chords.clear()  # the motion over the gap is unknown
            if self.track_fit is not None:
                self.track_fit.clear()
            self.scale_regressor.clear()
        elif dt <= 0.0:
            # Two csv lines with one receive stamp: the second covers no time, so no motion.
            self.stats["odometry_zero_dt"] += 1
        else:
            vl = v_left
            vr = v_right
            wheels = self.wheels
            ok = wheels.on_wheels(t, vl, vr)
            if ok is not self._wheels_were_ok:
                self._wheels_switch(ok)
            if not ok:
                vl, vr = self._wheels_fallback(t, vl, vr)
            v = 0.5 * (vr + vl)
            w = (vr - vl) / self._l2
            held = wheels.held
            if held is not None:
                # A side stands while the other drives: a pivot on that track, or an
                # encoder dying (or stuck at its limit). Its turn is held back until the
                # side moves again (a pivot: the turn is then made good) or is found
                # implausible (dropped); the robot goes at the moving side's speed.
                if not self._held_turn:
                    # It was standing for hold_s already: take back the turn it made.
                    back = w * (wheels.held_for(t) - dt)
                    ekf = self.ekf
                    ekf.set_yaw(ekf.yaw - ekf.s[IK] * back, ekf.cov3()[8])
                    self.history.clear()
                    self._held_turn = back
                self._held_turn += w * dt
                w = 0.0
                v = vr if held == 0 else vl
            elif self._held_turn:
                self._release_held_turn()
            bp = self._bp
            if bp is not None:
                a = w if w >= 0.0 else -w
                if a < bp[0] or a > bp[1]:
                    w *= bp[2]
            ekf = self.ekf
            l2 = self._l2
            # var_w alone (not the whole input covariance: the core makes its own), by the
            # noise set in use, which the core holds.
            if ekf.noise is self._noise_rtk:
                # The regressor's turn is shrunk by the after set's noise, not the RTK
                # set's near-true one: shrunk by that, straight driving's noise stays in
                # k's Jacobian and the heading's corrections moved k 1.0 -> 0.8 in 40 s.
                n = self._noise_after
                var_w = wheel_yaw_rate_var(
                    vl,
                    vr,
                    dt,
                    l2,
                    n.wheel_sigma_mps,
                    n.wheel_sigma_frac,
                    n.yaw_rate_density,
                    n.yaw_rate_frac,
                )
                w_avg, w_var = self.scale_regressor.on_sample(w, dt, var_w)
                w_var = sharpened(w_avg, w_var)
            else:
                var_w = ekf.yaw_rate_var(vl, vr, dt)
                w_avg, w_var = self.scale_regressor.on_sample(w, dt, var_w)
            step = self.history.append(ekf, t, "odo", (v, w, dt, vl, vr, w_avg, w_var))
            if self._chords_live(t):
                self._chords_odometry(t, v, w, dt, ok)
            step.turn = ekf.predict_averaged(v, w, dt, vl, vr, w_avg, w_var)
            self.stats["odometry_integrated"] += 1
            if self._spin_watched:
                self._spin_step(t, v, w, step.turn)
            if self.standstill.on_wheels(vl, vr, dt, l2):
                self._standstill_turn(t)
            if self.cal.state is not _CAL_IDLE:
                self.cal.on_motion(w * dt, abs(v) * dt)
        self._last_odo_t = t
        if self.auto.active:
            self.auto.on_odometry(t, v_left, v_right)
        return self._pose(t)

    def _chords_odometry(self, t: float, v: float, w: float, dt: float, ok: bool) -> None:
        """The chord tracker's (and the track fit's) odometry step, while they are live
        (the state copied, ``s``, only for them; also called by ``fusion._odofast``)."""
        s = self.ekf.s
        self.chords.on_odometry(t, *body_rates(s[IK], s[IC], s[IASYM], v, w, self._l2), dt)
        if self.track_fit is not None and ok:
            self.track_fit.on_odometry(t, v, w, dt)

    def _spin_step(self, t: float, v: float, w: float, turn: float) -> None:
        """The spin watch's step after the sample's predict (``turn``: its heading
        change). Also called by ``fusion._odofast``, which skips it only where
        :meth:`SpinTurn.on_step` would do nothing (|w| below a spin's rate, no spin under
        way)."""
        q = self.spin.on_step(v, w, turn, self._k_rel_var)
        # A spin's slide: the heading widened, as an event a rewind repeats. Only with a
        # course to correct it (GGA only, the fixes would take the widened heading's
        # correction from the wander: random, seed 5010, 11.3 -> 14.9°), and not on RTK
        # fixes (fixed or float), which see the heading themselves while it is narrow
        # (rtk +3.9 % on 7000-7005 widened).
        if q and self._regime_q not in (4, 5) and self._course_recent(t):
            ekf = self.ekf
            self.history.append(ekf, t, "yvar", q)
            ekf.add_yaw_variance(q)
            self.stats["spin_widened_steps"] += 1

    def _k_rel_var(self) -> float:
        return k_rel_var(self.ekf)

    def _wheels_switch(self, ok: bool) -> None:
        """A side became implausible, or plausible again: switch the noise set."""
        self._wheels_were_ok = ok
        # Back from the fixes alone with the heading lost (no course kept it): trust the
        # odometry as before a calibration until the heading is known again.
        self._heading_lost = ok and self.ekf.cov3()[8] > LOST_YAW_VAR
        if not ok:
            self.stats[f"odometry_implausible:{self.wheels.status().split()[2]}"] += 1
            self.chords.clear()  # its turn came from the wheels
            if self.track_fit is not None:
                self.track_fit.clear()
            # The turn it held back was its own, not the robot's; what the robot did
            # meanwhile is as unknown as in the fallback.
            self._held_turn = 0.0
            ekf = self.ekf
            ekf.set_yaw(
                ekf.yaw,
                ekf.cov3()[8] + self._noise_fallback.yaw_rate_density * self.wheels.stuck_s,
            )
            self.history.clear()
            self.pivot.clear()
        self.receiver.restart()
        self.ekf.noise = self._noise_now()
        for t, side, state, reason in self.wheels.drain():  # for the daemon's log
            self.warnings.append((f"odometry side {side} {state}", {"t": t, "reason": reason}))

    def _release_held_turn(self) -> None:
        """The standing side moved again before it was found implausible: it was a pivot
        on that track, and the turn held back is made good, with its uncertainty."""
        ekf = self.ekf
        turn = ekf.s[IK] * self._held_turn
        frac = self.ekf.noise.yaw_rate_frac
        ekf.set_yaw(ekf.yaw + turn, ekf.cov3()[8] + (frac * turn) ** 2)
        self.history.clear()
        self._held_turn = 0.0
        self.stats["odometry_held_turns"] += 1

    def _wheels_fallback(self, t: float, vl: float, vr: float) -> tuple[float, float]:
        """Both wheels' speeds while a side is implausible: the fixes' velocity along the
        heading (so no turn: the course, or the fixes through the heading's correlation
        with the position, steer the heading), or, while the robot spins on the spot
        (``wheel_health.Pivot``), the good wheel and minus it. Along a heading half a
        turn off the motion is the same backwards, so a good wheel driving one way while
        the fixes go the other turns the heading round."""
        self.stats["odometry_fallback_steps"] += 1
        ekf = self.ekf
        left_bad = self.wheels.bad == 0
        v_good = vr if left_bad else vl
        self.pivot.on_good(t, v_good)
        spinning = self.pivot.spinning(t, v_good, self.fix_velocity.sog(t), ekf.yaw)
        travel = self.pivot.onset(t, v_good, spinning)
        if travel:
            # The spin began before the epoch that showed it: its turn so far, made good
            # now (broken_encoder, seed 8012: the heading 16.7° RMS over the run with
            # those turns lost, 10.8° with them).
            turn = ekf.s[IK] * 2.0 * (travel if left_bad else -travel) / self._l2
            frac = ekf.noise.yaw_rate_frac
            ekf.set_yaw(ekf.yaw + turn, ekf.cov3()[8] + (frac * turn) ** 2)
            self.history.clear()
            self.stats["odometry_fallback_spins_made_good"] += 1
        if spinning:
            self.stats["odometry_fallback_spin_steps"] += 1
            return (-v_good, v_good) if left_bad else (v_good, -v_good)
        speed = self.fix_velocity.along(t, ekf.yaw)
        if (
            speed * v_good < 0.0
            and abs(speed) > 0.3
            and abs(v_good) > 0.3
            and self.fix_velocity.along_known(t, ekf.yaw)
        ):
            ekf.set_yaw(ekf.yaw + math.pi, ekf.cov3()[8])
            self.history.clear()
            self.stats["odometry_fallback_heading_flips"] += 1
            speed = -speed
        sog = self.fix_velocity.sog(t)
        if sog is not None and abs(v_good) >= self.cfg.wheel_health.min_speed_mps:
            # The receiver's speed, in the good wheel's direction: along a heading that
            # is off the projection would be short, and too slow a robot for the course.
            speed = math.copysign(math.hypot(sog[1], sog[2]), v_good)
        v = speed / ekf.s[IC]
        return v, v

    def _noise_now(self) -> AugmentedNoise:
        if not self.wheels.ok:
            return self._noise_fallback
        if self._heading_lost or self.odometry_turn_distrusted:
            return self._noise_before
        if not self.calibrated:
            return self._noise_before
        # RTK fixed and float: in a float spell the RTK set alone held the track to its
        # own drift (float spells + 10 s: 25 -> 45 mm on seed 8105), but with the float
        # course believed nearer the receiver's (heading_aiding.rtk_float_course_sigma_mps)
        # both the heading and the track gained (docs/accuracy.md).
        return self._noise_rtk if self._regime_q in (4, 5) else self._noise_after

    # -- the first fix ------------------------------------------------------------------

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
        ekf.pin_wander(bias_var)
        self.history.clear()
        self.receiver.restart()
        self.fix_nis.clear()
        self.fix_watch.clear()
        # A learnt asymmetry (start_from) is known already: the course need not widen it.
        self._course_opened = self.stats["started_from_learned"] > 0
        self._held_turn = 0.0
        self.initialised = True

    # -- output ---------------------------------------------------------------------------

    def _pose(self, t: float) -> Pose:
        ekf = self.ekf
        x, y, yaw = ekf.x, ekf.y, ekf.yaw  # not ekf.s: that copies all the states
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

"""GPS fixes: gated on quality, satellites and HDOP, given a sigma (GST, HDOP or the
config's) and a receiver regime (RTK fixed, float or other), fused at their epoch through
the history, and after repeated innovation rejections imposed as a position reset.

The first fix initialises the state (and the datum, if the config has none). After
``reject_limit`` rejections in a row, or ``reject_timeout_s`` of them, the position is
reset to GPS so the filter can never lock GPS out (ArduPilot's glitch reset).
"""

from __future__ import annotations

import math

from ..messages import GpsFix
from ._generated import body_rates
from .augmented import IASYM, IBX, IBY, IC, IK, IX, IY, IYAW, N
from .estimator_state import FOUND_YAW_VAR, EstimatorState, gps_regime
from .geodesy import Datum, LocalFrame
from .rtk_heading import fix_corrects_heading, scales_learnt, standing


class FixesMixin(EstimatorState):
    """The estimator's fix gating, fusion and glitch reset."""

    @property
    def gps_sigma(self) -> float:
        """The configured fix sigma of the current noise set (no GST, no HDOP)."""
        n = self.cfg.noise.after if self.calibrated else self.cfg.noise.before
        return n.gps_sigma_m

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
        elif (
            self._gst is not None
            and m.t - self._gst[0] <= g.gst_max_age_s
            and (gps_regime(m.quality) in self._gst_by_regime)
        ):
            # GST comes after the epoch's GGA, so a fix takes an earlier epoch's sigma:
            # the last one of its own regime. The previous epoch's is of another
            # regime when the receiver has just changed (float -> fixed): the first
            # fixed fix after a float spell was believed to the float's 26 cm and
            # wasted, the track 0.6 s back on the centimetres instead of 0.2 s.
            sigma, src = self._gst_by_regime[gps_regime(m.quality)], "gst"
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
        if self.initialised:
            zx, zy = self._back_to_step(t_meas, zx, zy)
        sigma, src = self.fix_sigma(m)
        self.stats[f"fix_sigma_from_{src}"] += 1
        g = self.cfg.gps
        floor, fraction, tau = self._regime(m)
        var = sigma * sigma
        regime = gps_regime(m.quality)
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
            hfp = self._heading_from_position(m.t, t_meas, regime)
            accepted = self.history.insert(
                ekf, t_meas, "pos", (zx, zy, r_white, g.gate_nis, hfp), self._apply
            )
            if accepted is None:  # older than the history: fuse it now
                self.stats["fixes_late"] += 1
                accepted = ekf.update_position(zx, zy, r_white, g.gate_nis, hfp)
        if regime != self._regime_q:
            self._regime_q = regime
            ekf.noise = self._noise_now()  # RTK fixes have a noise set of their own
        self._retrust_on_rtk(m.t, regime, bool(accepted))
        if accepted:
            self.stats["fixes_used"] += 1
            if self._heading_lost and ekf.cov3()[8] < FOUND_YAW_VAR:
                self._heading_lost = False
                ekf.noise = self._noise_now()
            if before is not None:
                self.fix_nis.add(self._fix_nis)
                now = self._antennas(None)
                if self.wheels.ok and now is not None:  # no dead reckoning to learn against
                    # A heading known worse than this turns the dead-reckoned track away
                    # from the fixes by metres, which the learning would take for wander.
                    max_sd = math.radians(self.cfg.receiver_model.max_heading_sigma_deg)
                    learn = ekf.cov3()[8] <= max_sd * max_sd
                    self.receiver.on_fix(t_meas, (zx, zy), sigma, *before, now[1], learn)
            self._rejects = 0
            self._reject_since = None
            self.last_fix_t = m.t
            self.last_fix = m
            if before is not None:
                self._watch_fix(t_meas, zx, zy, var, r_white, bias_var, before)
            # RTK fixes carry a sigma the calibration may scale with; others do not.
            self.cal.on_fix(zx, zy, sigma if regime != 1 and src == "gst" else None)
            self.fix_velocity.on_fix(t_meas, zx, zy, r_white)
            chord = self.chords.on_fix(t_meas, zx, zy, r_white, bias_var) if live else None
            if chord is not None:
                self._chord(m.t, chord)
            if live:
                self._track_fit(t_meas, zx, zy, r_white, bias_var)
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
            self.fix_watch.clear()
        elif before is not None:
            self._watch_fix(t_meas, zx, zy, var, r_white, bias_var, before)
        self._motion_yaw(live, t_meas, zx, zy, r_white, bias_var)

    def _back_to_step(self, t_meas: float, zx: float, zy: float) -> tuple[float, float]:
        """The fix moved back by the antenna's motion from the last odometry step before
        its epoch to the epoch.

        The history fuses a fix on the state of the last odometry step at or before
        ``t_meas``, on average half an odometry period (10 ms at 50 Hz) earlier: the
        track then led the truth by that much, 0.7 cm at 0.7 m/s, half of an RTK fix's
        noise, all of it along the track. The motion over that gap is the next step's
        (the one whose interval holds the epoch), or this one's when it has not come."""
        e = self.history.event_before(t_meas, "odo")
        if e is None:
            return zx, zy
        gap = t_meas - e.t
        if not gap > 0.0:
            return zx, zy
        step = e
        for later in self.history.events_after(t_meas):
            if later.kind == "odo":
                step = later
                break
        s = self.ekf.s
        v, w = body_rates(s[IK], s[IC], s[IASYM], step.data[0], step.data[1], self._l2)
        # The heading at the step before the epoch: the state the next step starts from.
        yaw0 = s[IYAW] if step is e else self.ekf.snapshot_value(step.snapshot, IYAW)
        turn = w * gap
        l1 = self.cfg.robot.gps_offset_m
        yaw1 = yaw0 + turn
        phi = yaw0 + 0.5 * turn
        dx = v * gap * math.cos(phi) + l1 * (math.cos(yaw1) - math.cos(yaw0))
        dy = v * gap * math.sin(phi) + l1 * (math.sin(yaw1) - math.sin(yaw0))
        return zx - dx, zy - dy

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
        snap = e.snapshot
        x, y, yaw = v(snap, IX), v(snap, IY), v(snap, IYAW)
        return (x + l1 * math.cos(yaw), y + l1 * math.sin(yaw)), now

    def _heading_from_position(self, t: float, t_meas: float, regime: int) -> bool:
        """Whether a fix may correct the heading (through its correlation with position).

        While the course over ground is being fused it observes the heading directly;
        a fix then only moves position and wander (a Schmidt update), because a fix's
        slow error, showing up as a position innovation after an outage or a long stop,
        would otherwise be read as a heading error and yank the heading by degrees.
        RTK fixes have rules of their own (``fusion.rtk_heading``).
        """
        default = not self._course_recent(t)
        if regime == 1:
            return default
        limit = math.radians(self.cfg.heading_aiding.rtk_fix_heading_max_sigma_deg)
        ekf = self.ekf
        return fix_corrects_heading(
            regime,
            default,
            ekf.cov3()[8],
            limit * limit,
            standing(self.history.event_before(t_meas, "odo")),
            scales_learnt(ekf.p_flat),
        )

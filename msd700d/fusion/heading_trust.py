"""Heading trust: what the estimator does with the heading watch's verdicts.

The watch (``fusion.heading_watch``) sees each heading innovation, the fixes' drift
across the track and the Gaussian-sum yaw estimator (``fusion.yaw_gsf``); here its
reasons become a heading reset, the odometry's turns distrusted, or the heading counted
as calibrated once its sigma is small enough.
"""

from __future__ import annotations

import math

from .augmented import IASYM, IK, IYAW, N
from .estimator_state import EstimatorState
from .motion import yaw_to_heading

# The yaw estimator's hypotheses turn with the filter's asymmetry-corrected odometry: a
# wheel asymmetry the filter has not learnt (its sigma still near the prior's) turns the
# bank as wrongly as the filter, steadily, while it looks confident, and a heading held
# to it makes the position worse. It floors a distrusted heading only once the
# asymmetry's sigma is below this fraction of ``filter.wheel_asymmetry_sigma``. On the
# simulator (seeds 6000-8011) 0.5-0.6 let in runs whose position it made 20-30 % worse
# (carpark 6002/6003, random 6002); at 0.4 all but one of the runs it changes end with
# both a better heading and a better position (docs/accuracy.md).
_ASYM_LEARNT = 0.4


class HeadingTrustMixin(EstimatorState):
    """The estimator's heading resets, odometry distrust and calibration by sigma."""

    def _watch(self, source: str, ok: bool, t: float) -> str | None:
        """Show the heading watch the innovation just fused (or refused) from ``source``
        at ``t``; returns its reason to reset the heading, if any."""
        innov = self.ekf.innovation
        y = innov[0] if innov else 0.0
        reason = self.watch.on_innovation(source, y, self.ekf.nis, ok, t)
        if ok and source == "course" and not self._course_opened:
            self._course_opened = True
            self._open_asymmetry(self.cfg.filter.wheel_asymmetry_course_sigma)
        self._check_calibrated()
        return reason

    def _reset_heading(self, t: float, source: str, reason: str, yaw: float, var: float) -> None:
        """Replace a heading that is wrong (as PX4's EKF2 resets its yaw): to ``yaw`` with
        the variance of the measurement it comes from; counted and kept in the events."""
        old = self.ekf.yaw
        self.ekf.set_yaw(yaw, var)
        self.history.clear()
        self.watch.reset_done(t, source, reason)
        self.rtk_retrust.clear()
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
        self.rtk_retrust.clear()
        self.ekf.noise = self._noise_now()

    def _retrust_on_rtk(self, t: float, regime: int, accepted: bool) -> None:
        """Trust the odometry's turns again after a clean stretch of RTK fixed fixes
        (``fusion.rtk_heading.RtkRetrust``)."""
        if not self.rtk_retrust.on_fix(t, regime, accepted, self.odometry_turn_distrusted):
            return
        if not self.wheels.ok:
            return
        self.odometry_turn_distrusted = False
        self.stats["odometry_turn_retrusted"] += 1
        self._heading_event(
            f"t={t:.1f} odometry turns trusted again: "
            f"{self.rtk_retrust.retrust_s:.0f} s of RTK fixed fixes"
        )
        self.ekf.noise = self._noise_now()

    def _watch_lateral(self, t: float) -> None:
        """Show the heading watch the fix just fused, across the track, while driving
        on the after-calibration noise set (the fixes keep the before set's honest)."""
        if not self.calibrated or self.odometry_turn_distrusted:
            return
        if not self.cfg.heading_watch.lateral_enabled:
            return  # its samples are not independent under a slow wander: see the key
        if not self._course_recent(t):
            # Without a course the lean is mostly the receiver's wander: its time constant
            # (~30 s) spans the whole window, so the window holds one or two independent
            # samples, not 50, and the test fires on chance; and a distrusted heading
            # has nothing GGA-only to bring it back (docs/accuracy.md).
            return
        odo = self.history.event_before(t, "odo")
        innov = self.ekf.innovation
        min_speed = self.cfg.heading_aiding.min_speed_mps
        if odo is None or abs(odo.data[0]) < min_speed or len(innov) != 2:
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
        gvar = my.bank.var
        t_now = self._last_odo_t if self._last_odo_t is not None else t
        if self.odometry_turn_distrusted:
            # Its hypotheses turn with the odometry, so it cannot reset the heading it
            # distrusts; but the filter, on the before noise set, soon knows nothing of
            # its heading (tens of degrees), and the estimator still does.
            self._gsf_floor(t_now, yaw, gvar)
            return
        reason = self.watch.on_gsf(t_now, ekf.yaw, p[IYAW * (N + 1)], yaw, gvar)
        if reason is not None:
            self._reset_heading(t_now, "gsf", reason, yaw, gvar)
        else:
            self._check_calibrated()

    def _gsf_floor(self, t: float, yaw: float, gvar: float) -> None:
        """While the odometry's turns are distrusted, fuse the confident yaw estimator's
        yaw into the heading alone, its variance times
        ``heading_watch.gsf_distrusted_variance_factor``: a floor under a heading the
        before noise set lets drift to tens of degrees, not a second copy of the fixes
        the filter fused already (hence the inflation, and no move of the position,
        ``fusion.yaw_only``). Counted as ``gsf_used`` / ``gsf_rejected``."""
        hw = self.cfg.heading_watch
        factor = hw.gsf_distrusted_variance_factor
        if factor <= 0 or not gvar < math.radians(hw.gsf_confident_sigma_deg) ** 2:
            return
        p = self.ekf.p_flat
        pyy = p[IYAW * (N + 1)]
        if pyy <= gvar:
            return  # the filter knows its heading as well as the estimator does
        prior = self.cfg.filter.wheel_asymmetry_sigma
        if prior > 0 and p[IASYM * (N + 1)] > (_ASYM_LEARNT * prior) ** 2:
            return
        r_var = gvar * factor
        self._fuse_at(t, "hdg", (yaw, r_var, self.cfg.heading_aiding.gate_nis), "gsf")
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

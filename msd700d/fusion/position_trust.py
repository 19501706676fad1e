"""Position trust: what the estimator does when the fix watch says the fused track has
left the fixes (``fusion.fix_watch``).

The track is moved onto the fixes (the window's median distance, less what the updates
since took up), the receiver's wander restarts from zero with the position
anti-correlated to it as at the first fix, and the heading — a confidently wrong heading
is what carries a track away from its fixes — is widened to
``fix_watch.heading_sigma_deg`` (90°: unknown), so that the next fixes, or the yaw
estimator's handover, set it again. Counted (``fix_watch_resets``), kept in the heading
events and warned about for the daemon's log.
"""

from __future__ import annotations

import math

from .augmented import IX, IY, IYAW, N
from .estimator_state import EstimatorState


class PositionTrustMixin(EstimatorState):
    """The estimator's reset of a fused track that is worse than its fixes."""

    def _watch_fix(
        self,
        t: float,
        zx: float,
        zy: float,
        fix_var: float,
        white_var: float,
        bias_var: float,
        before: tuple[tuple[float, float], tuple[float, float]],
    ) -> None:
        """Show the fix watch a fix of the consumer regime (fused or refused), with the
        antenna the filter predicted at its epoch and now, before this fix (``before``)."""
        if self._course_recent(t):
            # A course observes the heading directly (the heading watch resets a wrong
            # one); a track far from its fixes is then the filter having learnt a large
            # wander excursion from a good dead reckoning, which a reset would throw away.
            self.fix_watch.clear()
            return
        (ax, ay), (nx0, ny0) = before
        ekf = self.ekf
        s = ekf.s
        l1 = self.cfg.robot.gps_offset_m
        # How far this fix's update (if it was fused) moved the antenna at the current step.
        mx = s[IX] + l1 * math.cos(s[IYAW]) - nx0
        my = s[IY] + l1 * math.sin(s[IYAW]) - ny0
        # The fixes' error as the receiver states it (GST, HDOP) or as the learnt model
        # has it, the smaller: a model that has learnt a wide wander from a dead
        # reckoning gone wrong would otherwise excuse the track's distance.
        test_var = min(white_var + bias_var, fix_var)
        shift = self.fix_watch.on_fix(t, zx - ax, zy - ay, test_var, (mx, my), self._fix_nis)
        if shift is None:
            return
        sx, sy = shift
        var = white_var + bias_var
        ekf.reset_position(s[IX] + sx, s[IY] + sy, var, bias_var)
        ekf.pin_wander(bias_var)
        sigma = math.radians(self.cfg.fix_watch.heading_sigma_deg)
        p_yaw = ekf.p_flat[IYAW * (N + 1)]
        if sigma * sigma > p_yaw:
            ekf.set_yaw(ekf.yaw, sigma * sigma)
        self.history.clear()
        self.receiver.restart()
        self.stats["fix_watch_resets"] += 1
        ratio = self.fix_watch.last_ratio
        text = (
            f"t={t:.1f} position reset onto the fixes: the track ran {ratio:.1f}× their "
            f"error from them, moved {math.hypot(sx, sy):.1f} m"
        )
        self._heading_event(text)
        self.warnings.append(
            ("fused track left the fixes", {"t": t, "moved_m": math.hypot(sx, sy)})
        )
        del self.warnings[:-20]  # nobody drains them in a replay

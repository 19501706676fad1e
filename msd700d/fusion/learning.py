"""What the estimator learns about the robot, and the bounds it must not hide.

The learnt scales can start a later run (``learned`` / ``start_from``; the daemon keeps
them in ``filter.learned_state_file``); a learnt state on its physical bound, or odometry
that turns a standing robot, is counted and warned about (``take_warnings``).
"""

from __future__ import annotations

import math
from typing import Any

from .augmented import IASYM, IC, IK
from .estimator_state import EstimatorState


class LearningMixin(EstimatorState):
    """The estimator's learnt state, its bounds and its warnings."""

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

    def _check_bounds(self, t: float) -> None:
        """Report a learnt state that sits on its physical bound (the core holds it there):
        counted once per arrival (``bound_hit:<name>``), listed in status ``at_bound`` while
        it stays, and a warning for the log."""
        s = self.ekf.s
        at_bound = self.at_bound
        for name, i, lo, hi, arrive, leave in self._bounded_edges:
            v = s[i]
            # Within 1 % of the range of a bound is on it; it has left beyond 5 %: an
            # estimate pressing on its bound moves by a hair between clamps, and that is
            # one arrival, not one per fix.
            was = name in at_bound
            low, high = leave if was else arrive
            on = v <= low or v >= high
            if on and not was:
                self.at_bound.add(name)
                self.stats[f"bound_hit:{name}"] += 1
                self.warnings.append(
                    (f"{name} reached its bound", {"t": t, "value": v, "bound": [lo, hi]})
                )
                del self.warnings[:-20]  # nobody drains them in a replay
            elif not on and was:
                at_bound.discard(name)

    def _open_asymmetry(self, sigma: float, by: str = "course") -> None:
        """Widen the wheel asymmetry's uncertainty to at least ``sigma`` (its value and
        correlations kept). Its start sigma is small because, seen only through the
        fixes, an open asymmetry lets the heading follow their wander; a course over
        ground sees it within a straight, and with it a tight start makes the filter
        explain the odometry's false turn on a straight by the yaw-rate scale instead
        (k ran to 0.2-0.45 on robots with k = 0.7-1.0 and a 2-4 % asymmetry)."""
        f = self.cfg.filter
        if f.wheel_asymmetry_sigma <= 0:
            return
        sigma = min(sigma, 0.5 * f.wheel_asymmetry_max)  # the bound is 2 sigma out at least
        if sigma <= 0:
            return
        ekf = self.ekf
        P = ekf.P
        if P[IASYM, IASYM] >= sigma * sigma:
            return
        P[IASYM, IASYM] = sigma * sigma  # a larger diagonal keeps P positive definite
        ekf.P = P
        self.history.clear()  # a rewind would restore the narrow one
        self.stats[f"asymmetry_opened_by_{by}"] += 1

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

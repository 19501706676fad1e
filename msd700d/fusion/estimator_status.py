"""The estimator's status: the state's sigmas, the learnt scales, the calibration, the
heading watch and the counters, as the control protocol's ``status`` reply shows them."""

from __future__ import annotations

import math
from typing import Any

from .augmented import IASYM, IBX, IBY, IC, IK, IX, IY, IYAW
from .estimator_state import EstimatorState


class StatusMixin(EstimatorState):
    """The estimator's status report."""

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
                "track_fit": None if self.track_fit is None else self.track_fit.status(),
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
            "fix_watch": {**self.fix_watch.status(), "resets": self.stats["fix_watch_resets"]},
            "calibration": self._cal_status(),
            **self._heading_status(),
            "counters": dict(sorted(self.stats.items())),
        }

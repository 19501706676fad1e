"""The estimator's control commands: calibration steps (``auto`` included),
``set_heading``, ``reset`` and ``status`` (see ``protocol.control``)."""

from __future__ import annotations

import math
from typing import Any

from ..messages import Command
from .calibration import CalibrationError
from .estimator_state import EstimatorState
from .motion import heading_to_yaw, yaw_to_heading


class CommandsMixin(EstimatorState):
    """The estimator's commands and calibration steps."""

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

    def _mark_calibrated(self) -> None:
        if not self.calibrated:
            self.calibrated = True
            self.ekf.noise = self._noise_now()

    def reset(self) -> None:
        """Forget the state: wait for a fix, heading uncalibrated (the datum is kept)."""
        self.initialised = False
        self.calibrated = False
        self.odometry_turn_distrusted = False
        self.rtk_retrust.clear()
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
        if self.track_fit is not None:
            self.track_fit.clear()

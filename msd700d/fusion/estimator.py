"""The estimator: messages in, poses out. Pure and synchronous.

It owns the EKF, the datum, the heading calibration and the choice of noise set, and it
turns each message into at most one pose:

- ``WheelSpeeds`` → predict (the document's mode 0 when no fix follows) → a ``Pose``;
- ``GpsFix`` → the first initialises the state (and the datum, if the config has none),
  later ones update it (mode 1); fixes also feed the calibration at A and B;
- ``Command`` → calibration steps, ``set_heading`` and ``reset``; returns the reply.

Time comes only from the messages (``t``), so a replay reproduces a live run exactly.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from ..config import Config, NoiseConfig
from ..messages import Command, GpsEpoch, GpsFix, Message, Pose, WheelSpeeds
from .calibration import Calibration, CalibrationError, CalState
from .ekf import Ekf, NoiseParams
from .geodesy import Datum, LocalFrame
from .motion import wrap_angle

_HALF_PI = 0.5 * math.pi


def heading_to_yaw(deg: float) -> float:
    """Degrees clockwise from north → radians CCW from east, in (−π, π]."""
    return wrap_angle(_HALF_PI - math.radians(deg))


def yaw_to_heading(yaw: float) -> float:
    """Radians CCW from east → degrees clockwise from north, in [0, 360)."""
    h = (90.0 - math.degrees(yaw)) % 360.0
    return 0.0 if h >= 360.0 else h


def _noise(n: NoiseConfig) -> NoiseParams:
    return NoiseParams(
        n.wheel_sigma_mps, n.wheel_sigma_frac, n.yaw_rate_density, n.document_sigma, n.yaw_rate_frac
    )


class Estimator:
    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        r = cfg.robot
        self._noise_before = _noise(cfg.noise.before)
        self._noise_after = _noise(cfg.noise.after)
        self.ekf = Ekf(
            r.wheel_base_m,
            r.gps_offset_m,
            self._noise_before,
            cfg.filter.process_noise == "document",
        )
        d = cfg.datum
        self.frame: LocalFrame | None = None
        if d.lat is not None and d.lon is not None:
            self.frame = LocalFrame(Datum(d.lat, d.lon, d.alt or 0.0))
        bp = cfg.bandpass
        self._bp = (bp.low_rad_s, bp.high_rad_s, bp.gain) if bp.enabled else None
        self._l2 = r.wheel_base_m
        self.stats: Counter[str] = Counter()
        self._new_calibration()
        self.initialised = False
        self.calibrated = False
        self.last_fix_t: float | None = None
        self.last_fix: GpsFix | None = None
        self.last_pose: Pose | None = None

    def _new_calibration(self) -> None:
        c = self.cfg.calibration
        self.cal = Calibration(
            min_fixes=c.min_fixes,
            min_baseline_m=c.min_baseline_m,
            gps_offset_m=self.cfg.robot.gps_offset_m,
            gps_sigma_m=self.cfg.noise.after.gps_sigma_m,
            odo_dyaw_frac=c.dyaw_sigma_frac,
        )

    @property
    def gps_sigma(self) -> float:
        n = self.cfg.noise.after if self.calibrated else self.cfg.noise.before
        return n.gps_sigma_m

    # -- dispatch -------------------------------------------------------------------------

    def handle(self, msg: Message) -> Pose | None:
        """Feed one message; a pose comes back for each odometry sample once initialised."""
        if isinstance(msg, WheelSpeeds):
            return self.on_wheels(msg)
        if isinstance(msg, GpsFix):
            self.on_fix(msg)
        elif isinstance(msg, Command):
            self.on_command(msg)
        elif isinstance(msg, GpsEpoch):
            self.stats["epochs"] += 1
        return None

    # -- odometry -------------------------------------------------------------------------

    def on_wheels(self, m: WheelSpeeds) -> Pose | None:
        if not self.initialised:
            self.stats["odometry_before_first_fix"] += 1
            return None
        dt = m.dt
        if dt is None:
            self.stats["odometry_gaps"] += 1
        else:
            vl, vr = m.v_left, m.v_right
            v = 0.5 * (vr + vl)
            w = (vr - vl) / self._l2
            bp = self._bp
            if bp is not None:
                a = w if w >= 0.0 else -w
                if a < bp[0] or a > bp[1]:
                    w *= bp[2]
            self.ekf.predict(v, w, dt, vl, vr)
            self.stats["odometry_integrated"] += 1
            if self.cal.state is not CalState.IDLE:
                self.cal.on_motion(w * dt, abs(v) * dt)
        return self._pose(m.t)

    # -- GPS ------------------------------------------------------------------------------

    def on_fix(self, m: GpsFix) -> None:
        frame = self.frame
        if frame is None:
            frame = self.frame = LocalFrame(
                Datum(m.lat, m.lon, m.alt if m.alt is not None else 0.0)
            )
            self.stats["datum_from_first_fix"] += 1
        zx, zy = frame.to_local(m.lat, m.lon, m.alt)
        ekf = self.ekf
        if not self.initialised:
            self._initialise(zx, zy)
        else:
            ekf.update(zx, zy, self.gps_sigma**2)
        self.stats["fixes_used"] += 1
        self.last_fix_t = m.t
        self.last_fix = m
        self.cal.on_fix(zx, zy)

    def _initialise(self, zx: float, zy: float) -> None:
        f = self.cfg.filter
        yaw = heading_to_yaw(f.initial_heading_deg)
        l1 = self.cfg.robot.gps_offset_m
        self.ekf.reset(
            zx - l1 * math.cos(yaw),
            zy - l1 * math.sin(yaw),
            yaw,
            self.gps_sigma**2,
            math.radians(f.initial_heading_sigma_deg) ** 2,
        )
        self.initialised = True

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
                self._set_heading(heading_to_yaw(deg), sigma)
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
        if step != "finish":
            if step in ("a",) and not self.initialised:
                raise CalibrationError("no fix yet: wait for the GPS before calibrating")
            cal.step(step)
            return {"ok": True, "calibration": cal.status()}
        result = cal.finish()
        self._set_heading(result.yaw + cal.dyaw_since_b, result.sigma_yaw)
        return {"ok": True, "calibration": cal.status()}

    def _set_heading(self, yaw: float, sigma: float) -> None:
        self.ekf.set_yaw(yaw, sigma * sigma)
        if not self.calibrated:
            self.calibrated = True
            self.ekf.set_noise(self._noise_after)

    def reset(self) -> None:
        """Forget the state: wait for a fix, heading uncalibrated (the datum is kept)."""
        self.initialised = False
        self.calibrated = False
        self.ekf.set_noise(self._noise_before)
        self._new_calibration()
        self.last_fix_t = None
        self.last_fix = None
        self.last_pose = None

    # -- output ---------------------------------------------------------------------------

    def _pose(self, t: float) -> Pose:
        ekf = self.ekf
        x, y, yaw = ekf.x, ekf.y, ekf.yaw
        frame = self.frame
        assert frame is not None  # initialised implies a frame
        lat, lon = frame.to_geodetic(x, y)
        lf = self.last_fix_t
        pose = Pose(
            t=t,
            lat=lat,
            lon=lon,
            x=x,
            y=y,
            yaw=yaw,
            heading=yaw_to_heading(yaw),
            cov=ekf.cov(),
            calibrated=self.calibrated,
            fix_age=None if lf is None else t - lf,
        )
        self.last_pose = pose
        return pose

    def status(self) -> dict[str, Any]:
        e = self.ekf
        return {
            "initialised": self.initialised,
            "calibrated": self.calibrated,
            "sigma_x_m": round(math.sqrt(max(e.p00, 0.0)), 4),
            "sigma_y_m": round(math.sqrt(max(e.p11, 0.0)), 4),
            "sigma_heading_deg": round(math.degrees(math.sqrt(max(e.p22, 0.0))), 3),
            "calibration": self.cal.status(),
            "counters": dict(sorted(self.stats.items())),
        }

"""The channels a Foxglove/Lichtblick user sees, and their messages (pure).

One place for what ``msd700d export --mcap`` writes and what the live view serves:
channel topics with their JSON schemas (the ``foxglove.*`` types the Map, 3D, Plot and
Log panels understand, and plain JSON for the rest), and the message dicts built from
what the pipeline saw. No I/O, no clock: every message carries the time it was made
from (the frame's receive time, the log's clock in a replay).

Frames: ``enu`` is the local East-North-Up plane of the estimator (metres from the
datum), ``base_link`` the robot (x forward, z up).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..messages import Command, Frame, GpsFix, Message, Pose, WheelSpeeds

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_VEC3 = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z")},
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
}
_NUM = {"type": "number"}
_STR = {"type": "string"}


def _obj(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props}


# The fields of the foxglove schemas we fill (https://docs.foxglove.dev/docs/sdk/schemas).
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.LocationFix": _obj(
        "foxglove.LocationFix",
        {
            "timestamp": _TIME,
            "frame_id": _STR,
            "latitude": _NUM,
            "longitude": _NUM,
            "altitude": _NUM,
            "position_covariance": {"type": "array", "items": _NUM, "minItems": 9, "maxItems": 9},
            "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3]},
        },
    ),
    "foxglove.PoseInFrame": _obj(
        "foxglove.PoseInFrame",
        {
            "timestamp": _TIME,
            "frame_id": _STR,
            "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}},
        },
    ),
    "foxglove.FrameTransform": _obj(
        "foxglove.FrameTransform",
        {
            "timestamp": _TIME,
            "parent_frame_id": _STR,
            "child_frame_id": _STR,
            "translation": _VEC3,
            "rotation": _QUAT,
        },
    ),
    "foxglove.Log": _obj(
        "foxglove.Log",
        {
            "timestamp": _TIME,
            "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
            "message": _STR,
            "name": _STR,
            "file": _STR,
            "line": {"type": "integer"},
        },
    ),
    "msd700d.WheelSpeeds": _obj(
        "msd700d.WheelSpeeds",
        {"timestamp": _TIME, "v_left": _NUM, "v_right": _NUM, "v": _NUM},
    ),
    "msd700d.Status": _obj(
        "msd700d.Status",
        {
            "timestamp": _TIME,
            "calibrated": {"type": "boolean"},
            "calibration_state": _STR,
            "sigma_x_m": _NUM,
            "sigma_y_m": _NUM,
            "sigma_heading_deg": _NUM,
            "yaw_rate_scale": _NUM,
            "speed_scale": _NUM,
            "fix_age_s": _NUM,
            "counters": {"type": "object"},
            "viewer": {"type": "object"},
        },
    ),
    "msd700d.RawFrame": _obj("msd700d.RawFrame", {"timestamp": _TIME, "text": _STR}),
}


@dataclass(frozen=True, slots=True)
class Channel:
    topic: str
    schema: str
    description: str


CHANNELS: tuple[Channel, ...] = (
    Channel("/fix/fused", "foxglove.LocationFix", "fused position, ENU covariance, per pose"),
    Channel("/fix/raw", "foxglove.LocationFix", "the GPS fixes as received"),
    Channel("/pose", "foxglove.PoseInFrame", "fused pose in the local ENU frame"),
    Channel("/tf", "foxglove.FrameTransform", "enu -> base_link"),
    Channel("/odom/wheels", "msd700d.WheelSpeeds", "wheel speeds, m/s"),
    Channel("/status", "msd700d.Status", "filter state, once a second"),
    Channel("/log", "foxglove.Log", "control commands and calibration events"),
    Channel("/raw/gps", "msd700d.RawFrame", "raw NMEA frames"),
    Channel("/raw/odo", "msd700d.RawFrame", "raw odometry frames"),
)
TOPICS = {c.topic: c for c in CHANNELS}

LOG_INFO = 2
LOG_WARNING = 3


def schema_json(name: str) -> bytes:
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()


def stamp(t: float) -> dict[str, int]:
    ns = round(t * 1e9)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _yaw_quat(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw), "w": math.cos(0.5 * yaw)}


def fused_fix(
    pose: Pose, height: tuple[float, float] | None, offset: float = 0.0
) -> dict[str, Any]:
    """LocationFix of a pose; covariance in ENU (m²), the height's variance last."""
    c = pose.cov
    alt, var_up = (height[0], height[1] ** 2) if height is not None else (0.0, 0.0)
    return {
        "timestamp": stamp(pose.t + offset),
        "frame_id": "enu",
        "latitude": pose.lat,
        "longitude": pose.lon,
        "altitude": alt,
        "position_covariance": [c[0], c[1], 0.0, c[3], c[4], 0.0, 0.0, 0.0, var_up],
        "position_covariance_type": 3,  # KNOWN
    }


def raw_fix(fix: GpsFix, offset: float = 0.0) -> dict[str, Any]:
    known = fix.sigma_lat is not None and fix.sigma_lon is not None
    var_e = fix.sigma_lon**2 if known else 0.0  # type: ignore[operator]
    var_n = fix.sigma_lat**2 if known else 0.0  # type: ignore[operator]
    var_u = fix.sigma_alt**2 if fix.sigma_alt is not None else 0.0
    return {
        "timestamp": stamp(fix.t + offset),
        "frame_id": "enu",
        "latitude": fix.lat,
        "longitude": fix.lon,
        "altitude": fix.alt if fix.alt is not None else 0.0,
        "position_covariance": [var_e, 0.0, 0.0, 0.0, var_n, 0.0, 0.0, 0.0, var_u],
        "position_covariance_type": 2 if known else 0,  # DIAGONAL_KNOWN / UNKNOWN
    }


def pose_in_frame(pose: Pose, offset: float = 0.0) -> dict[str, Any]:
    return {
        "timestamp": stamp(pose.t + offset),
        "frame_id": "enu",
        "pose": {
            "position": {"x": pose.x, "y": pose.y, "z": 0.0},
            "orientation": _yaw_quat(pose.yaw),
        },
    }


def frame_transform(pose: Pose, offset: float = 0.0) -> dict[str, Any]:
    return {
        "timestamp": stamp(pose.t + offset),
        "parent_frame_id": "enu",
        "child_frame_id": "base_link",
        "translation": {"x": pose.x, "y": pose.y, "z": 0.0},
        "rotation": _yaw_quat(pose.yaw),
    }


def wheels(m: WheelSpeeds, offset: float = 0.0) -> dict[str, Any]:
    return {
        "timestamp": stamp(m.t + offset),
        "v_left": m.v_left,
        "v_right": m.v_right,
        "v": 0.5 * (m.v_left + m.v_right),
    }


def status(
    t: float, est: dict[str, Any], fix_age: float | None, extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    out: dict[str, Any] = {
        "timestamp": stamp(t),
        "calibrated": bool(est.get("calibrated", False)),
        "calibration_state": est.get("calibration", {}).get("state", ""),
    }
    for key in ("sigma_x_m", "sigma_y_m", "sigma_heading_deg", "yaw_rate_scale", "speed_scale"):
        if isinstance(est.get(key), int | float):
            out[key] = est[key]
    if fix_age is not None:
        out["fix_age_s"] = fix_age
    out["counters"] = est.get("counters", {})
    if extra:
        out.update(extra)
    return out


def log(t: float, message: str, level: int = LOG_INFO) -> dict[str, Any]:
    return {
        "timestamp": stamp(t),
        "level": level,
        "message": message,
        "name": "msd700d",
        "file": "",
        "line": 0,
    }


def raw_frame(frame: Frame) -> tuple[str, dict[str, Any]]:
    # Bytes outside printable ASCII as \xNN, as the raw log writes them.
    text = "".join(chr(b) if 0x20 <= b < 0x7F else f"\\x{b:02x}" for b in frame.payload)
    return f"/raw/{frame.stream}", {"timestamp": stamp(frame.t), "text": text}


Out = tuple[str, float, dict[str, Any]]  # topic, time, message


class RunMessages:
    """What one run looks like on the channels, message by message.

    ``on_messages`` gets decoded messages and the poses the estimator made of them, a way
    to read the estimator's status (called at most once per ``status_period_s``) and
    the smoothed height. Times are the messages' own plus ``offset`` (0 for a log's
    clock; the live view maps the daemon's monotonic clock to UTC).
    """

    def __init__(self, status_period_s: float = 1.0, offset: float = 0.0) -> None:
        self.status_period_s = status_period_s
        self.offset = offset
        self._next_status = -math.inf
        self._calibrated: bool | None = None
        self._cal_state = ""

    def on_frame(
        self,
        frame: Frame,
        messages: list[Message],
        poses: list[Pose],
        read_status: Callable[[], dict[str, Any]],
        height: Callable[[float], tuple[float, float] | None],
    ) -> list[Out]:
        """A raw log's frame: its text, then what it decoded to."""
        out: list[Out] = []
        if frame.stream in ("gps", "odo"):
            topic, msg = raw_frame(frame)
            out.append((topic, frame.t, msg))
        out.extend(self.on_messages(messages, poses, read_status, height))
        return out

    def on_messages(
        self,
        messages: list[Message],
        poses: list[Pose],
        read_status: Callable[[], dict[str, Any]],
        height: Callable[[float], tuple[float, float] | None],
        extra_status: Callable[[], dict[str, Any]] | None = None,
    ) -> list[Out]:
        off = self.offset
        out: list[Out] = []
        for m in messages:
            if isinstance(m, WheelSpeeds):
                out.append(("/odom/wheels", m.t, wheels(m, off)))
            elif isinstance(m, GpsFix):
                out.append(("/fix/raw", m.t, raw_fix(m, off)))
            elif isinstance(m, Command):
                body = " ".join(f"{k}={v}" for k, v in m.body.items())
                out.append(("/log", m.t, log(m.t + off, f"control: {body}")))
        for p in poses:
            out.append(("/fix/fused", p.t, fused_fix(p, height(p.t), off)))
            out.append(("/pose", p.t, pose_in_frame(p, off)))
            out.append(("/tf", p.t, frame_transform(p, off)))
        if poses:
            last = poses[-1]
            t = last.t + off
            if self._calibrated is not None and last.calibrated != self._calibrated:
                what = "heading calibrated" if last.calibrated else "heading no longer calibrated"
                out.append(("/log", last.t, log(t, f"{what}: {last.heading:.2f}°")))
            self._calibrated = last.calibrated
            if last.t >= self._next_status:
                self._next_status = last.t + self.status_period_s
                est = read_status()
                extra = extra_status() if extra_status is not None else None
                out.append(("/status", last.t, status(t, est, last.fix_age, extra)))
                state = est.get("calibration", {}).get("state", "")
                if state != self._cal_state:
                    out.append(("/log", last.t, log(t, f"calibration: {state}")))
                    self._cal_state = state
        return out

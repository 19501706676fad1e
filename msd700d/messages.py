"""The value types that travel from the ports to the estimator and out again.

Every message carries ``t``: the receive time of the frame it came from, in seconds on
the monotonic clock of the machine that received it (live) or of the log (replay). The
estimator takes time only from here, never from a clock, which is what makes a replay of
a recorded log reproduce the live run exactly.

The types are plain slotted dataclasses, not frozen ones, on purpose: a frozen
dataclass costs ~2–4 µs more to build (its __init__ goes through object.__setattr__),
and one is built per odometry sample and per pose. Treat them as immutable all the same:
nothing downstream of a decoder mutates a message.

Streams (the raw log's names): ``gps`` (NMEA lines), ``odo`` (motor controller frames),
``ctl`` (accepted control commands as JSON).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

Stream = Literal["gps", "odo", "ctl"]
STREAMS: tuple[Stream, ...] = ("gps", "odo", "ctl")


@dataclass(slots=True)
class Frame:
    """One framed unit of input as received: a line without its terminator."""

    t: float
    stream: Stream
    payload: bytes


@dataclass(slots=True)
class WheelSpeeds:
    """One odometry sample: wheel surface speeds in m/s (forward positive).

    ``dt`` is the time in seconds this sample's speeds held for, measured on the
    controller's own clock where it sends one, else from receive times. ``None`` means
    "do not integrate this sample" (the first sample, or a gap beyond ``max_dt``): the
    estimator re-anchors its odometry time without moving the state blindly.
    """

    t: float
    v_left: float
    v_right: float
    dt: float | None


@dataclass(slots=True)
class GpsFix:
    """A GNSS position, emitted as soon as the first position-bearing sentence of an
    epoch arrives (the estimator does not wait for the epoch to close).

    lat/lon in degrees (WGS84), alt in metres above the ellipsoid if known (else MSL if
    that is all the receiver gives, else None); ``geoid_sep`` the receiver's geoid
    separation (ellipsoid − MSL) in metres when it gave one, so alt − geoid_sep is MSL.
    ``quality`` is the GGA fix quality (0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK
    float; the decoder passes no dead-reckoned fixes) where known, None when the epoch's
    first sentence carries none (RMC/GLL: valid status maps to 1).
    ``utc`` is the receiver's time of day in seconds since midnight; ``date`` is
    (year, month, day) where known. Sigmas are 1-sigma metres (from GST) if known.
    """

    t: float
    lat: float
    lon: float
    alt: float | None = None
    quality: int | None = None
    satellites: int | None = None
    hdop: float | None = None
    utc: float | None = None
    date: tuple[int, int, int] | None = None
    speed_mps: float | None = None
    course_deg: float | None = None
    sigma_lat: float | None = None
    sigma_lon: float | None = None
    sigma_alt: float | None = None
    talker: str = ""
    sentence: str = ""
    geoid_sep: float | None = None


@dataclass(slots=True)
class GpsEpoch:
    """Everything the sentences of one epoch (same UTC time) said, merged.

    Emitted when the epoch closes (a sentence with another time arrives, or at the end
    of input). Used by ``msd700d decode`` and for statistics; the estimator has already
    consumed the epoch's position as a :class:`GpsFix`.
    """

    t: float
    utc: float | None
    date: tuple[int, int, int] | None
    lat: float | None
    lon: float | None
    alt: float | None
    quality: int | None
    satellites: int | None
    hdop: float | None
    speed_mps: float | None
    course_deg: float | None
    sigma_lat: float | None = None
    sigma_lon: float | None = None
    sigma_alt: float | None = None
    status: str | None = None  # RMC status: "A" valid, "V" void
    mode: str | None = None  # RMC/GNS mode indicator: A, D, E, F, R, N …
    sentences: tuple[str, ...] = ()


@dataclass(slots=True)
class Command:
    """An accepted control command (calibrate / set_heading / reset …) as a JSON object."""

    t: float
    body: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Heading:
    """An absolute heading from a sensor on the robot (the CMPS12 compass over rosserial).

    ``heading_deg``: clockwise from true north in [0, 360) (the sensor's bearing with its
    declination and mounting offset applied); ``sigma_deg``: its 1-sigma.
    """

    t: float
    heading_deg: float
    sigma_deg: float


Message = WheelSpeeds | GpsFix | GpsEpoch | Command | Heading


@dataclass(slots=True)
class Pose:
    """The fused pose after one odometry sample.

    x, y metres east/north of the datum; yaw radians CCW from east in (−π, π];
    heading degrees clockwise from true north in [0, 360); cov the 3×3 covariance of
    (x, y, yaw), row-major; fix_age seconds since the last fix used, or None.
    """

    t: float
    lat: float
    lon: float
    x: float
    y: float
    yaw: float
    heading: float
    cov: tuple[float, float, float, float, float, float, float, float, float]
    calibrated: bool
    fix_age: float | None

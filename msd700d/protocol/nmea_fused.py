"""The fused pose as NMEA (GGA, RMC, HDT, GST), for any NMEA consumer.

HDT is sent only once the heading is calibrated; RMC's speed and course come from the
odometry (the caller passes them), not from differencing fused positions, which would
spike at every GPS correction.

Pure: the caller supplies the UTC time and date (the daemon takes them from the
receiver's last fix advanced by its age, which is an edge concern).
"""

from __future__ import annotations

import math

from ..messages import GpsFix, Pose
from . import nmea_encode as enc

DEAD_RECKONING = 6  # GGA quality "estimated (dead reckoning)"


def error_ellipse(cov: tuple[float, ...]) -> tuple[float, float, float]:
    """(σ major, σ minor, orientation of the major axis in degrees from true north)."""
    a, b, c = cov[0], cov[1], cov[4]  # var east, cov en, var north
    mean = 0.5 * (a + c)
    d = math.sqrt(max(0.25 * (a - c) ** 2 + b * b, 0.0))
    major = math.sqrt(max(mean + d, 0.0))
    minor = math.sqrt(max(mean - d, 0.0))
    # Angle of the major axis from east (CCW), then as a bearing from north.
    ang_e = 0.5 * math.atan2(2.0 * b, a - c)
    bearing = (90.0 - math.degrees(ang_e)) % 180.0
    return major, minor, bearing


def fused_gga(
    pose: Pose,
    utc_s: float,
    last_fix: GpsFix | None,
    fix_timeout_s: float,
    talker: str = "GP",
) -> bytes:
    """GGA of the fused position: the last fix's quality while it is fresh, else dead
    reckoning; satellites, HDOP and altitude from the last fix. Also what goes up to an
    NTRIP caster."""
    fresh = pose.fix_age is not None and pose.fix_age <= fix_timeout_s
    quality = DEAD_RECKONING
    sats = hdop = alt = sep = None
    if last_fix is not None:
        sats, hdop, alt, sep = last_fix.satellites, last_fix.hdop, last_fix.alt, last_fix.geoid_sep
        if alt is not None and sep is not None:
            alt -= sep  # GGA carries MSL altitude plus the separation, as received
        if fresh:
            quality = last_fix.quality or 1
    utc_s %= 86400.0
    return enc.gga(utc_s, pose.lat, pose.lon, quality, sats, hdop, alt, sep, talker=talker)


def fused_sentences(
    pose: Pose,
    utc_s: float,
    date: tuple[int, int, int] | None,
    speed_mps: float | None,
    course_deg: float | None,
    last_fix: GpsFix | None,
    fix_timeout_s: float,
    talker: str = "GP",
) -> list[bytes]:
    fresh = pose.fix_age is not None and pose.fix_age <= fix_timeout_s
    major, minor, orient = error_ellipse(pose.cov)
    sig_e = math.sqrt(max(pose.cov[0], 0.0))
    sig_n = math.sqrt(max(pose.cov[4], 0.0))
    utc_s %= 86400.0
    out = [
        fused_gga(pose, utc_s, last_fix, fix_timeout_s, talker),
        enc.rmc(
            utc_s,
            date,
            pose.lat,
            pose.lon,
            speed_mps,
            course_deg,
            mode="A" if fresh else "E",
            talker=talker,
        ),
        enc.gst(
            utc_s,
            math.hypot(sig_e, sig_n),
            major,
            minor,
            orient,
            sig_n,
            sig_e,
            None,
            talker=talker,
        ),
    ]
    if pose.calibrated:
        # Before calibration the heading is a guess: say nothing rather than mislead.
        out.insert(2, enc.hdt(pose.heading, talker=talker))
    return out

"""The fused pose as NMEA (GGA, GBS, PSRFEPE, RMC, HDT, GST), for any NMEA consumer.

HDT is sent only once the heading is calibrated; RMC's speed and course come from the
odometry (the caller passes them), not from differencing fused positions, which would
spike at every GPS correction. The error estimates are the fused covariance's: GBS and
GST the 1-sigma east/north (and height), PSRFEPE their root sum square, which is where
gpsd reads ``epx``/``epy`` and ``eph`` from (it derives them from HDOP otherwise).

Pure: the caller supplies the UTC time and date (the daemon takes them from the
receiver's last fix advanced by its age, which is an edge concern).
"""

from __future__ import annotations

import datetime as _dt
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


def fused_time(
    fix_utc: float, fix_date: tuple[int, int, int] | None, age_s: float, now: _dt.datetime
) -> tuple[float, tuple[int, int, int]]:
    """(UTC time of day s, date) of a pose ``age_s`` after a fix of time of day
    ``fix_utc``: the receiver's date where it gave one, carried over midnight; else the
    day that puts the time nearest to ``now`` (the system's UTC clock), so that every
    sentence carries a date (gpsd cannot date a time without one, and its cycle
    detector then learns the wrong end of cycle).
    """
    if fix_date is not None:
        day = _dt.datetime(*fix_date, tzinfo=_dt.UTC)
    else:
        midnight = now.replace(hour=0, minute=0, second=0, microsecond=0)
        days = [midnight + _dt.timedelta(days=k) for k in (-1, 0, 1)]
        day = min(
            days, key=lambda d: abs((d + _dt.timedelta(seconds=fix_utc) - now).total_seconds())
        )
    t = day + _dt.timedelta(seconds=fix_utc + age_s)
    tod = t.hour * 3600 + t.minute * 60 + t.second + t.microsecond / 1e6
    return tod, (t.year, t.month, t.day)


def fused_gga(
    pose: Pose,
    utc_s: float,
    last_fix: GpsFix | None,
    fix_timeout_s: float,
    talker: str = "GP",
    height: tuple[float, float] | None = None,
) -> bytes:
    """GGA of the fused position: the last fix's quality while it is fresh, else dead
    reckoning; satellites and HDOP from the last fix, the altitude from ``height`` (the
    smoothed ellipsoidal height, m) or else the last fix's. Also what goes up to an
    NTRIP caster."""
    fresh = pose.fix_age is not None and pose.fix_age <= fix_timeout_s
    quality = DEAD_RECKONING
    sats = hdop = alt = sep = None
    if last_fix is not None:
        sats, hdop, alt, sep = last_fix.satellites, last_fix.hdop, last_fix.alt, last_fix.geoid_sep
        if fresh:
            quality = last_fix.quality or 1
    if height is not None:
        alt = height[0]
    if alt is not None and sep is not None:
        alt -= sep  # GGA carries MSL altitude plus the separation, as received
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
    height: tuple[float, float] | None = None,
) -> list[bytes]:
    """One epoch's sentences, in the order gpsd's cycle detector needs (see below).

    ``height`` is the smoothed ellipsoidal height and its 1-sigma (m); without it the
    last fix's height goes out as received.
    """
    fresh = pose.fix_age is not None and pose.fix_age <= fix_timeout_s
    hdop = last_fix.hdop if last_fix is not None else None
    sigma_alt = height[1] if height is not None else None
    major, minor, orient = error_ellipse(pose.cov)
    sig_e = math.sqrt(max(pose.cov[0], 0.0))
    sig_n = math.sqrt(max(pose.cov[4], 0.0))
    rms = math.hypot(sig_e, sig_n)
    sig_yaw = math.degrees(math.sqrt(max(pose.cov[8], 0.0))) if pose.calibrated else None
    utc_s %= 86400.0
    # gpsd ends its report cycle at the last sentence with a time before the time
    # changes, and reports every cycle once: RMC is that sentence, so GBS and PSRFEPE
    # (gpsd's epx/epy and eph/epv) go before it, HDT and GST after it (gpsd 3.22 mixes
    # a GST of the same cycle into the ATT report of an HDT that follows it).
    out = [
        fused_gga(pose, utc_s, last_fix, fix_timeout_s, talker, height),
        enc.gbs(utc_s, sig_n, sig_e, sigma_alt, talker=talker),
        enc.psrfepe(utc_s, hdop, rms, sigma_alt, None, sig_yaw),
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
        enc.gst(utc_s, rms, major, minor, orient, sig_n, sig_e, sigma_alt, talker=talker),
    ]
    if pose.calibrated:
        # Before calibration the heading is a guess: say nothing rather than mislead.
        out.insert(4, enc.hdt(pose.heading, talker=talker))
    return out

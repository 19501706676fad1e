"""NMEA 0183 sentence encoder (pure): values -> complete sentences as bytes.

Each function returns one sentence with ``$``, talker, fields and ``*hh`` checksum, and
no line terminator (the writer adds CRLF). Used by the simulator to fake a receiver and
by the daemon's fused NMEA output.

Positions are written as ``ddmm.mmmmmmm`` / ``dddmm.mmmmmmm`` with ``minute_decimals``
(default 7: 1e-7 minute is ~0.2 mm, so a decode round trip is exact to ~2e-9°). The
rounding is done on an integer count of minute units, so 10.9999999999° becomes
``1100.0000000`` and never ``1060.0000000``.

Missing values (``None``) become empty fields, as receivers write them. Bad input
(non-finite numbers, latitude beyond ±90°, a time that rounds to 24:00) raises
ValueError: the caller is our own code, and a wrong sentence must not go out silently.
"""

from __future__ import annotations

import math
import re

from msd700d.protocol.checksum import xor_checksum

__all__ = [
    "format_lat",
    "format_lon",
    "format_time",
    "gbs",
    "gga",
    "gst",
    "hdt",
    "psrfepe",
    "rmc",
    "sentence",
    "vtg",
    "zda",
]

_KNOTS_PER_MPS = 3600.0 / 1852.0
_KMH_PER_MPS = 3.6
_FORBIDDEN = re.compile(rb"[^\x20-\x7e]|[*$]")


# XOR of all bytes between ``$`` and ``*`` (one implementation for every codec).


def sentence(talker: str, kind: str, fields: list[str]) -> bytes:
    """``$<talker><kind>,<fields…>*hh`` as ASCII bytes."""
    if len(talker) != 2 or not talker.isalnum():
        raise ValueError(f"talker must be two letters/digits, got {talker!r}")
    return _sealed(",".join([talker + kind, *fields]).encode("ascii"))


def _sealed(body: bytes) -> bytes:
    if _FORBIDDEN.search(body) is not None:
        raise ValueError(f"field text not allowed in NMEA: {body!r}")
    return b"$%s*%02X" % (body, xor_checksum(body))


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _num(value: float | None, fmt: str, name: str) -> str:
    return "" if value is None else format(_finite(name, value), fmt)


def _angle(value: float, deg_digits: int, minute_decimals: int, limit: float, name: str) -> str:
    value = _finite(name, value)
    if abs(value) > limit:
        raise ValueError(f"{name} must be within ±{limit}°, got {value!r}")
    if not 0 <= minute_decimals <= 10:
        raise ValueError(f"minute_decimals must be 0..10, got {minute_decimals!r}")
    scale = 10**minute_decimals
    # Integer minute units: rounding can carry into the degrees, never print 60 minutes.
    units = round(abs(value) * 60 * scale)
    deg, rem = divmod(units, 60 * scale)
    whole, frac = divmod(rem, scale)
    text = f"{deg:0{deg_digits}d}{whole:02d}"
    return text + (f".{frac:0{minute_decimals}d}" if minute_decimals else "")


def format_lat(lat: float, minute_decimals: int = 7) -> tuple[str, str]:
    """(``ddmm.mmmmmmm``, ``N``/``S``) for a latitude in degrees."""
    text = _angle(lat, 2, minute_decimals, 90.0, "latitude")
    return text, "S" if lat < 0 and text.strip("0.") else "N"


def format_lon(lon: float, minute_decimals: int = 7) -> tuple[str, str]:
    """(``dddmm.mmmmmmm``, ``E``/``W``) for a longitude in degrees."""
    text = _angle(lon, 3, minute_decimals, 180.0, "longitude")
    return text, "W" if lon < 0 and text.strip("0.") else "E"


def format_time(utc_s: float, decimals: int = 2) -> str:
    """``hhmmss.ss`` for seconds since UTC midnight, in [0, 86400)."""
    utc_s = _finite("utc_s", utc_s)
    scale = 10**decimals
    # round(x, d) rounds the exact decimal value of x; x * scale could round it twice.
    units = round(round(utc_s, decimals) * scale)
    if not 0 <= units < 86400 * scale:
        raise ValueError(f"utc_s must round into [0, 86400), got {utc_s!r}")
    secs, frac = divmod(units, scale)
    hh, rest = divmod(secs, 3600)
    mm, ss = divmod(rest, 60)
    text = f"{hh:02d}{mm:02d}{ss:02d}"
    return text + (f".{frac:0{decimals}d}" if decimals else "")


def _latlon_fields(lat: float | None, lon: float | None, minute_decimals: int) -> list[str]:
    if lat is None or lon is None:
        return ["", "", "", ""]
    return [*format_lat(lat, minute_decimals), *format_lon(lon, minute_decimals)]


def _date(date: tuple[int, int, int] | None) -> tuple[int, int, int] | None:
    if date is None:
        return None
    y, m, d = date
    if not (1 <= m <= 12 and 1 <= d <= 31 and 1980 <= y <= 2179):
        raise ValueError(f"date must be (year, month, day), got {date!r}")
    return y, m, d


def _course(course_deg: float | None) -> str:
    if course_deg is None:
        return ""
    c = _finite("course_deg", course_deg) % 360.0
    text = f"{c:.2f}"
    return "0.00" if text == "360.00" else text


def gga(
    utc_s: float,
    lat: float | None,
    lon: float | None,
    quality: int,
    satellites: int | None,
    hdop: float | None,
    alt_msl: float | None,
    geoid_sep: float | None = None,
    *,
    dgps_age: float | None = None,
    dgps_station: int | None = None,
    talker: str = "GP",
    minute_decimals: int = 7,
    time_decimals: int = 2,
) -> bytes:
    """GGA: time, position, fix quality (0 none, 1 GPS, 2 DGPS, 4 RTK …), satellites,
    HDOP, altitude above mean sea level and geoid separation (ellipsoid − MSL), metres.
    ``lat``/``lon`` None writes a no-fix sentence with empty position fields."""
    if not 0 <= quality <= 9:
        raise ValueError(f"quality must be 0..9, got {quality!r}")
    fields = [
        format_time(utc_s, time_decimals),
        *_latlon_fields(lat, lon, minute_decimals),
        str(int(quality)),
        "" if satellites is None else f"{int(satellites):02d}",
        _num(hdop, ".2f", "hdop"),
        _num(alt_msl, ".3f", "alt_msl"),
        "M",
        _num(geoid_sep, ".3f", "geoid_sep"),
        "M",
        _num(dgps_age, ".1f", "dgps_age"),
        "" if dgps_station is None else f"{int(dgps_station):04d}",
    ]
    return sentence(talker, "GGA", fields)


def rmc(
    utc_s: float,
    date: tuple[int, int, int] | None,
    lat: float | None,
    lon: float | None,
    speed_mps: float | None,
    course_deg: float | None,
    *,
    valid: bool = True,
    mode: str = "A",
    talker: str = "GP",
    minute_decimals: int = 7,
    time_decimals: int = 2,
) -> bytes:
    """RMC (NMEA 2.3 layout, with the mode indicator): status ``A``/``V``, position,
    speed over ground (written in knots), course over ground (degrees true), date."""
    d = _date(date)
    speed = None if speed_mps is None else _finite("speed_mps", speed_mps) * _KNOTS_PER_MPS
    fields = [
        format_time(utc_s, time_decimals),
        "A" if valid else "V",
        *_latlon_fields(lat, lon, minute_decimals),
        _num(speed, ".3f", "speed"),
        _course(course_deg),
        "" if d is None else f"{d[2]:02d}{d[1]:02d}{d[0] % 100:02d}",
        "",
        "",
        mode,
    ]
    return sentence(talker, "RMC", fields)


def hdt(heading_deg: float, *, talker: str = "GP") -> bytes:
    """HDT: true heading, degrees clockwise from north."""
    return sentence(talker, "HDT", [_course(heading_deg), "T"])


def gst(
    utc_s: float,
    rms: float | None,
    sigma_major: float | None,
    sigma_minor: float | None,
    orientation_deg: float | None,
    sigma_lat: float | None,
    sigma_lon: float | None,
    sigma_alt: float | None,
    *,
    talker: str = "GP",
    time_decimals: int = 2,
) -> bytes:
    """GST: pseudorange residual RMS, error ellipse (semi-major, semi-minor 1-sigma
    metres, orientation degrees from north) and 1-sigma lat/lon/alt errors in metres."""
    fields = [
        format_time(utc_s, time_decimals),
        _num(rms, ".3f", "rms"),
        _num(sigma_major, ".3f", "sigma_major"),
        _num(sigma_minor, ".3f", "sigma_minor"),
        _course(orientation_deg),
        _num(sigma_lat, ".3f", "sigma_lat"),
        _num(sigma_lon, ".3f", "sigma_lon"),
        _num(sigma_alt, ".3f", "sigma_alt"),
    ]
    return sentence(talker, "GST", fields)


def gbs(
    utc_s: float,
    err_lat: float | None,
    err_lon: float | None,
    err_alt: float | None,
    *,
    talker: str = "GP",
    time_decimals: int = 2,
) -> bytes:
    """GBS (fault detection): expected 1-sigma error in latitude, longitude and altitude,
    metres, for the fix of ``utc_s``; the satellite fields are left empty."""
    fields = [
        format_time(utc_s, time_decimals),
        _num(err_lat, ".3f", "err_lat"),
        _num(err_lon, ".3f", "err_lon"),
        _num(err_alt, ".3f", "err_alt"),
        "",
        "",
        "",
        "",
    ]
    return sentence(talker, "GBS", fields)


def psrfepe(
    utc_s: float,
    hdop: float | None,
    ehpe: float | None,
    evpe: float | None,
    ehve: float | None,
    ehe_deg: float | None,
    *,
    time_decimals: int = 2,
) -> bytes:
    """SiRF's proprietary ``$PSRFEPE``: estimated horizontal and vertical position error
    (m), horizontal velocity error (m/s), heading error (degrees); status always ``A``.
    gpsd takes its ``eph``/``epv`` from it (there is no standard sentence for them)."""
    fields = [
        format_time(utc_s, time_decimals),
        "A",
        _num(hdop, ".2f", "hdop"),
        _num(ehpe, ".3f", "ehpe"),
        _num(evpe, ".3f", "evpe"),
        _num(ehve, ".3f", "ehve"),
        _num(ehe_deg, ".2f", "ehe_deg"),
    ]
    return _sealed(",".join(["PSRFEPE", *fields]).encode("ascii"))


def vtg(
    course_deg: float | None,
    speed_mps: float | None,
    *,
    mode: str = "A",
    talker: str = "GP",
) -> bytes:
    """VTG: course over ground (true; magnetic left empty), speed in knots and km/h."""
    speed = None if speed_mps is None else _finite("speed_mps", speed_mps)
    fields = [
        _course(course_deg),
        "T",
        "",
        "M",
        _num(None if speed is None else speed * _KNOTS_PER_MPS, ".3f", "speed"),
        "N",
        _num(None if speed is None else speed * _KMH_PER_MPS, ".3f", "speed"),
        "K",
        mode,
    ]
    return sentence(talker, "VTG", fields)


def zda(
    utc_s: float,
    date: tuple[int, int, int],
    *,
    talker: str = "GP",
    time_decimals: int = 2,
) -> bytes:
    """ZDA: UTC time and full date; local zone written as 00,00."""
    y, m, d = _date(date) or date
    fields = [format_time(utc_s, time_decimals), f"{d:02d}", f"{m:02d}", f"{y:04d}", "00", "00"]
    return sentence(talker, "ZDA", fields)

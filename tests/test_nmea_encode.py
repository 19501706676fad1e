"""The NMEA encoder: checksums, field layout, and exact round trips through pynmea2."""

from __future__ import annotations

import math
import re

import pynmea2
import pytest
from hypothesis import given
from hypothesis import strategies as st

from msd700d.protocol import nmea_encode as ne

_SHAPE = re.compile(rb"^\$([A-Z0-9]{2}[A-Z]{3}),([\x20-\x7e]*)\*([0-9A-F]{2})$")


def _independent_checksum(line: bytes) -> int:
    # Computed here without the module's helper: XOR of the text between $ and *.
    text = line.decode("ascii")
    body = text[1 : text.index("*")]
    value = 0
    for ch in body:
        value ^= ord(ch)
    return value


def _check_frame(line: bytes) -> None:
    m = _SHAPE.match(line)
    assert m, line
    assert int(m.group(3), 16) == _independent_checksum(line)
    assert not line.endswith((b"\r", b"\n"))


def _parse(line: bytes) -> pynmea2.NMEASentence:
    return pynmea2.parse(line.decode("ascii"), check=True)


def test_gga_known_sentence() -> None:
    # Hand-checked layout: time, lat, N/S, lon, E/W, quality, sats, hdop, alt, M, sep, M, ,
    line = ne.gga(3 * 3600 + 4 * 60 + 5.5, -6.5, 107.25, 1, 9, 0.9, 768.0, 25.0)
    text = line.decode()
    assert text.startswith(
        "$GPGGA,030405.50,0630.0000000,S,10715.0000000,E,1,09,0.90,768.000,M,25.000,M,,*"
    )
    _check_frame(line)


@pytest.mark.parametrize(
    "line",
    [
        ne.gga(0.0, 0.0, 0.0, 1, 12, 0.8, 0.0),
        ne.gga(86399.99, None, None, 0, 0, None, None, talker="GN"),
        ne.rmc(45296.0, (2024, 3, 14), 10.0, -20.0, 1.0, 359.999),
        ne.rmc(45296.0, None, None, None, None, None, valid=False, mode="N"),
        ne.hdt(123.456),
        ne.gst(45296.0, 1.1, 2.0, 1.5, 30.0, 1.6, 1.9, 3.0),
        ne.vtg(270.5, 2.0),
        ne.zda(45296.25, (2024, 12, 31)),
    ],
)
def test_every_sentence_has_a_correct_checksum(line: bytes) -> None:
    _check_frame(line)
    _parse(line)  # pynmea2 with check=True accepts it


@given(
    lat=st.floats(-89.999, 89.999, allow_nan=False),
    lon=st.floats(-179.999, 179.999, allow_nan=False),
    utc=st.floats(0.0, 86399.99, allow_nan=False),
)
def test_gga_round_trip_is_exact(lat: float, lon: float, utc: float) -> None:
    msg = _parse(ne.gga(utc, lat, lon, 1, 8, 1.0, 700.0))
    assert abs(msg.latitude - lat) < 1e-7
    assert abs(msg.longitude - lon) < 1e-7
    t = msg.timestamp
    secs = t.hour * 3600 + t.minute * 60 + t.second + t.microsecond / 1e6
    assert abs(secs - round(utc, 2)) < 1e-6


@given(
    lat=st.floats(-89.999, 89.999, allow_nan=False),
    lon=st.floats(-179.999, 179.999, allow_nan=False),
)
def test_rmc_round_trip_is_exact(lat: float, lon: float) -> None:
    msg = _parse(ne.rmc(3600.0, (2023, 7, 9), lat, lon, 0.5, 12.0))
    assert abs(msg.latitude - lat) < 1e-7
    assert abs(msg.longitude - lon) < 1e-7
    assert msg.datestamp.isoformat() == "2023-07-09"
    assert msg.status == "A"
    assert abs(float(msg.spd_over_grnd) * 1852 / 3600 - 0.5) < 1e-3


def test_hemispheres() -> None:
    msg = _parse(ne.gga(10.0, -6.8915, -107.6107, 1, 8, 1.0, 0.0))
    assert (msg.lat_dir, msg.lon_dir) == ("S", "W")
    assert msg.latitude == pytest.approx(-6.8915, abs=1e-9)
    assert msg.longitude == pytest.approx(-107.6107, abs=1e-9)
    msg = _parse(ne.gga(10.0, 6.8915, 107.6107, 1, 8, 1.0, 0.0))
    assert (msg.lat_dir, msg.lon_dir) == ("N", "E")


def test_minutes_never_round_to_sixty() -> None:
    lat, ns = ne.format_lat(10.99999999, minute_decimals=4)
    assert (lat, ns) == ("1100.0000", "N")
    lat, _ = ne.format_lat(10.9999999999)
    assert lat == "1100.0000000"
    lon, ew = ne.format_lon(-107.99999999, minute_decimals=4)
    assert (lon, ew) == ("10800.0000", "W")
    # Just below the carry: still 59.999… minutes of the lower degree.
    lat, _ = ne.format_lat(10.999999)
    assert lat.startswith("1059.99994")


def test_tiny_negative_prints_no_southern_zero() -> None:
    assert ne.format_lat(-1e-12) == ("0000.0000000", "N")


def test_time_formatting_and_limits() -> None:
    assert ne.format_time(0.0) == "000000.00"
    assert ne.format_time(86399.994) == "235959.99"
    assert ne.format_time(3723.456, decimals=3) == "010203.456"
    with pytest.raises(ValueError):
        ne.format_time(86399.996)  # would print 24:00:00
    with pytest.raises(ValueError):
        ne.format_time(-1.0)


def test_bad_values_raise() -> None:
    with pytest.raises(ValueError):
        ne.gga(0.0, 91.0, 0.0, 1, 8, 1.0, 0.0)
    with pytest.raises(ValueError):
        ne.gga(0.0, 0.0, math.nan, 1, 8, 1.0, 0.0)
    with pytest.raises(ValueError):
        ne.hdt(math.inf)
    with pytest.raises(ValueError):
        ne.sentence("GP", "TXT", ["a*b"])


def test_gst_vtg_zda_hdt_fields() -> None:
    g = _parse(ne.gst(100.0, 0.5, 2.0, 1.0, 45.0, 1.25, 1.75, 3.5))
    assert (float(g.std_dev_latitude), float(g.std_dev_longitude)) == (1.25, 1.75)
    assert float(g.std_dev_altitude) == 3.5
    v = _parse(ne.vtg(90.0, 1.0))
    assert float(v.true_track) == 90.0
    assert float(v.spd_over_grnd_kmph) == pytest.approx(3.6)
    z = _parse(ne.zda(100.0, (2024, 2, 29)))
    assert (int(z.year), int(z.month), int(z.day)) == (2024, 2, 29)
    h = _parse(ne.hdt(359.999))
    assert float(h.heading) == 0.0  # 360.00 wraps to 0.00
    assert float(_parse(ne.hdt(-90.0)).heading) == 270.0

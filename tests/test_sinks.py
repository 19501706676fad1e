"""Pose output: decimation, fan-out over real UDP sockets, fused NMEA content; logging."""

import dataclasses
import datetime
import io
import json
import math
import socket

import pytest

from msd700d import config
from msd700d.messages import GpsFix, Pose
from msd700d.protocol.nmea_fused import error_ellipse, fused_sentences
from msd700d.protocol.pose_json import decode_pose, encode_pose
from msd700d.service import logs
from msd700d.sinks.udp_serial import PoseOutput


def _pose(t, x=1.0, y=2.0, yaw=0.3, fix_age=0.2):
    return Pose(
        t,
        -6.89,
        107.61,
        x,
        y,
        yaw,
        (90 - math.degrees(yaw)) % 360,
        (4.0, 0.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0, 0.01),
        True,
        fix_age,
    )


@pytest.fixture
def receivers():
    socks = []
    for _ in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(2.0)
        socks.append(s)
    yield socks
    for s in socks:
        s.close()


def _addr(s):
    return f"127.0.0.1:{s.getsockname()[1]}"


def test_every_pose_to_every_destination(receivers):
    cfg = config.from_dict({"output": {"udp": [_addr(s) for s in receivers]}})
    out = PoseOutput(cfg)
    for i in range(5):
        out.publish(_pose(100.0 + 0.02 * i), None)
    for s in receivers:
        got = [decode_pose(s.recv(4096)) for _ in range(5)]
        assert [g["t"] for g in got] == pytest.approx([100.0 + 0.02 * i for i in range(5)])
    assert out.stats()["udp"]["sent"] == 10
    out.close()


def test_decimated_to_the_configured_rate(receivers):
    cfg = config.from_dict({"output": {"udp": [_addr(receivers[0])], "rate_hz": 10.0}})
    out = PoseOutput(cfg)
    for i in range(100):  # 2 s at 50 Hz
        out.publish(_pose(100.0 + 0.02 * i), None)
    assert out.stats()["udp"]["sent"] == 20
    out.close()


def test_unreachable_destination_never_raises():
    cfg = config.from_dict({"output": {"udp": ["127.0.0.1:9"]}})  # nobody listens
    out = PoseOutput(cfg)
    for i in range(20):
        out.publish(_pose(100.0 + i), None)
    s = out.stats()["udp"]
    assert sum(s.values()) == 20
    out.close()


def test_fused_nmea_parses_and_says_dead_reckoning_when_stale():
    pynmea2 = pytest.importorskip("pynmea2")
    fix = GpsFix(
        t=99.0,
        lat=-6.89,
        lon=107.61,
        alt=768.0,
        quality=2,
        satellites=9,
        hdop=0.9,
        utc=3600.0,
        date=(2026, 12, 13),
        geoid_sep=25.0,
    )
    fresh = fused_sentences(_pose(100.0), 3601.0, (2026, 12, 13), 0.5, 70.0, fix, 3.0)
    kinds = [x[1:6] for x in fresh]
    assert kinds == [b"GPGGA", b"GPGBS", b"PSRFE", b"GPRMC", b"GPHDT", b"GPGST"]
    gga, gbs, epe, rmc, hdt, gst = (pynmea2.parse(s.decode(), check=True) for s in fresh)
    assert gga.gps_qual == 2 and gga.num_sats == "09"
    assert float(gga.altitude) == pytest.approx(743.0) and float(gga.geo_sep) == 25.0
    assert gga.latitude == pytest.approx(-6.89, abs=1e-7)
    assert rmc.datestamp.isoformat() == "2026-12-13" and rmc.status == "A"
    assert float(hdt.heading) == pytest.approx((90 - math.degrees(0.3)) % 360, abs=0.01)
    assert float(gst.std_dev_longitude) == pytest.approx(2.0, abs=1e-3)  # σ east
    assert float(gst.std_dev_latitude) == pytest.approx(1.0, abs=1e-3)  # σ north
    # gpsd's epy/epx (GBS) and eph (PSRFEPE): the same covariance.
    assert (float(gbs.data[1]), float(gbs.data[2])) == pytest.approx((1.0, 2.0), abs=1e-3)
    assert float(epe.data[4]) == pytest.approx(math.sqrt(5.0), abs=1e-3)
    stale = fused_sentences(_pose(100.0, fix_age=10.0), 3601.0, (2026, 12, 13), 0.5, 70.0, fix, 3.0)
    assert pynmea2.parse(stale[0].decode()).gps_qual == 6
    uncal = dataclasses.replace(_pose(100.0), calibrated=False)
    kinds = [x[3:6] for x in fused_sentences(uncal, 3601.0, None, 0.0, None, fix, 3.0)]
    assert kinds == [b"GGA", b"GBS", b"RFE", b"RMC", b"GST"]  # no HDT: heading a guess


def test_rmc_speed_and_course_come_from_odometry():
    pynmea2 = pytest.importorskip("pynmea2")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    cfg = config.from_dict({"output": {"nmea_udp": [_addr(s)], "nmea_rate_hz": 1.0}})
    out = PoseOutput(cfg)
    out.publish(_pose(100.0, yaw=0.0), None, speed=-0.8)  # reversing while facing east
    rmc = pynmea2.parse(s.recv(4096).decode().split("\r\n")[3])
    assert float(rmc.spd_over_grnd) == pytest.approx(0.8 * 3600 / 1852, abs=1e-3)
    assert float(rmc.true_course) == pytest.approx(270.0)
    out.close()
    s.close()


def test_error_ellipse():
    major, minor, bearing = error_ellipse((4.0, 0, 0, 0, 1.0, 0, 0, 0, 0))
    assert (major, minor, bearing) == pytest.approx((2.0, 1.0, 90.0))  # long axis east
    major, minor, bearing = error_ellipse((2.5, 1.5, 0, 1.5, 2.5, 0, 0, 0, 0))
    assert (major, minor, bearing) == pytest.approx((2.0, 1.0, 45.0))  # along NE


def test_pose_json_roundtrip_and_key_order():
    data = encode_pose(_pose(123.456789))
    obj = json.loads(data)
    assert list(obj) == [
        "t",
        "lat",
        "lon",
        "x",
        "y",
        "yaw",
        "heading",
        "cov",
        "calibrated",
        "fix_age",
    ]
    assert obj["t"] == 123.456789 and len(obj["cov"]) == 9
    nofix = encode_pose(_pose(1.0, fix_age=None))
    assert json.loads(nofix)["fix_age"] is None


def test_logs_json_when_not_a_tty(monkeypatch):
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    buf = io.StringIO()
    logs.configure("info", "auto", stream=buf)
    logs.get("t").info("hello", port="gps")
    logs.get("t").debug("hidden")
    lines = buf.getvalue().splitlines()
    assert len(lines) == 1
    rec = json.loads(lines[0])
    assert rec["event"] == "hello" and rec["port"] == "gps" and rec["level"] == "info"


def test_logs_syslog_priority_under_journald(monkeypatch):
    monkeypatch.setenv("JOURNAL_STREAM", "8:1234")
    buf = io.StringIO()
    logs.configure("info", "json", stream=buf)
    logs.get("t").warning("careful")
    line = buf.getvalue().strip()
    assert line.startswith("<4>{") and json.loads(line[3:])["event"] == "careful"


def test_nmea_is_always_dated_and_keeps_a_steady_track(monkeypatch):
    from msd700d.sinks import udp_serial

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    cfg = config.from_dict({"output": {"nmea_udp": [_addr(s)], "nmea_rate_hz": 10.0}})
    out = PoseOutput(cfg)
    now = datetime.datetime(2026, 12, 18, 1, 0, 1, tzinfo=datetime.UTC)
    monkeypatch.setattr(udp_serial, "_now", lambda: now)
    undated = GpsFix(t=99.9, lat=-6.89, lon=107.61, alt=700.0, utc=3600.0)
    out.publish(_pose(100.0), undated, speed=0.0)  # the epoch's RMC (the date) is due
    rmc = s.recv(4096).split(b"\r\n")[3].split(b",")
    assert rmc[9] == b"181226"  # the system's day, nearest the fix's time
    dated = dataclasses.replace(undated, t=100.1, date=(2026, 12, 13))
    out.publish(_pose(100.2), dated, speed=0.0)  # standing still, calibrated
    rmc = s.recv(4096).split(b"\r\n")[3].split(b",")
    assert rmc[9] == b"131226" and float(rmc[8]) == pytest.approx(72.81, abs=0.01)
    out.close()
    s.close()

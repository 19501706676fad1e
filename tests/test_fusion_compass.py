"""The optional compass (CMPS12 over rosserial) fused as a heading measurement."""

import math

import pytest
from conftest import LAT0, LON0, make_fix
from conftest import make_cfg as _cfg

from msd700d.fusion.estimator import Estimator, yaw_to_heading
from msd700d.messages import Command, Frame, Heading, WheelSpeeds
from msd700d.pipeline import Pipeline
from msd700d.protocol import nmea_encode as ne


def _fix(t):
    return make_fix(t)


def _stand(est, seconds, compass_deg=None, sigma=5.0, t0=0.0):
    """Stand still at the datum: odometry at 50 Hz, a fix a second, a compass at 2 Hz."""
    n = int(seconds * 50)
    for i in range(1, n + 1):
        t = t0 + i / 50
        est.handle(WheelSpeeds(t=t, v_left=0.0, v_right=0.0, dt=0.02))
        if i % 50 == 0:
            est.handle(_fix(t))
        if compass_deg is not None and i % 25 == 0:
            est.handle(Heading(t=t, heading_deg=compass_deg, sigma_deg=sigma))
    return t0 + n / 50


def _heading_err(est, deg):
    return abs(math.remainder(yaw_to_heading(est.ekf.yaw) - deg, 360.0))


def test_compass_gives_the_heading_standing_still():
    est = Estimator(_cfg())
    est.handle(_fix(0.0))
    _stand(est, 20.0, compass_deg=237.0)
    assert est.stats["compass_used"] == 40
    assert _heading_err(est, 237.0) < 2.0
    # Known to about one compass sigma (the loose pre-calibration noise set lets the
    # heading wander between compass samples); without the compass it is unknown.
    assert math.degrees(math.sqrt(est.ekf.P[2, 2])) < 5.0


def test_a_compass_far_from_a_known_heading_is_counted_and_not_fused():
    est = Estimator(_cfg())
    est.handle(_fix(0.0))
    t = _stand(est, 2.0)
    est.handle(Command(t, {"cmd": "set_heading", "deg": 90.0, "sigma_deg": 1.0}))
    _stand(est, 5.0, compass_deg=200.0, t0=t)  # a magnetometer off by 110°
    assert est.stats["compass_rejected"] == 10 and est.stats["compass_used"] == 0
    assert _heading_err(est, 90.0) < 0.5


def test_compass_before_the_first_fix_and_non_finite_are_counted():
    est = Estimator(_cfg())
    est.handle(Heading(t=0.0, heading_deg=10.0, sigma_deg=5.0))
    assert est.stats["compass_before_first_fix"] == 1
    est.handle(_fix(0.1))
    est.handle(Heading(t=0.2, heading_deg=math.nan, sigma_deg=5.0))
    assert est.stats["compass_rejected:not_finite"] == 1


def test_a_late_fix_rewinding_past_the_compass_keeps_its_effect():
    # Fixes 0.5 s late are fused 0.5 s in the past: the compass events after that time
    # must be applied again on top, not lost.
    est = Estimator(_cfg(gps={"delay_s": 0.5}))
    est.handle(_fix(0.0))
    _stand(est, 20.0, compass_deg=123.0)
    assert est.stats["fixes_used"] >= 19 and est.stats["compass_used"] == 40
    assert _heading_err(est, 123.0) < 2.0


def _hardware_state_frame(heading_deg):
    import struct

    payload = b"".join(struct.pack("<f", 0.0) for _ in range(8)) + struct.pack("<ii", 0, 0)
    payload += struct.pack("<3f", heading_deg, 1.0, 0.0) + struct.pack("<9f", *([0.0] * 9))
    n, topic = len(payload), 125
    head = bytes([0xFF, 0xFE, n % 256, n // 256, 255 - ((n % 256 + n // 256) % 256)])
    body = bytes([topic % 256, topic // 256]) + payload
    return head + body + bytes([255 - (sum(body) % 256)])


@pytest.mark.parametrize("enabled", [False, True])
def test_rosserial_compass_through_the_pipeline(enabled):
    cfg = _cfg(
        odometry={"protocol": "rosserial", "compass_enabled": enabled, "compass_offset_deg": 1.5}
    )
    pipe = Pipeline(cfg)
    gga = ne.gga(43200.0, LAT0, LON0, 1, 9, 1.0, 700.0, 0.0)
    pipe.feed(Frame(0.0, "gps", gga.rstrip(b"\r\n")))
    for i in range(1, 200):  # 10 s at 20 Hz; the bearing 300° + 1.5° offset
        pipe.feed(Frame(i * 0.05, "odo", _hardware_state_frame(300.0)))
    stats = pipe.estimator.stats
    if enabled:
        assert stats["compass_used"] >= 15
        assert _heading_err(pipe.estimator, 301.5) < 3.0
    else:
        assert stats["compass_used"] == 0

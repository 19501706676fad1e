"""The estimator's public behaviour: first fix, datum, mode 0, commands, conventions."""

import math

import pytest

from msd700d import config
from msd700d.fusion.estimator import Estimator, heading_to_yaw, yaw_to_heading
from msd700d.messages import Command, GpsFix, WheelSpeeds

LAT, LON = -6.8915, 107.6107


def _fix(t, dlat=0.0, dlon=0.0):
    return GpsFix(
        t=t,
        lat=LAT + dlat,
        lon=LON + dlon,
        alt=768.0,
        quality=1,
        satellites=10,
        hdop=0.8,
        utc=3600.0 + t,
    )


def test_conventions():
    assert heading_to_yaw(0.0) == pytest.approx(math.pi / 2)  # north
    assert heading_to_yaw(90.0) == pytest.approx(0.0)  # east
    assert heading_to_yaw(270.0) == pytest.approx(math.pi)  # west → +π, not −π
    assert yaw_to_heading(-math.pi / 2) == pytest.approx(180.0)
    for h in (0.0, 45.0, 179.9, 359.9):
        assert yaw_to_heading(heading_to_yaw(h)) == pytest.approx(h)


def test_no_pose_before_the_first_fix_then_datum_from_it():
    est = Estimator(config.Config())
    assert est.handle(WheelSpeeds(1.0, 0.5, 0.5, None)) is None
    assert est.handle(WheelSpeeds(1.02, 0.5, 0.5, 0.02)) is None
    est.handle(_fix(1.03))
    pose = est.handle(WheelSpeeds(1.04, 0.0, 0.0, 0.02))
    assert pose is not None and abs(pose.x) < 1e-6 and abs(pose.y) < 1e-6
    assert pose.lat == pytest.approx(LAT, abs=1e-9) and pose.fix_age == pytest.approx(0.01)
    assert est.stats["odometry_before_first_fix"] == 2
    assert not pose.calibrated


def test_configured_datum_and_mode_0_dead_reckoning():
    cfg = config.from_dict({"datum": {"lat": LAT, "lon": LON, "alt": 768.0}})
    est = Estimator(cfg)
    est.handle(_fix(0.0, dlat=0.0001))  # ~11 m north of the datum
    est.on_command(Command(0.0, {"cmd": "set_heading", "deg": 90.0}))  # facing east
    pose = None
    for i in range(100):  # 2 s at 0.5 m/s, no fixes: predict only
        pose = est.handle(WheelSpeeds(0.02 * (i + 1), 0.5, 0.5, 0.02))
    assert pose.y == pytest.approx(11.06, abs=0.05)
    assert pose.x == pytest.approx(1.0, abs=1e-6)
    assert pose.heading == pytest.approx(90.0) and pose.calibrated
    assert pose.fix_age == pytest.approx(2.0)
    assert 0 < pose.cov[0] < 10 and math.isfinite(pose.cov[8])


def test_gap_is_not_integrated():
    est = Estimator(config.Config())
    est.handle(_fix(0.0))
    p1 = est.handle(WheelSpeeds(0.1, 1.0, 1.0, None))
    assert (p1.x, p1.y) == (0.0, 0.0)
    assert est.stats["odometry_gaps"] == 1


def test_commands_and_reset():
    est = Estimator(config.Config())
    reply = est.on_command(Command(0.0, {"cmd": "set_heading", "deg": 10.0}))
    assert reply["ok"] is False and "no fix yet" in reply["error"]
    assert est.on_command(Command(0.0, {"cmd": "calibrate", "step": "move"}))["ok"] is False
    est.handle(_fix(0.0))
    assert est.on_command(Command(0.0, {"cmd": "calibrate", "step": "a"}))["ok"] is True
    assert est.on_command(Command(0.0, {"cmd": "set_heading", "deg": 10.0}))["ok"] is True
    assert est.calibrated
    assert est.on_command(Command(1.0, {"cmd": "reset"}))["ok"] is True
    assert not est.calibrated and not est.initialised
    assert est.handle(WheelSpeeds(1.1, 0.0, 0.0, 0.02)) is None


def test_csv_lines_sharing_a_receive_stamp_are_both_posed_without_motion():
    """The csv decoder gives the second of two lines read in one chunk dt = 0: a pose, no
    motion, no exception, nothing non-finite."""
    from msd700d.messages import Frame
    from msd700d.pipeline import Pipeline

    pipe = Pipeline(config.from_dict({"odometry": {"protocol": "csv"}}))
    pipe.estimator.handle(_fix(0.5))
    poses = []
    for t in (1.0, 1.02, 1.02, 1.04):
        poses += pipe.feed(Frame(t, "odo", b"0.5,0.5"))
    assert len(poses) == 4
    assert pipe.estimator.stats["odometry_zero_dt"] == 1
    assert poses[1].x == poses[2].x and poses[1].y == poses[2].y  # no time, no motion
    assert all(math.isfinite(v) for p in poses for v in (p.x, p.y, p.yaw, *p.cov))

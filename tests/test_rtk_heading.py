"""RTK fixes and the heading: centimetre fixes correct it while the course is fused,
never while the robot stands, and RTK fixes bring the RTK noise set."""

import math

import numpy as np
import pytest
from conftest import make_cfg, make_fix

from msd700d.fusion.estimator import Estimator
from msd700d.fusion.history import Event
from msd700d.fusion.rtk_heading import fix_corrects_heading, scales_learnt, standing
from msd700d.messages import GpsEpoch, WheelSpeeds


def _rtk(t, x, y, sigma=0.015, quality=4):
    return make_fix(t, x, y, quality=quality, hdop=0.6, sigma_lat=sigma, sigma_lon=sigma)


def test_the_rule_for_each_regime():
    small, limit = 1e-4, 3e-2
    assert fix_corrects_heading(1, False, small, limit, False, True) is False  # default
    assert fix_corrects_heading(1, True, small, limit, True, True) is True
    assert fix_corrects_heading(4, False, small, limit, False, True) is True
    assert fix_corrects_heading(4, True, small, limit, True, True) is False  # standing
    assert fix_corrects_heading(5, True, small, limit, True, True) is False
    assert fix_corrects_heading(4, False, 2 * limit, limit, False, True) is False  # unknown
    assert fix_corrects_heading(4, False, small, limit, False, False) is False  # k unknown
    assert fix_corrects_heading(5, False, small, limit, False, True) is False  # float
    assert standing(Event(0.0, "odo", (0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 0.0), None))
    assert not standing(Event(0.0, "odo", (0.0, 1.0, 0.02, -0.1, 0.1, 1.0, 0.0), None))
    assert not standing(None)
    assert scales_learnt([0.0] * 64) and not scales_learnt([0.25**2] * 64)


def test_fixes_at_rest_do_not_make_the_heading_known():
    """Standing with the antenna 0.3 m ahead, the fixes only see the antenna: the EKF
    read its lever arm's guessed direction as knowledge, the heading's sigma shrank
    from 100° to ~15° in a second while the heading was anything."""
    est = Estimator(make_cfg(robot={"gps_offset_m": 0.3}, gps={"delay_s": 0.05}))
    rng = np.random.default_rng(1)
    est.handle(_rtk(0.0, 0.0, 0.0))
    t = 0.0
    for i in range(1, 15 * 50 + 1):
        t = i / 50.0
        if i % 10 == 0:
            e, n = rng.normal(0.0, 0.015, 2)
            est.handle(_rtk(t, float(e), float(n)))
        est.handle(WheelSpeeds(t, 0.0, 0.0, 0.02))
    assert est.stats["fixes_used"] > 70
    assert math.degrees(math.sqrt(est.ekf.cov3()[8])) > 60.0


def _drive(
    limit_deg: float, course_bias_deg: float, w: float = 0.0, quality: int = 4, seconds: int = 40
) -> Estimator:
    """``seconds`` at 0.7 m/s turning at ``w`` rad/s from east, the antenna 0.3 m ahead: fixes
    exactly on the antenna's track and a course at 5 Hz ``course_bias_deg`` off the
    antenna's true velocity; the heading starts known to 1°."""
    cfg = make_cfg(
        robot={"gps_offset_m": 0.3},
        # The yaw-rate scale known (an earlier run's): RTK fixes may correct the heading.
        filter={
            "initial_heading_deg": 90.0,
            "initial_heading_sigma_deg": 1.0,
            "yaw_rate_scale_sigma": 0.02,
        },
        gps={"delay_s": 0.05},
        heading_aiding={"rtk_fix_heading_max_sigma_deg": limit_deg},
    )
    est = Estimator(cfg)
    rng = np.random.default_rng(7)
    rate, speed, delay, l1, l2 = 50.0, 0.7, 0.05, 0.3, 0.325

    def antenna(t):
        yaw = w * t
        x, y = (
            (speed * t, 0.0)
            if w == 0
            else (speed / w * math.sin(yaw), speed / w * (1 - math.cos(yaw)))
        )
        return x + l1 * math.cos(yaw), y + l1 * math.sin(yaw), yaw

    x, y, _ = antenna(0.0)
    est.handle(_rtk(0.0, x, y, quality=quality))
    est._mark_calibrated()  # the heading known: the after (here: rtk) noise set
    pending = [(0.2 * j, 0.2 * j + delay) for j in range(1, 5 * seconds)]
    for i in range(1, seconds * 50 + 1):
        t = i / rate
        while pending and pending[0][1] <= t:
            epoch, arrival = pending.pop(0)
            x, y, yaw = antenna(epoch)
            fix = _rtk(arrival, x, y, quality=quality)
            est.handle(fix)
            course = 90.0 - math.degrees(yaw + math.atan2(w * l1, speed)) + course_bias_deg
            est.handle(
                GpsEpoch(
                    arrival, None, None, fix.lat, fix.lon, 0.0, quality, 20, 0.6, speed, course
                )
            )
        half = 0.5 * w * l2
        nl, nr = rng.normal(0.0, 0.01, 2)
        vl, vr = speed - half + nl, speed + half + nr
        est.handle(WheelSpeeds(t, float(vl), float(vr), 1.0 / rate))
    return est


def test_rtk_fixes_correct_a_heading_the_course_gets_wrong():
    """A course 1.5° off for good (a receiver's velocity bias): with the fixes' Schmidt
    update the heading follows it; fixes on the true line pull it back."""
    schmidt = _drive(0.0, 1.5)
    rtk = _drive(10.0, 1.5)
    assert schmidt.stats["course_used"] > 150 and rtk.stats["course_used"] > 150
    assert schmidt.ekf.noise is schmidt._noise_rtk
    off = [abs(math.degrees(e.ekf.yaw)) for e in (schmidt, rtk)]
    assert off[0] > 1.0
    assert off[1] < 0.5 * off[0]
    assert rtk.ekf.y == pytest.approx(0.0, abs=0.02)


def test_the_course_of_a_steady_rtk_turn_is_used():
    """At 0.25 rad/s the antenna's sideways angle is 6°: an RTK course is used up to
    rtk_max_yaw_rate_rad_s, the angle taken out at the learnt yaw-rate scale; the heading
    stays on the truth. A consumer course is used up to turn_max_yaw_rate_rad_s (0.3),
    not on a 0.4 rad/s turn."""
    rtk = _drive(10.0, 0.0, w=0.25)
    consumer = _drive(10.0, 0.0, w=0.25, quality=1)
    assert consumer.stats["course_used"] > 150
    consumer = _drive(10.0, 0.0, w=0.4, quality=1)
    assert consumer.stats["course_used"] == 0
    assert rtk.stats["course_used"] > 150 and rtk.stats["course_rejected"] == 0
    err = math.remainder(rtk.ekf.yaw - 0.25 * 40.0, 2 * math.pi)
    assert abs(math.degrees(err)) < 0.5
    assert rtk.ekf.noise is rtk._noise_rtk and consumer.ekf.noise is consumer._noise_after


@pytest.mark.parametrize(("quality", "sigma_mps"), [(4, 0.05), (5, 0.03)])
def test_a_float_spells_course_has_its_own_sigma_and_the_rtk_noise_set(quality, sigma_mps):
    """In a float spell the course alone holds the heading (the fixes wander by
    decimetres): it is believed to ``rtk_float_course_sigma_mps`` (0.03 m/s) rather than
    ``rtk_speed_sigma_mps`` (0.05), and the dead reckoning keeps the RTK noise set; on
    the rtk preset either alone made things worse, both together took the heading
    0.537° → 0.521° (seeds 8000-8111, docs/accuracy.md)."""
    est = _drive(10.0, 0.0, quality=quality, seconds=10)
    assert est.ekf.noise is est._noise_rtk
    courses = [e for e in est.history.events_after(-1.0) if e.kind == "crs"]
    assert courses
    expected = math.atan2(sigma_mps, 0.7) ** 2
    for e in courses:
        assert e.data[1] == pytest.approx(expected, rel=0.05)

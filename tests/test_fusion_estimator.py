"""The estimator's behaviour beyond the document: fix gating, R from the receiver,
innovation gating with recovery, late fixes fused at their epoch, heading from the GPS
course, the rewind history, and a real capture standing still."""

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import make_cfg as _cfg
from conftest import make_fix as _fix

from msd700d import config
from msd700d.fusion.estimator import Estimator, heading_to_yaw
from msd700d.fusion.history import History
from msd700d.messages import Command, GpsEpoch, GpsFix, WheelSpeeds

DATA = Path(__file__).resolve().parent / "data"


def _epoch(fix, speed=None, course=None, sigma=None):
    return GpsEpoch(
        t=fix.t,
        utc=None,
        date=None,
        lat=fix.lat,
        lon=fix.lon,
        alt=0.0,
        quality=fix.quality,
        satellites=fix.satellites,
        hdop=fix.hdop,
        speed_mps=speed,
        course_deg=course,
        sigma_lat=sigma,
        sigma_lon=sigma,
        status="A",
    )


def _started(est, t=0.0):
    est.handle(_fix(t, 0.0, 0.0))
    est.handle(WheelSpeeds(t + 0.01, 0.0, 0.0, None))
    return est


def test_fix_gating_counts_every_reason_and_uses_none_of_them():
    est = _started(Estimator(_cfg()))
    bad = [
        _fix(1.0, 50, 0, quality=0),
        _fix(2.0, 50, 0, quality=6),
        _fix(3.0, 50, 0, satellites=3),
        _fix(4.0, 50, 0, hdop=9.0),
    ]
    for f in bad:
        est.handle(f)
    c = est.stats
    assert c["fixes_rejected"] == 4
    for reason in ("no_fix", "estimated", "few_satellites", "high_hdop"):
        assert c[f"fixes_rejected:{reason}"] == 1
    assert abs(est.ekf.x) < 1e-9 and est.last_fix_t == 0.0
    # Dead-reckoned fixes are accepted when configured.
    est2 = _started(Estimator(_cfg(gps={"accept_estimated": True})))
    est2.handle(_fix(1.0, 1.0, 0, quality=6))
    assert est2.stats["fixes_used"] == 2


def test_fix_sigma_prefers_gst_then_hdop_then_config_with_a_floor():
    est = Estimator(_cfg(gps={"uere_m": 2.0, "sigma_floor_m": 0.5}))
    assert est.fix_sigma(_fix(0, 0, 0, sigma_lat=1.0, sigma_lon=1.0)) == (1.0, "gst")
    assert est.fix_sigma(_fix(0, 0, 0, hdop=1.5)) == (3.0, "hdop")
    assert est.fix_sigma(_fix(0, 0, 0, hdop=None)) == (est.gps_sigma, "config")
    assert est.fix_sigma(_fix(0, 0, 0, sigma_lat=0.01, sigma_lon=0.01)) == (0.5, "gst")
    # GST arrives with the epoch's close: the next fix takes it while it is fresh.
    f = _fix(10.0, 0, 0)
    est.handle(f)
    est.handle(_epoch(f, sigma=0.8))
    assert est.fix_sigma(_fix(11.0, 0, 0)) == (0.8, "gst")
    assert est.fix_sigma(_fix(30.0, 0, 0)) == (2.0, "hdop")  # too old


def _drive(est, t0, t1, v=0.0, w=0.0, rate=50.0, l2=0.325):
    """Odometry samples from t0 to t1 at speed v, yaw rate w."""
    dv = 0.5 * w * l2
    poses = []
    n = round((t1 - t0) * rate)
    for i in range(1, n + 1):
        p = est.handle(WheelSpeeds(t0 + i / rate, v - dv, v + dv, 1.0 / rate))
        poses.append(p)
    return poses


def test_a_multipath_jump_is_rejected_and_a_lasting_one_resets_to_gps():
    est = _started(Estimator(_cfg(gps={"reject_limit": 5, "reject_timeout_s": 100.0})))
    for k in range(1, 20):
        _drive(est, k - 1.0 + 0.01, k)
        est.handle(_fix(k + 0.15, 0.0, 0.0))
    x0, y0 = est.ekf.x, est.ekf.y
    est.handle(_fix(20.15, 25.0, 0.0))
    assert est.stats["fixes_rejected:innovation"] == 1
    assert math.hypot(est.ekf.x - x0, est.ekf.y - y0) < 1e-6
    # The receiver really is elsewhere now (or the filter was wrong): after 5 rejections
    # in a row the position follows GPS again.
    for k in range(21, 26):
        _drive(est, k - 1.0 + 0.01, k)
        est.handle(_fix(k + 0.15, 25.0, 0.0))
    assert est.stats["position_resets"] == 1
    assert est.ekf.x == pytest.approx(25.0, abs=1e-6)
    est.handle(_fix(26.15, 25.0, 0.0))
    assert est.stats["fixes_rejected:innovation"] == 5


def test_reject_timeout_resets_even_at_a_low_fix_rate():
    est = _started(Estimator(_cfg(gps={"reject_limit": 100, "reject_timeout_s": 6.0})))
    for k in range(1, 10):
        est.handle(_fix(float(k), 0.0, 0.0))
    for k in range(10, 20, 2):
        est.handle(_fix(float(k), 40.0, 0.0))
    assert est.stats["position_resets"] == 1


def _straight_run(delay_cfg, delay_true=0.35, speed=1.0, yaw=0.3):
    """Drive straight at ``speed`` with perfect but late fixes; return along-track errors."""
    est = Estimator(
        _cfg(
            gps={"delay_s": delay_cfg, "bias_fraction": 0.0, "sigma_floor_m": 0.05},
            heading_aiding={"enabled": False},
            filter={"yaw_rate_scale_sigma": 0.0, "speed_scale_sigma": 0.0},
        )
    )
    est.handle(_fix(0.0, 0.0, 0.0, hdop=0.1))
    est.handle(WheelSpeeds(0.0, 0.0, 0.0, None))
    est.handle(Command(0.0, {"cmd": "set_heading", "deg": 90 - math.degrees(yaw)}))
    errs = []
    rate = 50
    next_epoch = 1.0
    for i in range(1, 40 * rate):
        t = i / rate
        p = est.handle(WheelSpeeds(t, speed, speed, 1.0 / rate))
        errs.append((p.x - speed * t * math.cos(yaw)) * math.cos(yaw))
        errs[-1] += (p.y - speed * t * math.sin(yaw)) * math.sin(yaw)
        if t + 1e-9 >= next_epoch + delay_true:
            d = speed * next_epoch
            est.handle(_fix(t, d * math.cos(yaw), d * math.sin(yaw), hdop=0.1))
            next_epoch += 1.0
    return np.array(errs[-10 * rate :]), est


def test_late_fixes_fused_at_their_epoch_do_not_bias_the_track():
    errs_comp, est = _straight_run(0.35)
    errs_none, _ = _straight_run(0.0)
    assert abs(errs_comp.mean()) < 0.03, errs_comp.mean()
    assert errs_none.mean() < -0.15  # fused as if current, the fix drags the estimate back
    assert est.stats["fixes_late"] == 0


def test_history_insert_equals_applying_in_time_order():
    """Fusing a late fix by rewinding gives the state of fusing it on time."""
    cfg = _cfg(heading_aiding={"enabled": False}, gps={"delay_s": 0.0})

    def feed(est, late):
        est.handle(_fix(0.0, 0.0, 0.0))
        est.handle(WheelSpeeds(0.0, 0.0, 0.0, None))
        for i in range(1, 101):
            t = i / 50
            est.handle(WheelSpeeds(t, 0.5, 0.6, 0.02))
            if not late and i == 60:
                est.handle(_fix(t + 0.001, 1.0, 0.5))
        if late:
            est.handle(_fix(1.201 + 0.5, 1.0, 0.5))
        return est

    on_time = feed(Estimator(cfg), late=False)
    late_cfg = _cfg(heading_aiding={"enabled": False}, gps={"delay_s": 0.5})
    late = feed(Estimator(late_cfg), late=True)
    assert late.ekf.s == pytest.approx(on_time.ekf.s, abs=1e-12)
    assert np.allclose(late.ekf.P, on_time.ekf.P, atol=1e-12)


def test_history_drops_what_is_too_old():
    from msd700d.fusion.augmented import AugmentedEkf, AugmentedNoise

    ekf = AugmentedEkf(0.325, 0.0, AugmentedNoise(0.01, 0.01, 1e-5, 0.1, 0.1))
    h = History(1.0)
    for i in range(200):
        h.append(ekf, i * 0.02, "odo", (0, 0, 0.02, 0, 0))
    assert h.oldest() == pytest.approx(3.0, abs=0.021)
    assert h.insert(ekf, 1.0, "pos", None, lambda e, first: True) is None


def test_course_over_ground_finds_the_heading_without_calibration():
    est = Estimator(_cfg(filter={"initial_heading_deg": 200.0}))
    est.handle(_fix(0.0, 0.0, 0.0))
    est.handle(WheelSpeeds(0.0, 0.0, 0.0, None))
    true_yaw = heading_to_yaw(30.0)
    rate = 50
    prev = None
    for i in range(1, 30 * rate):
        t = i / rate
        est.handle(WheelSpeeds(t, 0.8, 0.8, 1.0 / rate))
        if i % rate == 0:
            d = 0.8 * (t - 0.15)
            f = _fix(t, d * math.cos(true_yaw), d * math.sin(true_yaw))
            if prev is not None:
                est.handle(_epoch(prev, speed=0.8, course=30.0))
            est.handle(f)
            prev = f
    assert est.stats["course_used"] > 20
    err = math.degrees(abs(math.remainder(est.ekf.yaw - true_yaw, 2 * math.pi)))
    assert err < 2.0
    # Calibrated follows from the heading sigma, whatever brought it down.
    assert est.calibrated and est.stats["calibrated_by_sigma"] == 1


def test_course_is_ignored_when_turning_or_slow():
    est = _started(Estimator(_cfg()))
    f = _fix(0.5, 0, 0)
    _drive(est, 0.01, 1.0, v=0.8, w=0.5)
    est.handle(_epoch(f, speed=0.8, course=10.0))  # turning
    _drive(est, 1.0, 2.0, v=0.1)
    est.handle(_epoch(_fix(1.8, 0, 0), speed=0.1, course=10.0))  # too slow
    assert est.stats["course_used"] == 0


def _capture_frames(path: Path):
    """A plain NMEA capture as (t, line) with t from each epoch's UTC."""
    from msd700d.protocol.nmea import NmeaDecoder

    lines = path.read_bytes().splitlines()
    dec = NmeaDecoder(require_checksum=False)
    t_of_line = []
    t = None
    for i, line in enumerate(lines):
        for m in dec.decode(float(i), line):
            if isinstance(m, GpsFix) and m.utc is not None:
                t = m.utc
        t_of_line.append(t)
    first = next(x for x in t_of_line if x is not None)
    return [(first if x is None else x, line) for x, line in zip(t_of_line, lines, strict=True)]


def test_real_capture_standing_still_stays_within_the_fixes_spread():
    path = DATA / "gpsd" / "ublox-neo-m9n-nmea.log"
    from msd700d.protocol.nmea import NmeaDecoder

    est = Estimator(config.from_dict({"gps": {"require_checksum": False}}))
    dec = NmeaDecoder(require_checksum=False)
    poses, fixes = [], []
    t_odo = None
    for t, line in _capture_frames(path):
        for m in dec.decode(t, line):
            if isinstance(m, GpsFix):
                fixes.append(m)
            est.handle(m)
        # Synthetic odometry of a robot standing still, 50 Hz up to this line's time.
        if t_odo is None:
            t_odo = t
            est.handle(WheelSpeeds(t, 0.0, 0.0, None))
        while t_odo + 0.02 <= t:
            t_odo += 0.02
            p = est.handle(WheelSpeeds(t_odo, 0.0, 0.0, 0.02))
            if p is not None:
                poses.append(p)
    assert len(fixes) > 30 and len(poses) > 1000
    xy = np.array([est.frame.to_local(f.lat, f.lon) for f in fixes])
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    px = np.array([[p.x, p.y] for p in poses])
    assert (px >= lo - 0.05).all() and (px <= hi + 0.05).all()
    # And it settles near the middle of the cloud, steadier than the fixes themselves.
    assert np.hypot(*(px[-1] - xy.mean(axis=0))) < 0.5 * np.hypot(*(hi - lo))
    assert px[len(px) // 2 :].std(axis=0).max() < xy.std(axis=0).max()
    assert est.stats["fixes_used"] == len(fixes)

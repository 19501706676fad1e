"""RTK fixes used as centimetres: per-regime floors and wander, and the wander restarting
when the receiver's regime (fixed, float, none) changes."""

import pytest
from conftest import make_cfg, make_fix

from msd700d.fusion.estimator import Estimator
from msd700d.messages import WheelSpeeds


def _still(est, t0, t1, rate=50.0):
    n = round((t1 - t0) * rate)
    for i in range(1, n + 1):
        est.handle(WheelSpeeds(t0 + i / rate, 0.0, 0.0, 1.0 / rate))


def _rtk(t, x, y, quality, sigma):
    return make_fix(t, x, y, quality=quality, hdop=0.6, sigma_lat=sigma, sigma_lon=sigma)


def test_each_regime_has_its_floor():
    est = Estimator(make_cfg())
    assert est.fix_sigma(_rtk(0, 0, 0, 4, 0.012)) == (0.012, "gst")
    assert est.fix_sigma(_rtk(0, 0, 0, 4, 0.004)) == (0.01, "gst")  # rtk_fixed floor
    assert est.fix_sigma(_rtk(0, 0, 0, 5, 0.02)) == (0.5, "gst")  # rtk_float floor
    assert est.fix_sigma(_rtk(0, 0, 0, 1, 0.05)) == (0.3, "gst")  # sigma_floor_m
    cfg = make_cfg(gps={"rtk_fixed_sigma_floor_m": 0.02, "rtk_float_bias_tau_s": 7.0})
    assert Estimator(cfg).fix_sigma(_rtk(0, 0, 0, 4, 0.012)) == (0.02, "gst")


def test_float_offset_does_not_linger_once_fixed_again():
    est = Estimator(make_cfg())
    t = 0.0
    # Fixed at the origin; the first fix comes before any GST (HDOP sigma: metres).
    est.handle(make_fix(t, 0.0, 0.0, quality=4, hdop=0.6))
    for _ in range(25):
        _still(est, t, t + 0.2)
        t += 0.2
        est.handle(_rtk(t, 0.0, 0.0, 4, 0.015))
    assert est.stats["gps_wander_restarts"] == 1  # the metre-sized first wander
    assert est.ekf.tau_b == 60.0
    # Float: the solution sits 0.3 m east for 20 s; its wander takes the offset.
    for _ in range(100):
        _still(est, t, t + 0.2)
        t += 0.2
        est.handle(_rtk(t, 0.3, 0.0, 5, 0.2))
    assert est.ekf.tau_b == 20.0
    assert est.ekf.s[5] > 0.05  # the wander state holds part of the float offset
    # Fixed again at the origin: within a second the position is back to centimetres.
    for _ in range(5):
        _still(est, t, t + 0.2)
        t += 0.2
        est.handle(_rtk(t, 0.0, 0.0, 4, 0.015))
    assert est.stats["gps_regime_changes"] == 2
    assert est.ekf.x == pytest.approx(0.0, abs=0.03)
    assert abs(est.ekf.s[5]) < 0.03
    assert est.stats["fixes_rejected"] == 0


def test_consumer_fixes_never_restart_the_wander():
    est = Estimator(make_cfg())
    t = 0.0
    est.handle(make_fix(t, 0.0, 0.0, quality=1))
    for k in range(30):
        _still(est, t, t + 1.0)
        t += 1.0
        est.handle(make_fix(t, 0.1 * (k % 3), 0.0, quality=2 if k % 2 else 1))
    assert est.stats["gps_regime_changes"] == 0 and est.stats["gps_wander_restarts"] == 0
    assert est.ekf.tau_b == 30.0


def test_lever_arm_course_keeps_the_yaw_rate_scale_on_the_simulated_rtk_robot():
    """With the antenna ahead of the axle, one odometry sample's yaw-rate noise in the
    predicted course (ω·l sideways) dragged the yaw-rate scale towards 0 once the course
    was believed to a degree (errors in variables): ~12° heading RMSE. The averaged ω
    keeps the heading to the degree the course gives (2.9°; 3.1° since the first course
    widens the wheel asymmetry's sigma, a robot without one pays that)."""
    import math

    import numpy as np

    from msd700d import config
    from msd700d.sim import evaluation, presets, simulate

    run = simulate(presets.preset("rtk", seed=2, duration_s=200.0))
    cfg = config.from_dict(
        {
            "datum": run.datum_section(),
            "robot": {"gps_offset_m": run.scenario.robot.gps_offset_m},
            "gps": dict((k, v) for s, k, v in run.scenario.operator if s == "gps"),
            "heading_aiding": {"speed_sigma_mps": 0.02},
        }
    )
    fr = evaluation.run_filter(run.frames, cfg)
    t_from = evaluation.scoring_start(run)
    err = evaluation.pose_errors("fused", run, fr.poses, t_from)
    assert err.heading_rmse_deg < 3.5
    assert math.isfinite(err.rmse) and err.rmse < 0.1
    assert np.isfinite(err.heading_rmse_deg)

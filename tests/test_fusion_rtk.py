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


def _rtk_preset_run(seed: int, duration_s: float, **sections):
    """The rtk preset's run filtered with its operator's config (datum, lever arm, the
    gps keys it configures) and ``sections`` on top: (run, FilterRun)."""
    from msd700d import config
    from msd700d.sim import evaluation, presets, simulate

    run = simulate(presets.preset("rtk", seed=seed, duration_s=duration_s))
    cfg = config.from_dict(
        {
            "datum": run.datum_section(),
            "robot": {"gps_offset_m": run.scenario.robot.gps_offset_m},
            "gps": dict((k, v) for s, k, v in run.scenario.operator if s == "gps"),
            **sections,
        }
    )
    return run, evaluation.run_filter(run.frames, cfg)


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

    from msd700d.sim import evaluation

    run, fr = _rtk_preset_run(2, 200.0, heading_aiding={"rtk_speed_sigma_mps": 0.02})
    t_from = evaluation.scoring_start(run)
    err = evaluation.pose_errors("fused", run, fr.poses, t_from)
    assert err.heading_rmse_deg < 3.5
    assert math.isfinite(err.rmse) and err.rmse < 0.1
    assert np.isfinite(err.heading_rmse_deg)


def test_a_fix_between_two_odometry_steps_does_not_pull_the_track_ahead():
    """A fix is fused on the state of the last odometry step before its epoch; at 50 Hz
    that step is up to 20 ms older. Driving at 1 m/s with the epochs 10 ms after a step,
    the track led the truth by ~1 cm (an RTK fix's whole noise) until the fix was moved
    back by the motion over that gap."""
    cfg = make_cfg(
        filter={"initial_heading_deg": 90.0, "initial_heading_sigma_deg": 0.5},
        gps={"delay_s": 0.05},
    )
    est = Estimator(cfg)
    rate, speed = 50.0, 1.0
    fixes = [(0.2 * j + 0.01, 0.2 * j + 0.01 + 0.05) for j in range(150)]  # (epoch, arrival)
    est.handle(_rtk(0.0, 0.0, 0.0, 4, 0.01))
    pending = list(fixes)
    t = 0.0
    for i in range(1, round(30.0 * rate) + 1):
        t = i / rate
        while pending and pending[0][1] <= t:
            epoch, arrival = pending.pop(0)
            est.handle(_rtk(arrival, speed * epoch, 0.0, 4, 0.01))
        est.handle(WheelSpeeds(t, speed, speed, 1.0 / rate))
    assert est.stats["fixes_used"] == 151 and est.stats["fixes_rejected"] == 0
    assert est.ekf.x == pytest.approx(speed * t, abs=0.002)
    assert est.ekf.y == pytest.approx(0.0, abs=0.002)


def test_the_simulated_operator_measures_the_delay_the_simulator_has():
    """``gps.delay_s`` the rtk preset's operator configures is the simulated fixes' own
    epoch-to-arrival time (it was ~7 ms more: a 0.5 cm lead at the centimetre)."""
    import numpy as np

    from msd700d.sim import presets, simulate

    run = simulate(presets.preset("rtk", seed=3, duration_s=30.0))
    delay = dict((k, v) for s, k, v in run.scenario.operator if s == "gps")["delay_s"]
    f = run.fixes
    assert float(np.median(f.t_arrival - f.t_epoch)) == pytest.approx(delay, abs=0.001)


def _drive_straight_with_course(seconds: float, seed: int = 4):
    """East at 0.7 m/s, antenna 0.3 m ahead, wheels with 1 cm/s of noise a sample;
    RTK fixes and an exact course at 5 Hz, believed to 2 cm/s (1.6° at this speed)."""
    import numpy as np

    from msd700d.messages import GpsEpoch

    cfg = make_cfg(
        robot={"gps_offset_m": 0.3},
        filter={"initial_heading_deg": 90.0, "initial_heading_sigma_deg": 2.0},
        gps={"delay_s": 0.05},
        heading_aiding={"rtk_speed_sigma_mps": 0.02},
    )
    est = Estimator(cfg)
    rng = np.random.default_rng(seed)
    rate, speed, delay = 50.0, 0.7, 0.05
    t = 0.0
    est.handle(_rtk(0.0, 0.3, 0.0, 4, 0.015))
    pending = [(0.2 * j, 0.2 * j + delay) for j in range(1, round(seconds * 5))]
    for i in range(1, round(seconds * rate) + 1):
        t = i / rate
        while pending and pending[0][1] <= t:
            epoch, arrival = pending.pop(0)
            fix = _rtk(arrival, 0.3 + speed * epoch, 0.0, 4, 0.015)
            est.handle(fix)
            est.handle(
                GpsEpoch(
                    arrival,
                    None,
                    None,
                    fix.lat,
                    fix.lon,
                    0.0,
                    4,
                    20,
                    0.6,
                    speed,
                    90.0,
                    status="A",
                )
            )
        vl, vr = speed + rng.normal(0.0, 0.01, 2)
        est.handle(WheelSpeeds(t, float(vl), float(vr), 1.0 / rate))
    return est


def test_a_believed_course_with_a_lever_arm_leaves_the_yaw_rate_scale_alone_on_a_straight():
    """The lever arm's angle atan2(k·ω·L1, v) in the course made it a measurement of k
    whose regressor (the odometry's averaged ω) carries the same wheel noise as its
    innovation: driving straight, every course moved k towards 0 (1.0 → ~0.6 in 30 s
    with the course believed to 1.6°). Taken out at the current k, the course leaves k
    to the turns. On the RTK noise set (a heading noise near the wheels' own) the
    unobservable k still wandered by ~5 % before a turn showed it (0.948 here; 0.930
    with its speed-proportional wheel noise at 0.001): the plain shrink left ~4 % of
    the straight's wheel noise in k's Jacobian. Sharpened on that set
    (``scale_regressor.sharpened``), k stays within 1 % (0.990)."""
    est = _drive_straight_with_course(40.0)
    assert est.stats["course_used"] > 150
    assert est.ekf.noise is est._noise_rtk
    assert est.ekf.s[3] == pytest.approx(1.0, abs=0.02)


def test_no_course_is_fused_from_an_epoch_at_a_turns_onset():
    """The sample before the epoch says straight, the samples since (a GPS delay's
    worth) say a 0.4 rad/s turn has begun: with the antenna ahead its course already
    swings sideways by an angle the averaged yaw rate before the epoch does not know."""
    from msd700d.messages import GpsEpoch

    est = _drive_straight_with_course(10.0)
    used = est.stats["course_used"]
    t = 10.0
    rate, speed, l2 = 50.0, 0.7, 0.325
    epoch = t + 0.005  # just after the last straight sample; the turn starts after it
    for i in range(1, 4):  # 60 ms of turning before the epoch's sentences arrive
        half = 0.5 * 0.4 * l2
        est.handle(WheelSpeeds(t + i / rate, speed - half, speed + half, 1.0 / rate))
    fix = _rtk(epoch + 0.05, 0.3 + speed * epoch, 0.0, 4, 0.015)
    est.handle(GpsEpoch(epoch + 0.05, None, None, fix.lat, fix.lon, 0.0, 4, 20, 0.6, speed, 90.0))
    assert est.stats["course_used"] == used


def test_the_first_fixed_fix_after_a_float_spell_takes_a_fixed_sigma():
    """GST follows the epoch's GGA, so a fix takes an earlier epoch's sigma. Right after
    a float spell that epoch was float: the first fixed fix was believed to the float's
    26 cm (and its wander restarted at the float's size), so the track came back onto
    the centimetres a fix later. It takes the last GST of its own regime."""
    from msd700d.messages import GpsEpoch

    est = Estimator(make_cfg())

    def epoch(t, quality, sigma):
        return GpsEpoch(t, None, None, -6.9, 107.6, 0.0, quality, 20, 0.6, 0.0, None, sigma, sigma)

    est.handle(epoch(0.0, 4, 0.016))
    for i in range(1, 6):
        est.handle(epoch(0.2 * i, 5, 0.262))
    fixed = _rtk(1.4, 0.0, 0.0, 4, None)
    floated = _rtk(1.4, 0.0, 0.0, 5, None)
    assert est.fix_sigma(fixed) == (pytest.approx(0.016), "gst")
    assert est.fix_sigma(floated)[0] == pytest.approx(max(0.262, 0.5))  # the float floor
    # No GST of this regime yet: the receiver's HDOP, not another regime's sigma.
    assert est.fix_sigma(_rtk(1.4, 0.0, 0.0, 1, None))[1] == "hdop"


def test_rtk_retrust_needs_a_clean_stretch_of_fixed_fixes():
    """Distrusted turns are trusted again only after ``retrust_s`` of RTK fixed fixes,
    each accepted; a float fix, a refused one or a heading reset starts it afresh."""
    from msd700d.fusion.rtk_heading import RtkRetrust

    r = RtkRetrust(2.0)
    assert not any(r.on_fix(0.2 * i, 4, True, False) for i in range(20))  # trusted anyway
    assert not any(r.on_fix(10.0 + 0.2 * i, 4, True, True) for i in range(10))  # 1.8 s
    assert not r.on_fix(12.0, 5, True, True)  # a float fix: afresh
    assert not any(r.on_fix(12.2 + 0.2 * i, 4, True, True) for i in range(10))
    assert not r.on_fix(14.2, 4, False, True)  # refused: afresh
    assert not any(r.on_fix(14.4 + 0.2 * i, 4, True, True) for i in range(5))
    r.clear()  # a heading reset
    assert not any(r.on_fix(15.4 + 0.2 * i, 4, True, True) for i in range(10))
    assert r.on_fix(17.5, 4, True, True)
    assert not any(RtkRetrust(0.0).on_fix(0.2 * i, 4, True, True) for i in range(100))


def test_a_distrusting_heading_reset_does_not_lose_an_rtk_heading_for_the_run():
    """A reset of a known heading distrusts the odometry's turns: the before noise set
    (0.1 m/s + 20 % a wheel) kept for the run held the heading sigma at 10-30°, above
    the limit for the fixes to steer it, and a float spell then dead-reckoned on it
    (the watch made to fire on white course noise as an honest sigma did, docs/rtk.md;
    rtk seed 7004: heading 2.37° RMSE, NEES 0.01, 0.058 m). RTK fixed fixes trust the
    odometry again after a clean stretch (5 s): 0.47°, 0.019 m. Since epochs close with
    their last sentence, seed 7004 no longer resets; seed 7002 does: 1.67° without the
    retrust, 0.78° with it."""
    from msd700d.sim import evaluation

    run, fr = _rtk_preset_run(7002, 300.0, heading_watch={"one_sided_z": 1.5})
    counters = fr.status["counters"]
    assert counters["heading_resets:wrong"] >= 1  # the distrust happened
    assert counters["odometry_turn_retrusted"] >= 1
    t_from = evaluation.scoring_start(run)
    err = evaluation.pose_errors("fused", run, fr.poses, t_from)
    assert err.heading_rmse_deg < 1.2
    assert err.rmse < 0.03
    nees = evaluation.consistency(run, fr, t_from).nees_heading
    assert nees is not None and nees > 0.2

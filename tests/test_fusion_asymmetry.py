"""The left/right wheel asymmetry is a state the filter learns; a learnt value on its
physical bound is reported, not hidden; a turn reported at standstill is counted, not
learnt."""

import pytest

from msd700d import config
from msd700d.fusion.augmented import IASYM
from msd700d.fusion.estimator import Estimator
from msd700d.fusion.odometry_check import StandstillTurn
from msd700d.messages import GpsFix, WheelSpeeds
from msd700d.pipeline import Pipeline
from msd700d.sim import evaluation, presets, simulate


def _replay(run, **filter_keys):
    cfg = config.from_dict({"datum": run.datum_section(), "filter": filter_keys})
    pipe = Pipeline(cfg)
    poses = [p for fr in run.frames for p in pipe.feed(fr)]
    t_from = run.calibration["finish"] + 1.0
    return evaluation.pose_errors("fused", run, poses, t_from), pipe.estimator


@pytest.fixture(scope="module")
def asymmetric():
    """A 2 % left/right asymmetry: driving straight the odometry says it turns 2.5 °/s."""
    return simulate(presets.asymmetry(seed=31, duration_s=240))


def test_the_asymmetry_is_learnt_and_the_track_beats_gps(asymmetric):
    true = asymmetric.scenario.robot.wheel_asymmetry
    learnt, est = _replay(asymmetric)
    fixed, _ = _replay(asymmetric, wheel_asymmetry_sigma=0.0)  # the filter without it
    gps = evaluation.gps_errors(asymmetric, asymmetric.calibration["finish"] + 1.0)
    st = est.status()
    assert st["wheel_asymmetry"] == pytest.approx(true, abs=0.004)
    assert 0 < st["sigma_wheel_asymmetry"] < 0.004
    assert learnt.rmse < 0.6 * gps.rmse
    # Without the state the heading is what the asymmetry shows in: with courses on
    # turns too (heading_aiding.turn_max_yaw_rate_rad_s) the track keeps close to the
    # courses' (1.30 m here, 2.20 m with courses on straights only), the heading not
    # (8.4° against 1.6°).
    assert learnt.heading_rmse_deg < 0.5 * fixed.heading_rmse_deg
    kept = est.learned()
    assert kept is not None and kept["wheel_asymmetry"] == pytest.approx(true, abs=0.004)
    assert st["at_bound"] == [] and "bound_hit:wheel_asymmetry" not in st["counters"]


def test_a_course_widens_the_asymmetry_so_the_yaw_rate_scale_keeps_clear_of_it(asymmetric):
    """With the start sigma only (0.005, 4 sigma below the 2 %), the filter explains the
    odometry's false turn on the first straights by the yaw-rate scale (true k = 1)."""
    opened, est = _replay(asymmetric)
    narrow, est_narrow = _replay(asymmetric, wheel_asymmetry_course_sigma=0.0)
    assert est.stats["asymmetry_opened_by_course"] == 1
    assert est_narrow.stats["asymmetry_opened_by_course"] == 0
    assert abs(est.status()["yaw_rate_scale"] - 1.0) < 0.15
    assert opened.heading_rmse_deg < narrow.heading_rmse_deg


def test_an_asymmetry_on_its_bound_is_reported(asymmetric):
    """Bounded at 0.5 % (the true one is 2 %): the estimate is held on the bound, and
    status, the counters and the daemon's warnings say so."""
    _errors, est = _replay(asymmetric, wheel_asymmetry_max=0.005)
    st = est.status()
    assert abs(st["wheel_asymmetry"]) == pytest.approx(0.005, rel=0.01)
    assert st["at_bound"] == ["wheel_asymmetry"]
    assert st["counters"]["bound_hit:wheel_asymmetry"] == 1  # pressing on it is one arrival
    warnings = est.take_warnings()
    assert any(msg == "wheel_asymmetry reached its bound" for msg, _ in warnings)
    assert est.take_warnings() == []  # handed out once


def _estimator():
    est = Estimator(config.from_dict({"datum": {"lat": -6.9, "lon": 107.6, "alt": 0.0}}))
    est.handle(GpsFix(t=0.0, lat=-6.9, lon=107.6, alt=0.0, quality=1, satellites=9, hdop=1.0))
    est.handle(WheelSpeeds(0.01, 0.0, 0.0, None))
    return est


@pytest.mark.parametrize(
    ("v_left", "v_right", "counted"),
    [
        (-0.015, 0.015, True),  # opposite and small: a broken controller
        (0.0, 0.04, True),  # one wheel creeping while the other stands
        (0.0, 0.0, False),
        (0.004, -0.003, False),  # within the wheels' noise
        (-0.5, 0.5, False),  # a real spin
        (0.7, 0.7, False),  # driving
    ],
)
def test_a_turn_at_standstill_is_counted_not_learnt(v_left, v_right, counted):
    est = _estimator()
    asym = est.ekf.s[IASYM]
    for i in range(1, 151):  # 3 s at 50 Hz
        est.handle(WheelSpeeds(0.01 + i * 0.02, v_left, v_right, 0.02))
    st = est.status()
    n = st["counters"].get("odometry_turning_at_standstill", 0)
    assert (n == 3) if counted else (n == 0)
    assert (st["odometry_turning_at_standstill"] is not None) == counted
    assert est.ekf.s[IASYM] == asym  # nothing learnt from it
    msgs = [m for m, _ in est.take_warnings()]
    assert msgs == (["odometry reports turning at standstill"] if counted else [])


def test_a_fast_sample_restarts_the_standstill_window():
    check = StandstillTurn()
    for _ in range(45):
        assert not check.on_wheels(-0.02, 0.02, 0.02, 0.325)
    check.on_wheels(0.5, 0.5, 0.02, 0.325)  # driving: the window starts over
    assert not any(check.on_wheels(-0.02, 0.02, 0.02, 0.325) for _ in range(45))
    assert any(check.on_wheels(-0.02, 0.02, 0.02, 0.325) for _ in range(10))
    assert check.windows == 1 and check.last_yaw_rate == pytest.approx(0.04 / 0.325)


def test_a_direct_measurement_of_the_asymmetry_is_fused_like_any_other():
    """What the A→B calibration implies (value, sigma) seeds the state: the result is the
    Kalman update with H = e_asym, on either core."""
    import numpy as np

    from msd700d.fusion.augmented import AugmentedEkf, PyAugmentedEkf

    for cls in {AugmentedEkf, PyAugmentedEkf}:
        ekf = _estimator().ekf
        core = cls(0.325, 0.0, ekf.noise)
        core.reset([0.0, 0.0, 0.3, 1.0, 1.0, 0.0, 0.0, 0.0], [1, 1, 0.1, 0.01, 0.001, 1, 1, 1e-4])
        P = core.P
        P[2, 7] = P[7, 2] = 0.002  # heading and asymmetry correlated, as after a drive
        core.P = P
        core.update_state(IASYM, 0.02, 1e-4)
        assert core.s[IASYM] == pytest.approx(0.01)  # equal variances: halfway
        assert core.s[2] == pytest.approx(0.3 + 0.002 / 2e-4 * 0.02)
        assert core.P[IASYM, IASYM] == pytest.approx(5e-5)
        assert np.allclose(core.P, core.P.T) and np.linalg.eigvalsh(core.P).min() > 0


def test_the_calibrations_implied_asymmetry_seeds_the_state():
    est = _estimator()
    est._seed_asymmetry(0.02, None)  # no sigma: nothing to fuse
    assert est.ekf.s[IASYM] == 0.0
    sigma0 = est.cfg.filter.wheel_asymmetry_sigma
    est._seed_asymmetry(0.02, sigma0)  # as sure as the prior: halfway
    assert est.ekf.s[IASYM] == pytest.approx(0.01)
    assert est.ekf.P[IASYM, IASYM] == pytest.approx(sigma0**2 / 2)
    est._seed_asymmetry(0.5, 1e-4)  # beyond the bound: held on it, and reported
    assert est.ekf.s[IASYM] == est.ekf.asym_range[1]
    est._check_bounds(1.0)
    assert est.at_bound == {"wheel_asymmetry"}
    assert est.stats["asymmetry_from_calibration"] == 2

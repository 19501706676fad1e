"""The odometry's speed scale, learnt from the GPS speed over ground (Doppler)."""

from dataclasses import replace

import pytest

from msd700d import config
from msd700d.commands.replay import replay_frames
from msd700d.sim import evaluation, presets, simulate


def _replay(run, **filter_keys):
    data = {"datum": run.datum_section()}
    if filter_keys:
        data["filter"] = filter_keys
    res = replay_frames(run.frames, config.from_dict(data), keep=True)
    t_from = run.calibration["finish"] + 1.0
    return res, evaluation.pose_errors("fused", run, res.poses, t_from).rmse


def test_a_wrong_wheel_size_is_learnt_from_the_speed_over_ground():
    run = simulate(presets.wheel_scale(seed=31, duration_s=240))  # goes 1.06 × the odometry
    learnt, rmse = _replay(run)
    assert learnt.estimator["speed_scale"] == pytest.approx(1.06, abs=0.01)
    assert learnt.estimator["counters"]["speed_used"] > 100
    fixed, rmse_fixed = _replay(run, speed_scale_sigma=0.0)
    assert fixed.estimator["speed_scale"] == 1.0
    assert "speed_used" not in fixed.estimator["counters"]
    assert rmse < rmse_fixed, (rmse, rmse_fixed)


def test_a_ten_percent_wheel_error_costs_little_when_learnt():
    sc = presets.nominal(seed=32, duration_s=240)
    run = simulate(replace(sc, robot=replace(sc.robot, scale_err=0.10)))
    clean = simulate(sc)
    learnt, rmse = _replay(run)
    _, rmse_fixed = _replay(run, speed_scale_sigma=0.0)
    _, rmse_clean = _replay(clean)
    assert learnt.estimator["speed_scale"] == pytest.approx(1.10, abs=0.025)
    # Learning takes away most of what the wrong wheels cost over correct ones.
    assert rmse - rmse_clean < 0.5 * (rmse_fixed - rmse_clean), (rmse, rmse_fixed, rmse_clean)


def test_no_speed_from_a_receiver_without_one():
    run = simulate(presets.gga_only(seed=31, duration_s=120))
    res, _ = _replay(run)
    assert "speed_used" not in res.estimator["counters"]
    assert res.estimator["counters"]["fixes_used"] > 100

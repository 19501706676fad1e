"""Simulator-backed: the heading without an A→B manoeuvre, and with a wheel asymmetry."""

import math

import numpy as np

from msd700d import config
from msd700d.commands.replay import replay_frames
from msd700d.sim import evaluation, presets, simulate


def _replay(name, seed, duration):
    run = simulate(presets.preset(name, seed=seed, duration_s=duration))
    cfg = config.from_dict({"datum": run.datum_section()})
    return run, replay_frames(run.frames, cfg, keep=True)


def test_gga_only_drive_without_manoeuvre_finds_the_heading():
    run, res = _replay("nocal_gga_2_5hz", 7, 200.0)
    t_from = run.frames[0].t + run.route[0].duration + 60.0
    fused = evaluation.pose_errors("fused", run, res.poses, t_from)
    gps = evaluation.gps_errors(run, t_from)
    assert fused.heading_rmse_deg < 12.0  # 50° before the yaw estimator and the threshold
    assert fused.rmse < gps.rmse
    assert res.pipeline.estimator.calibrated
    assert res.estimator["heading_trust"] in ("ok", "suspect", "reset")
    counters = res.estimator["counters"]
    assert counters["gsf_updates"] > 100
    assert counters["heading_resets:gsf"] >= 1  # the yaw estimator found the heading


def test_asymmetric_wheels_calibration_sigma_covers_the_error():
    run, res = _replay("asymmetry", 2, 90.0)
    est = res.pipeline.estimator
    r = est.cal.result
    assert r is not None
    _, _, tyaw = run.truth_at(np.array([run.calibration["finish"]]))
    err = abs(math.remainder(r.yaw + est.cal.dyaw_since_b - tyaw[0], 2 * math.pi))
    assert err <= 2.0 * r.sigma_yaw
    assert math.degrees(err) < 30.0  # the odometry alone says ~60° more than the truth


def test_distrusted_odometry_heading_is_floored_by_the_yaw_estimator():
    """carpark seed 6001, 180 s: the odometry's turns are distrusted (skid 1.6, a 1 %
    asymmetry); the before noise set lets the heading swing by tens of degrees (~33°
    RMS) unless the yaw estimator's yaw is fused into it (~10°), at the price of a
    position ~5 % worse on this run (the dead reckoning's turns stay distrusted)."""
    run = simulate(presets.preset("carpark", seed=6001, duration_s=180.0))
    errs = {}
    for factor in (0.0, 25.0):
        data = {
            "datum": run.datum_section(),
            "heading_watch": {"gsf_distrusted_variance_factor": factor},
        }
        for section, key, value in run.scenario.operator:
            data.setdefault(section, {})[key] = value
        if run.scenario.robot.gps_offset_m:
            data["robot"] = {"gps_offset_m": run.scenario.robot.gps_offset_m}
        cfg = config.from_dict(data)
        res = replay_frames(run.frames, cfg, keep=True)
        counters = res.estimator["counters"]
        assert counters["odometry_turn_distrusted"] == 1
        t_from = evaluation.scoring_start(run)
        errs[factor] = evaluation.pose_errors("fused", run, res.poses, t_from)
        if factor:
            assert counters["gsf_used"] > 20
        else:
            assert counters.get("gsf_used", 0) == 0
    assert errs[25.0].heading_rmse_deg < 15.0
    assert errs[25.0].heading_rmse_deg < 0.5 * errs[0.0].heading_rmse_deg
    assert errs[25.0].rmse < 1.1 * errs[0.0].rmse

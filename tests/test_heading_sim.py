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


def test_without_a_course_the_wander_does_not_distrust_the_odometry():
    """carpark seed 6001, 180 s (skid 1.6, a 1 % asymmetry, GGA only): the fixes' lean
    across the track, the receiver's wander, once distrusted the odometry's turns here,
    and the before noise set let the heading swing by tens of degrees (~33° RMS; ~10°
    with the yaw estimator's floor under it). Without a course the lean is not taken as
    evidence, and the track fit learns the skid and the asymmetry."""
    run, res = _replay("carpark", 6001, 180.0)
    counters = res.estimator["counters"]
    assert "odometry_turn_distrusted" not in counters
    assert counters["track_fit_used"] >= 1
    t_from = evaluation.scoring_start(run)
    fused = evaluation.pose_errors("fused", run, res.poses, t_from)
    assert fused.heading_rmse_deg < 15.0
    assert fused.rmse < evaluation.gps_errors(run, t_from).rmse


def test_a_course_on_a_steady_arc_puts_a_spin_that_turned_wrong_right():
    """skid_2_0, seed 8022: spins before the skid is known turn the heading tens of
    degrees too far, and the robot drives off on arcs (0.2-0.3 rad/s). Courses on the
    straights only left the heading wrong along each arc; on steady turns too they set
    it right within the arc. (Without the spin exit's course, which takes the first
    course after a spin on any turn: tests/test_fusion_spin.py.)"""
    run = simulate(presets.preset("skid_2_0", seed=8022, duration_s=300.0))
    t_from = evaluation.scoring_start(run)
    rmse = {}
    for rate in (0.15, 0.3):  # straights only (the old default), steady turns too
        aiding = {"turn_max_yaw_rate_rad_s": rate, "spin_exit_course_ratio": 0.0}
        cfg = config.from_dict({"datum": run.datum_section(), "heading_aiding": aiding})
        res = replay_frames(run.frames, cfg, keep=True)
        rmse[rate] = evaluation.pose_errors("fused", run, res.poses, t_from).heading_rmse_deg
    assert rmse[0.15] > 10.5  # 11.6° (epochs closed at their last sentence)
    assert rmse[0.3] < rmse[0.15] - 3.0  # 7.0°

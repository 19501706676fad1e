"""The simulator's harder worlds: wheel asymmetry, yaw-rate bias, slip bursts, broken
encoders, RTK fixes with float spells, per-seed random receivers and odometry, drives
without the calibration manoeuvre — each error source does what it says, and the
evaluation's measures (scoring window, oracle, NEES / NIS bands, worst window)."""

from __future__ import annotations

import hashlib
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pynmea2
import pytest

from msd700d.messages import Pose
from msd700d.sim import (
    EncoderFault,
    OdometryModel,
    RobotModel,
    Scenario,
    evaluation,
    presets,
    simulate,
)
from msd700d.sim import route as rt

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import evaluate

L2 = 0.325


def _odo(run) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = []
    for f in run.stream("odo"):
        _, _t_ms, vl, vr = f.payload[1:-3].split(b",")
        rows.append((f.t - run.scenario.clock_start_s, float(vl), float(vr)))
    a = np.array(rows)
    return a[:, 0], a[:, 1], a[:, 2]


def _custom(route, robot: RobotModel | None = None, odo: OdometryModel | None = None) -> Scenario:
    return Scenario(
        name="custom",
        seed=4,
        duration_s=sum(s.duration for s in route),
        start_yaw=0.3,
        route=tuple(route),
        robot=robot or RobotModel(),
        odo=odo or OdometryModel(),
        calibrate=False,
    )


# --- the presets that were there keep their frames ---------------------------------------

# sha256 of the frames (seed 7, 130 s) as produced before the new error sources existed.
_FRAMES_BEFORE = {
    "nominal": "3d45c6d71deee614ad2d",
    "latency": "2ac68d1ff816d61e41c5",
    "multipath": "3614990b1ac5c42a9827",
    "corrupted": "6348516aa510db23d891",
}


@pytest.mark.parametrize("name", sorted(_FRAMES_BEFORE))
def test_existing_presets_give_the_same_frames_as_before(name: str) -> None:
    run = simulate(presets.preset(name, seed=7, duration_s=130.0))
    h = hashlib.sha256()
    for f in run.frames:
        h.update(b"%.6f %s %s\n" % (f.t, f.stream.encode(), f.payload))
    assert h.hexdigest()[:20] == _FRAMES_BEFORE[name]


# --- odometry error sources ----------------------------------------------------------------


def test_asymmetry_makes_a_straight_drive_read_as_a_turn_at_v_a_over_l2() -> None:
    route = [rt.stop(1.0), rt.straight(12.0, 0.6), rt.stop(1.0)]
    run = simulate(_custom(route, RobotModel(wheel_asymmetry=0.02)))
    assert np.ptp(run.truth.yaw) == 0.0  # the robot drives straight
    t, vl, vr = _odo(run)
    steady = (t > 3.0) & (t < 12.0)
    w = np.mean((vr[steady] - vl[steady]) / L2)
    assert w == pytest.approx(0.6 * 0.02 / L2, rel=0.05)  # 0.037 rad/s, CCW
    assert np.mean((vl[steady] + vr[steady]) / 2) == pytest.approx(0.6, rel=0.01)


def test_yaw_rate_bias_reads_as_a_turn_while_standing() -> None:
    run = simulate(_custom([rt.stop(5.0)], odo=OdometryModel(yaw_rate_bias_rad_s=0.01)))
    _, vl, vr = _odo(run)
    assert np.allclose((vr - vl) / L2, 0.01, atol=0.0004)  # 4-decimal speeds
    assert np.allclose(vl + vr, 0.0, atol=2e-4)
    assert np.ptp(run.truth.x) == 0.0 and np.ptp(run.truth.yaw) == 0.0


@pytest.mark.parametrize(("mode", "value"), [("zero", 0.0), ("saturate", 2.0)])
def test_broken_encoder_side_reads_zero_or_saturates_in_its_window(mode, value) -> None:
    fault = EncoderFault(4.0, 7.0, "right", mode, 2.0)
    run = simulate(_custom([rt.straight(10.0, 0.5)], odo=OdometryModel(faults=(fault,))))
    t, vl, vr = _odo(run)
    inside = (t >= 4.01) & (t < 6.99)
    assert np.all(vr[inside] == value)
    assert np.all(np.abs(vl[inside] - 0.5) < 0.06)  # the other side is fine
    after = t > 7.1
    assert np.all(np.abs(vr[after] - 0.5) < 0.06)


def test_slip_bursts_turn_the_robot_less_than_its_wheels_and_the_odometry_misses_it() -> None:
    route = [rt.stop(1.0), rt.spin(math.pi, 0.3), rt.arc(0.6, 5.0, math.pi), rt.stop(1.0)]
    plain = simulate(_custom(route))
    slipping = simulate(_custom(route, RobotModel(slip_probability=1.0)))
    assert slipping.slip is not None and len(slipping.slip.start) == 2  # one per turn
    assert plain.stream("odo") == slipping.stream("odo")
    lost = plain.truth.yaw_unwrapped[-1] - slipping.truth.yaw_unwrapped[-1]
    s = slipping.slip
    # Each burst takes fraction × (the wheels' turn during it); both turns are CCW.
    assert 0.0 < lost < float(np.sum(s.fraction * (s.end - s.start))) * 2 * 0.3 / L2 + 1e-9
    assert np.all((s.fraction >= 0.2) & (s.fraction <= 0.6))
    assert np.all((s.end - s.start >= 0.5 - 1e-9) & (s.end - s.start <= 2.0 + 1e-9))


def test_without_slip_the_truth_is_integrated_as_before() -> None:
    route = [rt.stop(1.0), rt.arc(0.6, 5.0, 1.0), rt.stop(1.0)]
    a = simulate(_custom(route))
    b = simulate(_custom(route, RobotModel(slip_probability=1e-12)))  # drawn, never hits
    assert a.slip is None and b.slip is not None and len(b.slip.start) == 0
    assert np.allclose(a.truth.yaw_unwrapped, b.truth.yaw_unwrapped, atol=1e-12)


# --- the random preset ---------------------------------------------------------------------


def test_random_preset_draws_differ_by_seed_and_repeat_for_one_seed() -> None:
    a, b = presets.random(3000), presets.random(3001)
    assert a.gps != b.gps and a.robot != b.robot
    assert presets.random(3000) == a
    assert (
        simulate(replace(a, duration_s=40.0)).frames
        == simulate(replace(presets.random(3000), duration_s=40.0)).frames
    )


def test_random_preset_parameters_lie_in_their_ranges() -> None:
    draws = [presets.random(s) for s in range(200, 260)]
    g = [d.gps for d in draws]
    r = [d.robot for d in draws]
    assert all(0.3 <= x.white_sigma_m <= 2.5 for x in g)
    assert all(0.5 <= x.wander_sigma_m <= 3.0 for x in g)
    assert all(10.0 <= x.wander_tau_s <= 150.0 for x in g)
    assert all(0.0 <= x.latency_s <= 0.4 for x in g)
    assert {x.sentences for x in g} == {("GGA",), ("GGA", "RMC")}
    assert {x.rate_hz for x in g} <= {1.0, 2.0, 2.5, 5.0} and len({x.rate_hz for x in g}) > 2
    assert all(abs(x.wheel_asymmetry) <= 0.04 for x in r)
    assert all(1.0 <= x.skid_factor <= 2.0 for x in r)
    # Spread over the ranges, not stuck at one corner.
    assert np.ptp([x.white_sigma_m for x in g]) > 1.5 and np.ptp([x.skid_factor for x in r]) > 0.7
    # The operator's measured fix delay: the simulated first sentence's arrival after its
    # epoch, which is the drawn latency (to the millisecond).
    for d in draws:
        ((section, key, value),) = d.operator
        assert (section, key) == ("gps", "delay_s")
        assert value == pytest.approx(d.gps.latency_s, abs=0.0005)


# --- drives without the calibration manoeuvre ----------------------------------------------


@pytest.mark.parametrize(
    "name", ["nocal_gga_1hz", "nocal_gga_2_5hz", "nocal_rmc", "nocal_rmc_asym", "carpark"]
)
def test_no_manoeuvre_presets_send_no_calibration_and_score_after_a_minute(name) -> None:
    run = simulate(presets.preset(name, seed=3, duration_s=90.0))
    assert run.calibration == {} and not run.stream("ctl")
    assert run.route[0] == rt.stop(10.0)  # no A→B prelude
    assert run.first_motion_t >= run.scenario.clock_start_s + 10.0
    assert evaluation.scoring_start(run) == pytest.approx(run.first_motion_t + 60.0)
    sentences = {f.payload[3:6] for f in run.stream("gps")}
    assert (b"RMC" in sentences) == name.startswith("nocal_rmc")


def test_gga_2_5hz_receiver_sends_every_0_4_s() -> None:
    run = simulate(presets.nocal_gga_2_5hz(seed=3, duration_s=30.0))
    assert np.allclose(np.diff(run.fixes.t_epoch), 0.4)


# --- the RTK receiver ----------------------------------------------------------------------


def test_rtk_fixed_and_float_solutions_with_honest_gst() -> None:
    run = simulate(presets.rtk(seed=5, duration_s=200.0))
    spells = run.scenario.gps.float_spells
    assert len(spells) == 2
    qualities, modes, gst = [], [], []
    for f in run.stream("gps"):
        msg = pynmea2.parse(f.payload.decode())
        if msg.sentence_type == "GGA":
            qualities.append(int(msg.gps_qual))
        elif msg.sentence_type == "RMC":
            modes.append(msg.mode_indicator)
        elif msg.sentence_type == "GST":
            gst.append(float(msg.std_dev_latitude))
    fx = run.fixes
    floating = fx.float_solution
    assert qualities == [5 if q else 4 for q in floating]
    assert modes == ["F" if q else "R" for q in floating]
    err = np.hypot(fx.x - fx.x_true, fx.y - fx.y_true)
    # GST's per-axis sigma against the per-axis error in each regime (within 40 %).
    for regime in (False, True):
        sel = floating == regime
        reported = np.array(gst)[sel].mean()
        actual = float(np.sqrt(np.mean(err[sel] ** 2) / 2))
        assert 0.6 * reported < actual < 1.4 * reported
    assert np.sqrt(np.mean(err[~floating] ** 2)) < 0.04
    assert run.scenario.robot.gps_offset_m == 0.3
    ((section, key, delay),) = run.scenario.operator
    assert (section, key) == ("gps", "delay_s") and 0.03 < delay < 0.09


def test_oracle_knows_the_rtk_regimes() -> None:
    run = simulate(presets.rtk(seed=5, duration_s=200.0))
    t_from = evaluation.scoring_start(run)
    oracle = evaluation.oracle_errors(run, t_from).rmse
    gps = evaluation.gps_errors(run, t_from).rmse
    # The float spells' decimetres are recognised and discounted: millimetres remain.
    assert 0.0 < oracle < 0.02 < gps


# --- the evaluation's measures -------------------------------------------------------------


def test_chi2_quantiles_and_band() -> None:
    # Exact values: chi2.ppf(0.025, 24) = 12.401, chi2.ppf(0.975, 24) = 39.364.
    assert evaluation.chi2_quantile(0.025, 24) == pytest.approx(12.401, rel=0.01)
    assert evaluation.chi2_quantile(0.975, 24) == pytest.approx(39.364, rel=0.01)
    lo, hi = evaluation.chi2_band(2, 12)
    assert lo == pytest.approx(12.401 / 12, rel=0.01) and hi == pytest.approx(39.364 / 12, rel=0.01)


def _poses_on_truth(run, offset: float) -> list[Pose]:
    t = run.truth.t
    x, y, yaw = run.truth_at(t)
    cov = (offset**2 + 1e-6, 0.0, 0.0, 0.0, offset**2 + 1e-6, 0.0, 0.0, 0.0, 1e-4)
    return [
        Pose(ti, 0.0, 0.0, xi + offset, yi, yi_, 0.0, cov, True, 0.0)
        for ti, xi, yi, yi_ in zip(t.tolist(), x.tolist(), y.tolist(), yaw.tolist(), strict=True)
    ]


def test_worst_window_and_nees_on_a_known_track() -> None:
    run = simulate(presets.nominal(seed=2, duration_s=150.0))
    t_from = evaluation.scoring_start(run)
    assert evaluation.worst_window(run, _poses_on_truth(run, 0.0), t_from) == 0.0
    far = evaluation.worst_window(run, _poses_on_truth(run, 20.0), t_from)
    assert far is not None and far > 3.0
    fr = evaluation.FilterRun(poses=_poses_on_truth(run, 2.0))
    c = evaluation.consistency(run, fr, t_from)
    # An error of exactly one sigma on one axis: NEES 1 (of 2 dof), heading NEES 0.
    assert c.nees_pos == pytest.approx(1.0, rel=1e-3) and c.nees_heading == 0.0
    assert c.nis_fix is None


def test_evaluate_scores_a_no_manoeuvre_run_with_the_new_columns() -> None:
    r = evaluate.evaluate_one("nocal_rmc", 3, 150.0, doc=False)
    assert r.scored_from_s >= 70.0 and r.calibration is None and r.doc is None
    assert r.consistency is not None and r.consistency.fixes > 30
    assert r.consistency.nis_fix is not None and r.consistency.nis_fix > 0
    assert r.worst_window is not None
    text = evaluate.robustness_table([r], ["nocal_rmc"]) + evaluate.per_seed([r])
    assert "NEESpos" in text and "w30" in text


def test_evaluate_options() -> None:
    assert evaluate.parse_seeds(["3000-3002", "7,9"]) == [3000, 3001, 3002, 7, 9]
    assert evaluate.parse_presets(["asymmetry,random", "rtk"]) == ["asymmetry", "random", "rtk"]
    worlds = evaluate.parse_presets(["worlds"])
    assert "random" in worlds and "nominal" not in worlds and len(worlds) == 13
    assert evaluate.parse_presets(["base", "rtk"])[-1] == "rtk"
    with pytest.raises(SystemExit, match="unknown preset"):
        evaluate.parse_presets(["nope"])
    run = simulate(presets.rtk(seed=5, duration_s=60.0))
    cfg = evaluate.operator_config(
        run, {"gps": {"uere_m": 3.0}}, {"gps": {"sigma_floor_m": 0.02, "uere_m": 9.0}}
    )
    assert cfg.robot.gps_offset_m == 0.3
    assert cfg.gps.delay_s == run.scenario.operator[0][2]
    assert cfg.gps.sigma_floor_m == 0.02 and cfg.gps.uere_m == 3.0  # --set wins


def test_sim_command_line_sets_the_new_error_sources() -> None:
    from msd700d.commands.cli import build_parser
    from msd700d.commands.sim import _scenario

    args = build_parser().parse_args(
        [
            "sim",
            "--scenario",
            "random",
            "--seed",
            "5",
            "--wheel-asymmetry",
            "0.03",
            "--slip",
            "0.5",
            "--yaw-rate-bias",
            "0.01",
            "--gps-wander-tau",
            "90",
        ]
    )
    sc = _scenario(args)
    assert sc.name == "random" and sc.gps.white_sigma_m == presets.random(5).gps.white_sigma_m
    assert sc.robot.wheel_asymmetry == 0.03 and sc.robot.slip_probability == 0.5
    assert sc.odo.yaw_rate_bias_rad_s == 0.01 and sc.gps.wander_tau_s == 90.0

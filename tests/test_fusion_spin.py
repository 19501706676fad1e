"""Spins in place: the heading widened by what a spin may have got wrong, the first
course after it taken while still turning, the heading found again by the course while
an encoder is dead, and a large heading correction that leaves the position alone."""

import math

import pytest
from conftest import make_cfg as _cfg
from conftest import make_fix as _fix

from msd700d import config
from msd700d.commands.replay import replay_frames
from msd700d.fusion import augmented
from msd700d.fusion.augmented import IK, IX, IYAW, PyAugmentedEkf
from msd700d.fusion.estimator import Estimator
from msd700d.fusion.spin_turn import SpinTurn
from msd700d.messages import WheelSpeeds
from msd700d.sim import evaluation, presets, simulate

L2 = 0.325


def _steps(st: SpinTurn, v: float, w: float, seconds: float, k_rel_var: float = 0.0) -> float:
    """Total variance added over ``seconds`` of 50 Hz samples at (v, w)."""
    dt = 0.02
    return sum(st.on_step(v, w, w * dt, lambda: k_rel_var) for _ in range(round(seconds / dt)))


def test_a_spin_adds_its_fraction_of_the_turn_and_an_arc_nothing():
    st = SpinTurn(0.2, L2)
    added = _steps(st, 0.0, 1.0, math.pi / 2)  # 90° on the spot
    assert st.spins == 1 and st.pending
    # Added in 3° steps: all of (0.2 x 90°)² but the last step's share.
    assert (0.2 * math.radians(87.0)) ** 2 <= added <= (0.2 * math.pi / 2) ** 2 + 1e-12
    st2 = SpinTurn(0.2, L2)
    # An arc of 2 m radius at 0.6 m/s turns as fast, but is driven: nothing.
    assert _steps(st2, 0.6, 0.3, 5.0) == 0.0 and not st2.pending
    # A pivot on one track (v = w L/2) is not a spin either.
    assert _steps(SpinTurn(0.2, L2), 0.5 * L2, 1.0, 2.0) == 0.0


def test_a_spin_adds_only_what_the_yaw_rate_scale_does_not_cover():
    # k not learnt (relative sigma 0.25 > 0.2): its own correlated uncertainty is wider.
    st = SpinTurn(0.2, L2)
    assert _steps(st, 0.0, 1.0, 1.5, k_rel_var=0.25**2) == 0.0
    assert st.pending  # still a spin for the course after it
    # k known to 10 %: (0.2² - 0.1²) of the turn².
    added = _steps(SpinTurn(0.2, L2), 0.0, 1.0, math.pi / 2, k_rel_var=0.01)
    assert added == pytest.approx((0.04 - 0.01) * (math.pi / 2) ** 2, rel=0.08)


def test_two_spins_are_widened_apart_and_a_drive_between_ends_the_first():
    st = SpinTurn(0.2, L2)
    a = _steps(st, 0.0, 1.0, 1.0)
    _steps(st, 0.8, 0.0, 1.0)
    b = _steps(st, 0.0, -1.0, 1.0)
    assert st.spins == 2
    # Each its own (0.2 x 1 rad)², not (0.2 x 2 rad)² for one long turn.
    assert a == pytest.approx(b) and a + b < (0.2 * 2.0) ** 2 / 2


def _spun(frac: float) -> Estimator:
    """A robot whose k is known (sigma 0.02), standing, then a 90° spin; the noise set
    before the calibration made as good as the one after (a calibrated robot's)."""
    est = Estimator(
        _cfg(
            filter={
                "spin_turn_sigma_frac": frac,
                "yaw_rate_scale_sigma": 0.02,
                "initial_heading_sigma_deg": 3.0,
            },
            noise__before={
                "wheel_sigma_mps": 0.003,
                "wheel_sigma_frac": 0.005,
                "yaw_rate_density": 1e-5,
                "yaw_rate_frac": 0.03,
            },
        )
    )
    est.handle(_fix(0.0, 0.0, 0.0))
    est.handle(WheelSpeeds(0.0, 0.0, 0.0, None))
    est._last_course_t = 0.0  # a receiver with a course (the widening wants one)
    rate, w = 50, 1.0
    dv = 0.5 * w * L2
    for i in range(1, round(math.pi / 2 * rate) + 1):
        est.handle(WheelSpeeds(i / rate, -dv, dv, 1.0 / rate))
    return est


def test_the_heading_after_a_spin_carries_the_spins_uncertainty():
    sigma_off = math.degrees(math.sqrt(_spun(0.0).ekf.cov3()[8]))
    est = _spun(0.2)
    sigma_on = math.degrees(math.sqrt(est.ekf.cov3()[8]))
    assert sigma_off < 6.0  # the after-calibration set alone: a few degrees
    assert sigma_on > math.hypot(sigma_off, 0.9 * 0.2 * 90.0)
    assert est.stats["spin_widened_steps"] > 20
    # The widening is an event of the history: a rewind to before it repeats it.
    assert sum(1 for e in est.history.events_after(0.0) if e.kind == "yvar") > 0


@pytest.mark.parametrize("core", [PyAugmentedEkf, augmented.AugmentedEkf])
def test_a_consider_update_moves_the_heading_and_k_but_not_the_position(core):
    ekf = core(L2, 0.0, augmented.AugmentedNoise(0.003, 0.005, 1e-5, 0.03, 0.1))
    ekf.reset([1.0, 2.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.8, 0.06, 0.001, 1, 1, 1e-4])
    P = ekf.P
    P[IX, IYAW] = P[IYAW, IX] = 0.5  # a drive under an uncertain heading correlates them
    P[IK, IYAW] = P[IYAW, IK] = 0.2  # so does a spin with k not known
    ekf.P = P
    assert ekf.update_yaw_consider(1.2, 0.01, 16.0)
    assert (ekf.x, ekf.y) == (1.0, 2.0)
    assert ekf.yaw == pytest.approx(1.2 * 0.8 / 0.81)
    assert ekf.s[IK] == pytest.approx(1.0 + 0.2 * 1.2 / 0.81)  # the turn's error taught k
    assert ekf.P[IX, IX] == pytest.approx(1.0)  # the position's variance kept too
    assert not ekf.update_yaw_consider(ekf.yaw + 2.0, 1e-4, 16.0)  # gated


def _heading_rmse(name: str, seed: int, duration: float, **heading_aiding: float):
    run = simulate(presets.preset(name, seed=seed, duration_s=duration))
    cfg = config.from_dict({"datum": run.datum_section(), "heading_aiding": heading_aiding})
    res = replay_frames(run.frames, cfg, keep=True)
    t_from = evaluation.scoring_start(run)
    return evaluation.pose_errors("fused", run, res.poses, t_from).heading_rmse_deg, res


def test_the_course_driving_off_from_a_first_spin_is_taken_while_still_turning():
    """skid_2_0, seed 7000: the first spin after the calibration, 180° with k = 1 against
    a true 0.5, leaves the heading ~95° off; the epoch that first sees the robot drive
    off has it at 0.28 m/s by the odometry, turning at 1 rad/s. Waiting for the next
    epoch held the heading 95° off for a second more."""
    off, _ = _heading_rmse("skid_2_0", 7000, 120.0, spin_exit_course_ratio=0.0)
    on, res = _heading_rmse("skid_2_0", 7000, 120.0)
    assert res.estimator["counters"]["course_spin_exit"] >= 1
    assert off > 14.0 and on < off - 2.5


def test_a_slide_in_a_spin_is_corrected_by_the_first_course_after_it():
    """slip, seed 7009: two spins that slid by 17° and 37° while k was known; at the
    odometry's few degrees the courses after them were gated out until the heading
    watch reset it, 54° off for 7 s."""
    run = simulate(presets.preset("slip", seed=7009, duration_s=300.0))
    t_from = evaluation.scoring_start(run)
    rmse = {}
    for frac in (0.0, 0.2):
        cfg = config.from_dict(
            {"datum": run.datum_section(), "filter": {"spin_turn_sigma_frac": frac}}
        )
        res = replay_frames(run.frames, cfg, keep=True)
        rmse[frac] = evaluation.pose_errors("fused", run, res.poses, t_from).heading_rmse_deg
    assert rmse[0.2] < 8.0 and rmse[0.2] < rmse[0.0] - 1.5  # 9.3 -> 7.3°


def test_config_rejects_a_negative_spin_fraction():
    with pytest.raises(config.ConfigError, match="spin_turn_sigma_frac"):
        config.from_dict({"filter": {"spin_turn_sigma_frac": -0.1}})
    with pytest.raises(config.ConfigError, match="spin_exit_max_yaw_rate_rad_s"):
        config.from_dict({"heading_aiding": {"spin_exit_max_yaw_rate_rad_s": 0.0}})


def test_a_lost_heading_on_a_dead_encoder_is_found_by_the_course_at_the_receivers_speed():
    """broken_encoder, seed 5002: a spin while the left side reads zero, a stop, and the
    heading lost (sigma > 300°) when the robot drives off at 0.4 m/s; the fallback's
    speed is the fixes' velocity along that lost heading (0.05-0.09 m/s), so the courses
    were refused as too slow until one happened to line up."""
    run = simulate(presets.preset("broken_encoder", seed=5002, duration_s=300.0))
    t_from = evaluation.scoring_start(run)
    rmse, exits = {}, {}
    for ratio in (0.0, 1.5):
        cfg = config.from_dict(
            {"datum": run.datum_section(), "heading_aiding": {"spin_exit_course_ratio": ratio}}
        )
        res = replay_frames(run.frames, cfg, keep=True)
        rmse[ratio] = evaluation.pose_errors("fused", run, res.poses, t_from).heading_rmse_deg
        est = res.pipeline.estimator
        exits[ratio] = (est.stats["course_spin_exit"], est.stats["course_at_receiver_speed"])
    assert exits[0.0] == (0, 0) and min(exits[1.5]) >= 1
    assert rmse[1.5] < rmse[0.0] - 0.3  # 14.6 -> 14.2°: two seconds of 110° fewer

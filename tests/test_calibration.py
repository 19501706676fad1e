"""A→B heading calibration: every quadrant, arcs, antenna offset, refusals."""

import math

import numpy as np
import pytest

from msd700d.fusion.calibration import Calibration, CalibrationError, CalState
from msd700d.fusion.motion import wrap_angle


def _drive(
    cal,
    yaw_a,
    dyaw,
    length,
    l1=0.0,
    noise=0.0,
    n=10,
    seed=0,
    odo_dyaw=None,
    moving_noise=None,
    sigma=None,
):
    """Robot at A with heading yaw_a drives an arc turning dyaw over `length` m to B.

    ``odo_dyaw``: the turn the odometry reports (default: the true one);
    ``moving_noise``: send a fix (with this noise) at each step of the drive, else none;
    ``sigma``: the sigma every fix comes with (an RTK receiver's GST), else none.
    """
    rng = np.random.default_rng(seed)
    ax, ay = 100.0, -50.0
    # Chord of an arc: direction yaw_a + dyaw/2, length from the arc length.
    chord = length if dyaw == 0 else length * math.sin(dyaw / 2) / (dyaw / 2)
    bx = ax + chord * math.cos(yaw_a + dyaw / 2)
    by = ay + chord * math.sin(yaw_a + dyaw / 2)
    yaw_b = yaw_a + dyaw
    cal.step("a")
    for _ in range(n):
        cal.on_fix(
            ax + l1 * math.cos(yaw_a) + rng.normal(0, noise),
            ay + l1 * math.sin(yaw_a) + rng.normal(0, noise),
            sigma,
        )
    cal.step("move")
    odo = dyaw if odo_dyaw is None else odo_dyaw
    for i in range(1, 101):
        cal.on_motion(odo / 100, length / 100)
        if moving_noise is not None and i % 3 == 0:
            psi = dyaw * i / 100  # the true arc, by its turn so far
            s = length * i / 100
            c = s if psi == 0 else s * math.sin(psi / 2) / (psi / 2)
            cal.on_fix(
                ax + c * math.cos(yaw_a + psi / 2) + rng.normal(0, moving_noise),
                ay + c * math.sin(yaw_a + psi / 2) + rng.normal(0, moving_noise),
                sigma,
            )
    cal.step("b")
    for _ in range(n):
        cal.on_fix(
            bx + l1 * math.cos(yaw_b) + rng.normal(0, noise),
            by + l1 * math.sin(yaw_b) + rng.normal(0, noise),
            sigma,
        )
    return yaw_b


@pytest.mark.parametrize("heading_deg", [10, 80, 100, 170, 190, 260, 280, 350, 0, 90, 180, 270])
def test_every_quadrant(heading_deg):
    """The document's slope-and-sign logic fails in two quadrants; atan2 must not."""
    cal = Calibration(min_fixes=5, min_baseline_m=5.0)
    yaw_a = wrap_angle(math.radians(90 - heading_deg))
    yaw_b = _drive(cal, yaw_a, 0.0, 20.0)
    r = cal.finish()
    assert wrap_angle(r.yaw - yaw_b) == pytest.approx(0.0, abs=1e-9)
    assert cal.state is CalState.IDLE


@pytest.mark.parametrize("dyaw_deg", [-30, -10, 5, 25])
@pytest.mark.parametrize("yaw_deg", [-135, -45, 45, 135])
def test_arc_correction(yaw_deg, dyaw_deg):
    cal = Calibration(min_fixes=5, min_baseline_m=5.0)
    yaw_b = _drive(cal, math.radians(yaw_deg), math.radians(dyaw_deg), 20.0)
    r = cal.finish()
    assert wrap_angle(r.yaw - yaw_b) == pytest.approx(0.0, abs=1e-9)
    assert math.degrees(r.dyaw) == pytest.approx(dyaw_deg)


@pytest.mark.parametrize("dyaw_deg", [-20, 0, 20])
def test_antenna_ahead_of_axle_on_an_arc(dyaw_deg):
    cal = Calibration(min_fixes=5, min_baseline_m=5.0, gps_offset_m=0.5)
    yaw_b = _drive(cal, 0.7, math.radians(dyaw_deg), 8.0, l1=0.5)
    r = cal.finish()
    assert wrap_angle(r.yaw - yaw_b) == pytest.approx(0.0, abs=1e-9)


def test_noisy_fixes_give_a_sigma_that_covers_the_error():
    errors, sigmas = [], []
    for seed in range(200):
        cal = Calibration(min_fixes=5, min_baseline_m=5.0, gps_sigma_m=0.1, asymmetry_sigma=0.0)
        yaw_b = _drive(cal, 1.0, 0.1, 20.0, noise=1.0, n=20, seed=seed)
        r = cal.finish()
        errors.append(wrap_angle(r.yaw - yaw_b))
        sigmas.append(r.sigma_yaw)
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    # A 20 m baseline with 1 m noise averaged over 20 fixes: ~0.01 rad.
    assert 0.5 < rms / (sum(sigmas) / len(sigmas)) < 1.5


def test_refuses_too_few_fixes_and_short_baseline():
    cal = Calibration(min_fixes=5, min_baseline_m=5.0)
    cal.step("a")
    for _ in range(3):
        cal.on_fix(0.0, 0.0)
    with pytest.raises(CalibrationError, match="only 3 fixes at A, need at least 5"):
        cal.step("move")
    assert cal.state is CalState.AT_A
    for _ in range(3):
        cal.on_fix(0.0, 0.0)
    cal.step("move")
    cal.step("b")
    for _ in range(6):
        cal.on_fix(3.0, 0.0)
    with pytest.raises(CalibrationError, match=r"baseline A→B is 3.00 m, below the minimum 5 m"):
        cal.finish()
    assert cal.state is CalState.AT_B  # refusal changes nothing: drive on and retry


def test_order_is_enforced_and_abort_resets():
    cal = Calibration()
    with pytest.raises(CalibrationError, match="'move' needs state at_a"):
        cal.step("move")
    with pytest.raises(CalibrationError, match="'finish' needs state at_b"):
        cal.finish()
    cal.step("a")
    cal.on_fix(1.0, 1.0)
    cal.step("abort")
    assert cal.state is CalState.IDLE and cal.a.n == 0


@pytest.mark.parametrize("dyaw_deg", [0, 20])
def test_fix_track_agreeing_with_the_odometry_is_fused(dyaw_deg):
    """Straight or on an arc: the track's turn agrees with the odometry's, both are used."""
    cal = Calibration(min_fixes=5, min_baseline_m=5.0, gps_sigma_m=1.0)
    yaw_b = _drive(cal, 0.3, math.radians(dyaw_deg), 20.0, noise=0.3, moving_noise=0.3)
    r = cal.finish()
    assert r.dyaw_source == "odometry+track"
    assert math.degrees(r.track_dyaw) == pytest.approx(
        dyaw_deg, abs=3 * math.degrees(r.track_dyaw_sigma)
    )
    assert r.implied_asymmetry is None
    assert abs(wrap_angle(r.yaw - yaw_b)) < 2 * r.sigma_yaw


@pytest.mark.parametrize("dyaw_deg", [0, 25])
def test_odometry_turn_disagreeing_with_the_track_is_not_used(dyaw_deg):
    """A left/right asymmetry: the odometry says -74° over 20 m; the fixes say otherwise.
    The track's turn is used, the asymmetry that explains the difference is reported,
    and the sigma covers the error."""
    # A robot believed nearly symmetric (0.3 %): the -74° cannot be explained as noise.
    cal = Calibration(min_fixes=5, min_baseline_m=5.0, gps_sigma_m=0.5, asymmetry_sigma=0.003)
    true = math.radians(dyaw_deg)
    yaw_b = _drive(
        cal, -2.0, true, 20.0, noise=0.3, n=20, odo_dyaw=math.radians(-74), moving_noise=0.3
    )
    r = cal.finish()
    assert r.dyaw_source == "track"
    assert math.degrees(r.dyaw) == pytest.approx(-74)  # what the odometry said, reported
    err = abs(wrap_angle(r.yaw - yaw_b))
    assert err < 2 * r.sigma_yaw and math.degrees(err) < 5.0
    # (odo − true) turn = asymmetry × distance / L2.
    want = (math.radians(-74) - true) * 0.325 / 20.0
    assert r.implied_asymmetry == pytest.approx(want, abs=3 * r.implied_asymmetry_sigma)
    assert r.implied_asymmetry_sigma < 0.25 * abs(want)


def test_disagreement_with_a_track_too_noisy_to_use_is_refused():
    cal = Calibration(min_fixes=5, min_baseline_m=5.0, gps_sigma_m=0.5, max_sigma_deg=3.0)
    _drive(cal, 0.5, 0.0, 8.0, noise=0.3, odo_dyaw=math.radians(120), moving_noise=0.3)
    with pytest.raises(CalibrationError, match="disagrees with the fix track"):
        cal.finish()
    assert cal.state is CalState.AT_B  # refused: nothing changed


def test_rtk_fixes_give_a_centimetre_grade_sigma_that_covers_the_error():
    """Fixes that come with a centimetre sigma give a heading to a fraction of a degree,
    and that sigma still covers the true error."""
    covered, sigmas = 0, []
    for seed in range(40):
        cal = Calibration(gps_sigma_m=2.5, gps_offset_m=0.3)
        yaw_b = _drive(
            cal,
            0.7,
            math.radians(3.0),
            20.0,
            l1=0.3,
            noise=0.015,
            n=25,
            seed=seed,
            moving_noise=0.015,
            sigma=0.015,
        )
        res = cal.finish()
        sigmas.append(math.degrees(res.sigma_yaw))
        covered += abs(wrap_angle(res.yaw - yaw_b)) <= 2.0 * res.sigma_yaw
    assert max(sigmas) < 0.5  # against ±15° with the consumer receiver's 2.5 m
    assert covered >= 36  # ≥ 90 % within 2 sigma


def test_one_fix_without_a_sigma_keeps_the_configured_one():
    cal = Calibration(gps_sigma_m=2.5)
    cal.step("a")
    cal.on_fix(0.0, 0.0)  # no GST
    for _ in range(9):
        cal.on_fix(0.0, 0.0, 0.015)
    cal.step("move")
    cal.on_motion(0.0, 20.0)
    cal.step("b")
    for _ in range(10):
        cal.on_fix(20.0, 0.0, 0.015)
    assert math.degrees(cal.finish().sigma_yaw) > 5.0

"""A→B heading calibration: every quadrant, arcs, antenna offset, refusals."""

import math

import numpy as np
import pytest

from msd700d.fusion.calibration import Calibration, CalibrationError, CalState
from msd700d.fusion.motion import wrap_angle


def _drive(cal, yaw_a, dyaw, length, l1=0.0, noise=0.0, n=10, seed=0):
    """Robot at A with heading yaw_a drives an arc turning dyaw over `length` m to B."""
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
        )
    cal.step("move")
    for _ in range(100):
        cal.on_motion(dyaw / 100, length / 100)
        cal.on_fix(0.0, 0.0)  # fixes while moving are not collected
    cal.step("b")
    for _ in range(n):
        cal.on_fix(
            bx + l1 * math.cos(yaw_b) + rng.normal(0, noise),
            by + l1 * math.sin(yaw_b) + rng.normal(0, noise),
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
        cal = Calibration(min_fixes=5, min_baseline_m=5.0, gps_sigma_m=0.1)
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

"""Kinematics and Jacobians of the arc motion, and the fast core against the readable one."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d.fusion import motion
from msd700d.fusion.augmented import AugmentedEkf, AugmentedNoise

L2 = 0.325


def test_straight_line_keeps_heading():
    x, y, yaw = motion.predict_state(1.0, 2.0, math.radians(30), 0.8, 0.0, 0.5)
    assert yaw == pytest.approx(math.radians(30))
    assert x == pytest.approx(1.0 + 0.4 * math.cos(math.radians(30)))
    assert y == pytest.approx(2.0 + 0.4 * math.sin(math.radians(30)))


def test_arc_matches_the_documents_local_frame_form():
    # Document eq. 2: Δx_l = R sin Δθ, Δy_l = R (1 − cos Δθ), rotated by θ (eq. 4).
    v, w, dt, yaw = 0.7, 0.9, 0.4, 2.5
    r = v / w
    dth = w * dt
    dxl, dyl = r * math.sin(dth), r * (1 - math.cos(dth))
    ex = dxl * math.cos(yaw) - dyl * math.sin(yaw)
    ey = dxl * math.sin(yaw) + dyl * math.cos(yaw)
    x, y, yaw2 = motion.predict_state(0.0, 0.0, yaw, v, w, dt)
    assert (x, y) == pytest.approx((ex, ey), abs=1e-12)
    assert yaw2 == pytest.approx(motion.wrap_angle(yaw + dth))


def test_spin_in_place_does_not_translate():
    v, w = motion.body_rates(-0.3, 0.3, L2)
    assert v == 0.0
    x, y, yaw = motion.predict_state(5.0, -1.0, 0.0, v, w, 0.1)
    assert (x, y) == (5.0, -1.0)
    assert yaw == pytest.approx(0.6 / L2 * 0.1)


@pytest.mark.parametrize("w", [1e-3, 1e-6, 1e-9, 1e-12, 1e-300, -1e-9])
def test_continuous_as_w_goes_to_zero(w):
    x0, y0, _ = motion.predict_state(0, 0, 0.3, 1.0, 0.0, 0.1)
    x, y, _ = motion.predict_state(0, 0, 0.3, 1.0, w, 0.1)
    assert math.isfinite(x) and math.isfinite(y)
    assert abs(x - x0) < abs(w) * 0.1 + 1e-15
    assert abs(y - y0) < abs(w) * 0.1 + 1e-15


def test_wrap_angle_range():
    assert motion.wrap_angle(math.pi) == math.pi
    assert motion.wrap_angle(-math.pi) == math.pi
    assert motion.wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert motion.wrap_angle(-0.5) == -0.5
    for a in [-10.0, -3.2, 3.2, 7.0, 100.0]:
        r = motion.wrap_angle(a)
        assert -math.pi < r <= math.pi
        assert math.cos(r) == pytest.approx(math.cos(a))


def test_bandpass():
    assert motion.bandpass_yaw_rate(0.5, 0.6, 2.36, 0.3) == pytest.approx(0.15)
    assert motion.bandpass_yaw_rate(-3.0, 0.6, 2.36, 0.3) == pytest.approx(-0.9)
    assert motion.bandpass_yaw_rate(1.0, 0.6, 2.36, 0.3) == 1.0


def _fd_jacobian(fun, args, idx, eps=1e-6):
    cols = []
    for i in idx:
        hi = list(args)
        lo = list(args)
        hi[i] += eps
        lo[i] -= eps
        fh, fl = fun(*hi), fun(*lo)
        col = [(a - b) / (2 * eps) for a, b in zip(fh, fl, strict=True)]
        col[2] = motion.wrap_angle(fh[2] - fl[2]) / (2 * eps)
        cols.append(col)
    return [[cols[j][i] for j in range(len(idx))] for i in range(3)]


states = st.tuples(
    st.floats(-50, 50),
    st.floats(-50, 50),
    st.floats(-3.1, 3.1),
    st.floats(-2, 2),
    st.one_of(st.floats(-4, 4), st.just(0.0), st.floats(-1e-7, 1e-7)),
    st.floats(0.005, 0.5),
)


@settings(max_examples=300, deadline=None)
@given(states)
def test_state_jacobian_matches_finite_differences(s):
    x, y, yaw, v, w, dt = s
    f = motion.state_jacobian(yaw, v, w, dt)
    fd = _fd_jacobian(
        lambda a, b, c: motion.predict_state(a, b, c, v, w, dt), (x, y, yaw), (0, 1, 2)
    )
    for i in range(3):
        for j in range(3):
            assert f[i][j] == pytest.approx(fd[i][j], abs=1e-6)


@settings(max_examples=300, deadline=None)
@given(states)
def test_input_jacobian_matches_finite_differences(s):
    x, y, yaw, v, w, dt = s
    g = motion.input_jacobian(yaw, v, w, dt)
    fd = _fd_jacobian(lambda vv, ww: motion.predict_state(x, y, yaw, vv, ww, dt), (v, w), (0, 1))
    for i in range(3):
        for j in range(2):
            assert g[i][j] == pytest.approx(fd[i][j], abs=1e-6)


def test_wheel_noise_scales_with_dt():
    """Heading variance after 1 s must not depend on the odometry rate (unlike the document)."""
    noise = AugmentedNoise(0.03, 0.05, 0.001, 0.1, 0.1)

    def growth(rate: int, document: bool) -> float:
        e = AugmentedEkf(L2, 0.0, noise, document_noise=document)
        e.reset([0, 0, 0, 1, 1, 0, 0, 0], [1, 1, 0.01, 0, 0, 0, 0, 0])
        for _ in range(rate):
            e.predict(0.5, 0.2, 1.0 / rate, 0.5 - 0.2 * L2 / 2, 0.5 + 0.2 * L2 / 2)
        return float(e.P[2, 2]) - 0.01

    assert growth(10, False) == pytest.approx(growth(100, False), rel=1e-9)
    # The document's Q, kept as an option, adds its heading term per step whatever dt is.
    assert growth(100, True) == pytest.approx(10 * growth(10, True))

"""The estimator's 7-state filter: Jacobians against finite differences, the fast predict
against the readable model, and FilterPy's ExtendedKalmanFilter as an oracle."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d.fusion import augmented, motion
from msd700d.fusion.augmented import AugmentedEkf, AugmentedNoise

filterpy_ekf = pytest.importorskip("filterpy.kalman")

L2, L1, TAU = 0.325, 0.35, 30.0
NOISE = AugmentedNoise(0.03, 0.05, 0.002, 0.15, 0.1)


def _fd(fun, s, eps=1e-6):
    """Central differences of fun(list) -> list over every entry of s (angles wrapped)."""
    cols = []
    for j in range(len(s)):
        hi, lo = list(s), list(s)
        hi[j] += eps
        lo[j] -= eps
        fh, fl = fun(hi), fun(lo)
        cols.append([(a - b) / (2 * eps) for a, b in zip(fh, fl, strict=True)])
        if len(fh) >= 3:
            cols[-1][2] = motion.wrap_angle(fh[2] - fl[2]) / (2 * eps)
    return [[cols[j][i] for j in range(len(s))] for i in range(len(cols[0]))]


aug_states = st.tuples(
    st.floats(-3.1, 3.1),  # yaw
    st.floats(0.4, 1.3),  # k
    st.floats(0.8, 1.2),  # c
    st.floats(-2, 2),  # v_odo
    st.one_of(st.floats(-4, 4), st.just(0.0), st.floats(-1e-7, 1e-7)),  # w_odo
    st.floats(0.005, 0.5),  # dt
)


@settings(max_examples=300, deadline=None)
@given(aug_states)
def test_augmented_jacobians_match_finite_differences(p):
    yaw, k, c, v, w, dt = p
    s = [1.0, -2.0, yaw, k, c, 0.7, -0.4]
    f, g = motion.augmented_jacobians(s, v, w, dt, TAU)
    fd = _fd(lambda ss: motion.predict_augmented(ss, v, w, dt, TAU), s)
    for i in range(7):
        for j in range(7):
            assert f[i][j] == pytest.approx(fd[i][j], abs=1e-6), (i, j)
    fdg = _fd(lambda u: motion.predict_augmented(s, u[0], u[1], dt, TAU), [v, w])
    for i in range(7):
        for j in range(2):
            assert g[i][j] == pytest.approx(fdg[i][j], abs=1e-6), (i, j)


@settings(max_examples=200, deadline=None)
@given(aug_states)
def test_measurement_jacobians_match_finite_differences(p):
    yaw, k, c, v, w, _dt = p
    s = [1.0, -2.0, yaw, k, c, 0.7, -0.4]
    _h, hj = motion.gps_measurement(s, L1)
    fd = _fd(lambda ss: motion.gps_measurement(ss, L1)[0] + [0.0], s)  # pad: no angle row
    for i in range(2):
        for j in range(7):
            assert hj[i][j] == pytest.approx(fd[i][j], abs=1e-6)
    if abs(v) > 0.05:
        _hc, row = motion.course_measurement(s, L1, v, w)

        def course(ss):
            return [motion.course_measurement(ss, L1, v, w)[0]]

        for j in range(7):
            hi, lo = list(s), list(s)
            hi[j] += 1e-6
            lo[j] -= 1e-6
            d = motion.wrap_angle(course(hi)[0] - course(lo)[0]) / 2e-6
            assert row[j] == pytest.approx(d, abs=1e-5)


def _reference_q(s, vl, vr, dt, n):
    v, w = motion.body_rates(vl, vr, L2)
    _f, g = motion.augmented_jacobians(s, v, w, dt, TAU)
    sv, svw, sw = motion.wheel_input_covariance(
        vl, vr, L2, dt, n.wheel_sigma_mps, n.wheel_sigma_frac, n.yaw_rate_density, n.yaw_rate_frac
    )
    g = np.array(g)
    return g @ np.array([[sv, svw], [svw, sw]]) @ g.T


K_DENS, C_DENS, BIAS_VAR = 2e-4, 1e-5, 3.0


def _slow_q(dt):
    q = np.zeros((7, 7))
    phi = math.exp(-dt / TAU)
    q[3, 3] = K_DENS * dt
    q[4, 4] = C_DENS * dt
    q[5, 5] = q[6, 6] = BIAS_VAR * (1 - phi * phi)
    return q


class AugmentedReference(filterpy_ekf.ExtendedKalmanFilter):
    """FilterPy's EKF with the readable augmented motion as its state transition."""

    def predict_x(self, u=None):
        v, w, dt = u
        self.x = np.array([motion.predict_augmented(list(self.x[:, 0]), v, w, dt, TAU)]).T


def _hx(x):
    return np.array([motion.gps_measurement(list(x[:, 0]), L1)[0]]).T


def _hj(x):
    return np.array(motion.gps_measurement(list(x[:, 0]), L1)[1])


def _angle_residual(a, b):
    d = a - b
    d[0, 0] = motion.wrap_angle(d[0, 0])
    return d


def test_core_matches_filterpy_over_thousands_of_steps(monkeypatch):
    # The scale clamps are a guard outside the EKF's algebra; FilterPy has none.
    monkeypatch.setattr(augmented, "K_RANGE", (-math.inf, math.inf))
    monkeypatch.setattr(augmented, "C_RANGE", (-math.inf, math.inf))
    rng = np.random.default_rng(5)
    core = AugmentedEkf(L2, L1, NOISE, tau_b=TAU, k_density=K_DENS, c_density=C_DENS)
    core.bias_var = BIAS_VAR
    s0 = [3.0, -2.0, 1.0, 0.9, 1.02, 0.5, -0.3]
    var0 = [4.0, 4.0, 0.5, 0.04, 0.001, 2.0, 2.0]
    core.reset(s0, var0)
    ref = AugmentedReference(dim_x=7, dim_z=2)
    ref.x = np.array([s0]).T
    ref.P = np.diag(var0)
    vl = vr = 0.0
    n_course = 0
    for k in range(4000):
        if k % 200 == 0:  # a new manoeuvre: straight, arc, spin or stop
            kind = rng.integers(4)
            base = rng.uniform(-1.0, 1.0)
            turn = rng.uniform(-0.3, 0.3)
            vl, vr = [(base, base), (base - turn, base + turn), (-turn, turn), (0.0, 0.0)][kind]
        dt = float(rng.uniform(0.005, 0.05))
        wl = vl + rng.normal(0, 0.02)
        wr = vr + rng.normal(0, 0.02)
        v, w = motion.body_rates(wl, wr, L2)
        s = list(ref.x[:, 0])
        f, _g = motion.augmented_jacobians(s, v, w, dt, TAU)
        ref.F = np.array(f)
        ref.Q = _reference_q(s, wl, wr, dt, NOISE) + _slow_q(dt)
        ref.predict(u=(v, w, dt))
        core.predict(v, w, dt, wl, wr)
        if k % 10 == 9:
            z = np.array([[core.x + rng.normal(0, 1.5)], [core.y + rng.normal(0, 1.5)]])
            r = 1.2**2
            assert core.update_position(float(z[0, 0]), float(z[1, 0]), r)
            ref.update(z, _hj, _hx, R=np.eye(2) * r)
            assert core.innovation[0] == pytest.approx(ref.y[0, 0], abs=1e-9)
        if k % 25 == 12 and abs(v) > 0.2:
            n_course += 1
            z = motion.wrap_angle(core.yaw + rng.normal(0, 0.05))
            r = 0.05**2

            def hc(x, v=v, w=w):
                return np.array([[motion.course_measurement(list(x[:, 0]), L1, v, w)[0]]])

            def hcj(x, v=v, w=w):
                return np.array([motion.course_measurement(list(x[:, 0]), L1, v, w)[1]])

            core.update_course(z, r, v, w)
            ref.update(np.array([[z]]), hcj, hc, R=np.array([[r]]), residual=_angle_residual)
            ref.x[2, 0] = motion.wrap_angle(ref.x[2, 0])
        for i in (0, 1, 3, 4, 5, 6):
            assert core.s[i] == pytest.approx(ref.x[i, 0], abs=1e-9), (k, i)
        assert motion.wrap_angle(core.yaw - ref.x[2, 0]) == pytest.approx(0.0, abs=1e-9)
        assert np.allclose(core.P, ref.P, rtol=1e-9, atol=1e-12), k
    assert n_course > 30


def test_document_noise_option_still_matches_the_document_q():
    core = AugmentedEkf(L2, 0.0, NOISE, document_noise=True, tau_b=TAU)
    core.reset([0, 0, 0, 1, 1, 0, 0], [1, 1, 0.01, 0, 0, 0, 0])
    core.predict(0.0, 0.0, 0.02, 0.0, 0.0)
    q = motion.document_process_noise(NOISE.document_sigma, L2, 0.02)
    assert core.P[0, 0] == pytest.approx(1 + q[0])
    assert core.P[2, 2] == pytest.approx(0.01 + q[2])


def test_gate_rejects_without_touching_the_state():
    core = AugmentedEkf(L2, L1, NOISE, tau_b=TAU)
    core.reset([0, 0, 0, 1, 1, 0, 0], [1, 1, 0.01, 0.01, 0.001, 1, 1])
    before = core.copy_state()
    assert not core.update_position(30.0, 0.0, 1.0, gate=13.8)
    assert core.nis > 13.8
    assert core.copy_state() == before
    assert core.update_position(1.0, 0.0, 1.0, gate=13.8)
    assert 0 < core.x < 1.0


def test_scales_are_clamped_to_physical_values():
    core = AugmentedEkf(L2, 0.0, NOISE, tau_b=TAU)
    core.reset([0, 0, 0, 1, 1, 0, 0], [1, 1, 1.0, 100.0, 100.0, 1, 1])
    P = core.P
    P[2, 3] = P[3, 2] = 9.0  # k tightly tied to the heading
    core.P = P
    core.update_yaw(3.0, 1e-4)
    assert augmented.K_RANGE[0] <= core.s[3] <= augmented.K_RANGE[1]


def test_a_fix_can_leave_the_heading_alone():
    """With course aiding on, fixes are Schmidt updates for yaw and k: those keep their
    value, and the Joseph form keeps the covariance a valid (PSD) one for that gain."""
    core = AugmentedEkf(L2, L1, NOISE, tau_b=TAU)
    core.reset([0, 0, 0.3, 1, 1, 0, 0], [1, 1, 0.05, 0.01, 0.001, 2, 2])
    for _ in range(100):
        core.predict(1.0, 0.1, 0.02, 0.98, 1.02)
    yaw, k = core.yaw, core.s[3]
    assert core.update_position(core.x + 2.0, core.y - 1.0, 1.0, heading_from_position=False)
    assert core.yaw == yaw and core.s[3] == k
    assert np.linalg.eigvalsh(core.P).min() > -1e-12
    assert core.update_position(core.x + 2.0, core.y - 1.0, 1.0)
    assert core.yaw != yaw

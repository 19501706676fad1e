"""The estimator's 7-state filter: Jacobians against finite differences, both cores (the
compiled one and the pure-Python one) against FilterPy's ExtendedKalmanFilter driven with
the readable model, and against each other."""

import math
import shutil
import sysconfig
from pathlib import Path

import numpy as np
import pytest
from conftest import memory_growth
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d.fusion import _generated as gen
from msd700d.fusion import augmented, motion
from msd700d.fusion.augmented import AugmentedNoise, PyAugmentedEkf

filterpy_ekf = pytest.importorskip("filterpy.kalman")

CORES = [pytest.param(PyAugmentedEkf, id="python")]
if augmented.IMPLEMENTATION == "c":
    CORES.append(pytest.param(augmented.CAugmentedEkf, id="c"))


@pytest.fixture(params=CORES)
def Ekf(request):
    """Each filter core in turn."""
    return request.param


@pytest.mark.skipif(
    (shutil.which("cc") is None and shutil.which("gcc") is None)
    or not (Path(sysconfig.get_paths()["include"]) / "Python.h").exists(),
    reason="no C compiler or no Python headers: the install fell back to the Python core",
)
def test_the_compiled_core_is_built():
    """Where there is a compiler the install builds the extension (the pure-Python core is
    only the fallback for a machine without one), so the daemon runs the fast one."""
    assert augmented.IMPLEMENTATION == "c"
    assert augmented.AugmentedEkf is augmented.CAugmentedEkf


L2, L1, TAU = 0.325, 0.35, 30.0
N = gen.N


def _predict(s, v, w, dt):
    """The generated transition f with its yaw wrapped."""
    out = gen.transition(s, v, w, dt, TAU, L2)[0]
    out[2] = motion.wrap_angle(out[2])
    return out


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
    st.floats(-0.06, 0.06),  # asym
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
    asym, yaw, k, c, v, w, dt = p
    s = [1.0, -2.0, yaw, k, c, 0.7, -0.4, asym]
    _s, f, g = gen.transition(s, v, w, dt, TAU, L2)
    fd = _fd(lambda ss: _predict(ss, v, w, dt), s)
    for i in range(N):
        for j in range(N):
            assert f[i][j] == pytest.approx(fd[i][j], abs=1e-6), (i, j)
    fdg = _fd(lambda u: _predict(s, u[0], u[1], dt), [v, w])
    for i in range(N):
        for j in range(2):
            assert g[i][j] == pytest.approx(fdg[i][j], abs=1e-6), (i, j)


@settings(max_examples=200, deadline=None)
@given(aug_states)
def test_the_generated_motion_is_the_readable_arc_with_the_scales(p):
    """The derivation's f moves the pose as ``motion.predict_state`` at
    (c·v, k·(ω − asym·v/L2)), keeps the scales and decays the wander: an independent check
    of what sympy was told."""
    asym, yaw, k, c, v, w, dt = p
    s = [1.0, -2.0, yaw, k, c, 0.7, -0.4, asym]
    got = _predict(s, v, w, dt)
    x, y, yw = motion.predict_state(1.0, -2.0, yaw, c * v, k * (w - asym * v / L2), dt)
    assert got[0] == pytest.approx(x, abs=1e-12) and got[1] == pytest.approx(y, abs=1e-12)
    assert motion.wrap_angle(got[2] - yw) == pytest.approx(0.0, abs=1e-12)
    assert got[3:5] == [k, c]
    assert got[5:7] == pytest.approx([0.7 * math.exp(-dt / TAU), -0.4 * math.exp(-dt / TAU)])
    assert got[7] == asym


@settings(max_examples=200, deadline=None)
@given(aug_states)
def test_measurement_jacobians_match_finite_differences(p):
    asym, yaw, k, c, v, w, _dt = p
    s = [1.0, -2.0, yaw, k, c, 0.7, -0.4, asym]
    h, hj = gen.gps_position(s, L1)
    assert h == pytest.approx([1.0 + L1 * math.cos(yaw) + 0.7, -2.0 + L1 * math.sin(yaw) - 0.4])
    fd = _fd(lambda ss: gen.gps_position(ss, L1)[0] + [0.0], s)  # pad: no angle row
    for i in range(2):
        for j in range(N):
            assert hj[i][j] == pytest.approx(fd[i][j], abs=1e-6)
    hs, srow = gen.speed(s, L1, L2, v, w)
    w_true = k * (w - asym * v / L2)
    assert hs == pytest.approx(math.hypot(c * v, w_true * L1))
    hc, _row = gen.course(s, L1, L2, v, w)
    if hs > 0:
        assert motion.wrap_angle(hc - yaw - math.atan2(w_true * L1, c * v)) == pytest.approx(0.0)
    if abs(v) > 0.05:
        for j in range(N):
            hi, lo = list(s), list(s)
            hi[j] += 1e-6
            lo[j] -= 1e-6
            d = (gen.speed(hi, L1, L2, v, w)[0] - gen.speed(lo, L1, L2, v, w)[0]) / 2e-6
            assert srow[j] == pytest.approx(d, abs=1e-5)
        _hc, row = gen.course(s, L1, L2, v, w)

        def course(ss):
            return [gen.course(ss, L1, L2, v, w)[0]]

        for j in range(N):
            hi, lo = list(s), list(s)
            hi[j] += 1e-6
            lo[j] -= 1e-6
            d = motion.wrap_angle(course(hi)[0] - course(lo)[0]) / 2e-6
            assert row[j] == pytest.approx(d, abs=1e-5)


def _reference_q(s, vl, vr, dt, n):
    v, w = motion.body_rates(vl, vr, L2)
    _s, _f, g = gen.transition(s, v, w, dt, TAU, L2)
    sv, svw, sw = motion.wheel_input_covariance(
        vl, vr, L2, dt, n.wheel_sigma_mps, n.wheel_sigma_frac, n.yaw_rate_density, n.yaw_rate_frac
    )
    g = np.array(g)
    return g @ np.array([[sv, svw], [svw, sw]]) @ g.T


K_DENS, C_DENS, BIAS_VAR, A_DENS = 2e-4, 1e-5, 3.0, 1e-6


def _slow_q(dt):
    q = np.zeros((N, N))
    phi = math.exp(-dt / TAU)
    q[3, 3] = K_DENS * dt
    q[4, 4] = C_DENS * dt
    q[5, 5] = q[6, 6] = BIAS_VAR * (1 - phi * phi)
    q[7, 7] = A_DENS * dt
    return q


class AugmentedReference(filterpy_ekf.ExtendedKalmanFilter):
    """FilterPy's EKF with the readable augmented motion as its state transition."""

    def predict_x(self, u=None):
        v, w, dt = u
        self.x = np.array([_predict(list(self.x[:, 0]), v, w, dt)]).T


def _hx(x):
    return np.array([gen.gps_position(list(x[:, 0]), L1)[0]]).T


def _hj(x):
    return np.array(gen.gps_position(list(x[:, 0]), L1)[1])


def _angle_residual(a, b):
    d = a - b
    d[0, 0] = motion.wrap_angle(d[0, 0])
    return d


def test_core_matches_filterpy_over_thousands_of_steps(Ekf):
    rng = np.random.default_rng(5)
    core = Ekf(L2, L1, NOISE, tau_b=TAU, k_density=K_DENS, c_density=C_DENS, asym_density=A_DENS)
    # The scale clamps are a guard outside the EKF's algebra; FilterPy has none.
    core.k_range = core.c_range = core.asym_range = (-math.inf, math.inf)
    core.bias_var = BIAS_VAR
    s0 = [3.0, -2.0, 1.0, 0.9, 1.02, 0.5, -0.3, 0.01]
    var0 = [4.0, 4.0, 0.5, 0.04, 0.001, 2.0, 2.0, 4e-4]
    core.reset(s0, var0)
    ref = AugmentedReference(dim_x=N, dim_z=2)
    ref.x = np.array([s0]).T
    ref.P = np.diag(var0)
    vl = vr = 0.0
    n_course = n_speed = 0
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
        _s, f, _g = gen.transition(s, v, w, dt, TAU, L2)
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
                return np.array([[motion.wrap_angle(gen.course(list(x[:, 0]), L1, L2, v, w)[0])]])

            def hcj(x, v=v, w=w):
                return np.array([gen.course(list(x[:, 0]), L1, L2, v, w)[1]])

            core.update_course(z, r, v, w)
            ref.update(np.array([[z]]), hcj, hc, R=np.array([[r]]), residual=_angle_residual)
            ref.x[2, 0] = motion.wrap_angle(ref.x[2, 0])
        if k % 25 == 18 and abs(v) > 0.2:
            n_speed += 1
            zs = abs(core.s[4] * v) * (1 + rng.normal(0, 0.03))
            rs = 0.05**2

            def hs(x, v=v, w=w):
                return np.array([[gen.speed(list(x[:, 0]), L1, L2, v, w)[0]]])

            def hsj(x, v=v, w=w):
                return np.array([gen.speed(list(x[:, 0]), L1, L2, v, w)[1]])

            assert core.update_speed(zs, rs, v, w)
            ref.update(np.array([[zs]]), hsj, hs, R=np.array([[rs]]))
        for i in (0, 1, 3, 4, 5, 6, 7):
            assert core.s[i] == pytest.approx(ref.x[i, 0], abs=1e-9), (k, i)
        assert motion.wrap_angle(core.yaw - ref.x[2, 0]) == pytest.approx(0.0, abs=1e-9)
        assert np.allclose(core.P, ref.P, rtol=1e-9, atol=1e-12), k
    assert n_course > 30 and n_speed > 30


def test_document_noise_option_still_matches_the_document_q(Ekf):
    core = Ekf(L2, 0.0, NOISE, document_noise=True, tau_b=TAU)
    core.reset([0, 0, 0, 1, 1, 0, 0, 0], [1, 1, 0.01, 0, 0, 0, 0, 0])
    core.predict(0.0, 0.0, 0.02, 0.0, 0.0)
    q = motion.document_process_noise(NOISE.document_sigma, L2, 0.02)
    assert core.P[0, 0] == pytest.approx(1 + q[0])
    assert core.P[2, 2] == pytest.approx(0.01 + q[2])


def test_gate_rejects_without_touching_the_state(Ekf):
    core = Ekf(L2, L1, NOISE, tau_b=TAU)
    core.reset([0, 0, 0, 1, 1, 0, 0, 0], [1, 1, 0.01, 0.01, 0.001, 1, 1, 1e-4])
    before = core.copy_state()
    assert not core.update_position(30.0, 0.0, 1.0, gate=13.8)
    assert core.nis > 13.8
    assert core.copy_state() == before
    assert core.update_position(1.0, 0.0, 1.0, gate=13.8)
    assert 0 < core.x < 1.0


def test_scales_are_clamped_to_physical_values(Ekf):
    core = Ekf(L2, 0.0, NOISE, tau_b=TAU)
    core.reset([0, 0, 0, 1, 1, 0, 0, 0], [1, 1, 1.0, 100.0, 100.0, 1, 1, 1.0])
    P = core.P
    P[2, 3] = P[3, 2] = 9.0  # k tightly tied to the heading
    core.P = P
    P[2, 7] = P[7, 2] = 0.9  # and the asymmetry
    core.P = P
    core.update_yaw(3.0, 1e-4)
    assert augmented.K_RANGE[0] <= core.s[3] <= augmented.K_RANGE[1]
    assert core.s[7] == augmented.ASYM_MAX  # on its bound (the estimator reports that)


def test_a_fix_can_leave_the_heading_alone(Ekf):
    """With course aiding on, fixes are Schmidt updates for yaw, k and the asymmetry: those
    keep their value, and the Joseph form keeps the covariance a valid (PSD) one for that
    gain."""
    core = Ekf(L2, L1, NOISE, tau_b=TAU)
    core.reset([0, 0, 0.3, 1, 1, 0, 0, 0], [1, 1, 0.05, 0.01, 0.001, 2, 2, 1e-4])
    for _ in range(100):
        core.predict(1.0, 0.1, 0.02, 0.98, 1.02)
    yaw, k, asym = core.yaw, core.s[3], core.s[7]
    assert core.update_position(core.x + 2.0, core.y - 1.0, 1.0, heading_from_position=False)
    assert core.yaw == yaw and core.s[3] == k and core.s[7] == asym
    assert np.linalg.eigvalsh(core.P).min() > -1e-12
    assert core.update_position(core.x + 2.0, core.y - 1.0, 1.0)
    assert core.yaw != yaw


def _flat(value):
    """Nested tuples/lists of numbers as one flat list."""
    if isinstance(value, (tuple, list)):
        return [x for item in value for x in _flat(item)]
    return [float(value)]


def _drive(core, rng, steps):
    """Random manoeuvres with every operation the estimator uses, recorded as results."""
    out = []
    vl = vr = 0.0
    for k in range(steps):
        if k % 150 == 0:
            base, turn = rng.uniform(-1.2, 1.2), rng.uniform(-0.4, 0.4)
            vl, vr = [(base, base), (base - turn, base + turn), (-turn, turn), (0.0, 0.0)][
                int(rng.integers(4))
            ]
        dt = float(rng.uniform(0.005, 0.06))
        wl, wr = vl + rng.normal(0, 0.02), vr + rng.normal(0, 0.02)
        v, w = motion.body_rates(wl, wr, L2)
        core.predict(v, w, dt, wl, wr)
        if k % 7 == 3:
            z = (core.x + rng.normal(0, 2.0), core.y + rng.normal(0, 2.0))
            hfp = bool(k % 3)
            out.append(core.update_position(z[0], z[1], 1.5, 13.8, hfp))
            out.append(core.innovation)
        if k % 11 == 5 and abs(v) > 0.1:
            out.append(core.update_course(core.yaw + rng.normal(0, 0.1), 0.01, v, w, gate=9.0))
            out.append(core.course_prediction(v, w))
        if k % 13 == 6 and abs(v) > 0.1:
            out.append(core.update_speed(abs(v) * 1.02 + rng.normal(0, 0.05), 0.01, v, w, 9.0))
            out.append(core.speed_prediction(v, w))
        if k % 97 == 50:
            out.append(core.update_yaw(core.yaw + rng.normal(0, 0.3), 0.02))
        if k % 401 == 200:
            core.reset_position(core.x + 5.0, core.y - 3.0, 4.0, 2.0)
        if k % 503 == 300:
            core.set_yaw(core.yaw + 0.5, 0.05)
        if k % 250 == 100:  # the history's rewind
            snap = core.copy_state()
            out.append([core.snapshot_value(snap, i) for i in range(N)])
            assert out[-1] == core.s
            core.predict(1.0, 0.5, 0.1, 0.9, 1.1)
            core.restore(snap)
        out.append((core.nis, core.cov3()))
    return out, core.s, core.p_flat


@pytest.mark.skipif(augmented.IMPLEMENTATION != "c", reason="the extension is not built")
@pytest.mark.parametrize("document", [False, True])
def test_compiled_and_python_cores_agree_step_by_step(document):
    args = dict(
        document_noise=document,
        tau_b=TAU,
        k_density=K_DENS,
        c_density=C_DENS,
        asym_density=A_DENS,
    )
    runs = []
    for cls in (PyAugmentedEkf, augmented.CAugmentedEkf):
        core = cls(L2, L1, NOISE, **args)
        core.bias_var = BIAS_VAR
        core.reset(
            [3.0, -2.0, 2.9, 0.9, 1.02, 0.5, -0.3, -0.01], [4, 4, 0.5, 0.04, 0.001, 2, 2, 4e-4]
        )
        runs.append(_drive(core, np.random.default_rng(11), 3000))
    (py_out, py_s, py_p), (c_out, c_s, c_p) = runs
    assert len(py_out) == len(c_out) > 3000
    for a, b in zip(py_out, c_out, strict=True):
        assert type(a) is type(b)
        if isinstance(a, bool):
            assert a == b
        else:
            assert np.allclose(_flat(a), _flat(b), rtol=1e-9, atol=1e-12)
    assert np.allclose(py_s, c_s, rtol=1e-9, atol=1e-12)
    assert np.allclose(py_p, c_p, rtol=1e-9, atol=1e-12)


@pytest.mark.skipif(augmented.IMPLEMENTATION != "c", reason="the extension is not built")
def test_compiled_core_refuses_bad_arguments_clearly():
    core = augmented.CAugmentedEkf(L2, L1, NOISE)
    with pytest.raises(TypeError, match="predict"):
        core.predict(1.0, 0.0)
    with pytest.raises(TypeError):
        core.predict(1.0, 0.0, "x", 0.0, 0.0)
    with pytest.raises(TypeError, match="unexpected keyword"):
        core.update_position(1.0, 2.0, 1.0, gat=3.0)
    with pytest.raises(ValueError, match=f"expected {N * N}"):
        core.p_flat = [1.0] * 48
    with pytest.raises(TypeError, match="snapshot"):
        core.restore(b"short")
    assert core.s == [0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]  # nothing half-applied


@pytest.mark.skipif(augmented.IMPLEMENTATION != "c", reason="the extension is not built")
def test_compiled_core_does_not_leak_references():
    """Every object the extension hands out is owned by the caller: a leak of one float a
    call would show as ~0.5 MB here."""
    core = augmented.CAugmentedEkf(L2, L1, NOISE)

    def calls(n):
        for _ in range(n):
            core.predict(0.5, 0.1, 0.02, 0.45, 0.55)
            core.update_position(0.1, 0.2, 2.0, gate=1e9, heading_from_position=False)
            core.update_course(0.1, 0.01, 0.5, 0.1)
            core.course_prediction(0.5, 0.1)
            core.update_speed(0.5, 0.01, 0.5, 0.1, gate=1e9)
            core.speed_prediction(0.5, 0.1)
            core.restore(core.copy_state())
            _ = (core.s, core.p_flat, core.innovation, core.cov3(), core.k_range, core.yaw)

    grown = memory_growth(calls)
    assert grown < 50_000, grown


@pytest.mark.parametrize(
    "step",
    [(1.0, 0.1, 0.0), (1.0, 0.1, -0.02), (math.nan, 0.1, 0.02), (1.0, 0.1, math.inf)],
    ids=["dt=0", "dt<0", "nan speed", "inf dt"],
)
def test_a_step_of_no_time_or_no_number_changes_nothing(Ekf, step):
    core = Ekf(L2, L1, NOISE, tau_b=TAU)
    core.reset([1.0, 2.0, 0.3, 1, 1, 0, 0, 0], [1, 1, 0.01, 0.01, 0.001, 1, 1, 1e-4])
    before = core.copy_state()
    v, w, dt = step
    core.predict(v, w, dt, 0.95, 1.05)
    assert core.copy_state() == before


def test_a_singular_innovation_covariance_is_never_fused(Ekf):
    core = Ekf(L2, 0.0, NOISE, tau_b=TAU)
    core.reset([0] * 3 + [1, 1] + [0] * (N - 5), [0] * N)  # certain of everything
    before = core.copy_state()
    assert not core.update_position(1.0, 1.0, 0.0)
    assert not core.update_yaw(0.5, 0.0)
    assert not core.update_speed(1.0, 0.0, 1.0, 0.0)
    assert core.copy_state() == before and core.nis == math.inf

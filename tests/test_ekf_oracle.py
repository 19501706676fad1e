"""FilterPy's ExtendedKalmanFilter, driven with the same model, agrees with the core."""

import math

import numpy as np
import pytest

from msd700d.fusion import motion
from msd700d.fusion.ekf import Ekf, NoiseParams

filterpy_ekf = pytest.importorskip("filterpy.kalman")

L2, L1 = 0.325, 0.35
NOISE = NoiseParams(0.03, 0.05, 0.002, 0.1, 0.15)


class ArcEkf(filterpy_ekf.ExtendedKalmanFilter):
    """FilterPy's EKF with the arc motion as its nonlinear state transition."""

    def predict_x(self, u=None):
        v, w, dt = u
        x, y, yaw = self.x[:, 0]
        self.x = np.array([motion.predict_state(x, y, yaw, v, w, dt)]).T


def _h(x):
    return np.array([[x[0, 0] + L1 * math.cos(x[2, 0])], [x[1, 0] + L1 * math.sin(x[2, 0])]])


def _hj(x):
    yaw = x[2, 0]
    return np.array([[1.0, 0.0, -L1 * math.sin(yaw)], [0.0, 1.0, L1 * math.cos(yaw)]])


@pytest.mark.parametrize("document_noise", [False, True])
def test_core_matches_filterpy(document_noise):
    rng = np.random.default_rng(7)
    core = Ekf(L2, L1, NOISE, document_noise)
    core.reset(3.0, -2.0, 1.0, 4.0, 0.5)
    ref = ArcEkf(dim_x=3, dim_z=2)
    ref.x = np.array([[3.0], [-2.0], [1.0]])
    ref.P = np.diag([4.0, 4.0, 0.5])
    steps = 5000
    vl = vr = 0.0
    for k in range(steps):
        if k % 200 == 0:  # a new manoeuvre: straight, arc, spin or stop
            kind = rng.integers(4)
            base = rng.uniform(-1.0, 1.0)
            turn = rng.uniform(-0.3, 0.3)
            vl, vr = [(base, base), (base - turn, base + turn), (-turn, turn), (0.0, 0.0)][kind]
        dt = float(rng.uniform(0.005, 0.05))
        wl = vl + rng.normal(0, 0.02)
        wr = vr + rng.normal(0, 0.02)
        v, w = motion.body_rates(wl, wr, L2)
        core.predict(v, w, dt, wl, wr)
        _, _, yaw = ref.x[:, 0]
        ref.F = np.array(motion.state_jacobian(yaw, v, w, dt))
        if document_noise:
            ref.Q = np.diag(motion.document_process_noise(NOISE.document_sigma, L2, dt))
        else:
            g = np.array(motion.input_jacobian(yaw, v, w, dt))
            sv, svw, sw = motion.wheel_input_covariance(
                wl,
                wr,
                L2,
                dt,
                NOISE.wheel_sigma_mps,
                NOISE.wheel_sigma_frac,
                NOISE.yaw_rate_density,
                NOISE.yaw_rate_frac,
            )
            ref.Q = g @ np.array([[sv, svw], [svw, sw]]) @ g.T
        ref.predict(u=(v, w, dt))
        if k % 10 == 9:
            z = np.array([[core.x + rng.normal(0, 1.5)], [core.y + rng.normal(0, 1.5)]])
            r = 1.5**2
            core.update(float(z[0, 0]), float(z[1, 0]), r)
            ref.update(z, _hj, _h, R=np.eye(2) * r)
            assert core.y0 == pytest.approx(ref.y[0, 0], abs=1e-9)
            assert core.S00 == pytest.approx(ref.S[0, 0], rel=1e-9)
        assert core.x == pytest.approx(ref.x[0, 0], abs=1e-9)
        assert core.y == pytest.approx(ref.x[1, 0], abs=1e-9)
        assert motion.wrap_angle(core.yaw - ref.x[2, 0]) == pytest.approx(0.0, abs=1e-9)
        assert np.allclose(np.array(core.cov()).reshape(3, 3), ref.P, rtol=1e-9, atol=1e-12)

"""The heading-only (Schmidt) yaw update against the general Joseph-form update with the
other states' gains held at zero, on both cores; and when the estimator uses it (the floor
under a distrusted heading)."""

import math

import numpy as np
import pytest
from conftest import make_cfg, make_fix

from msd700d.fusion import augmented
from msd700d.fusion.augmented import IASYM, IYAW, AugmentedNoise, N
from msd700d.fusion.estimator import Estimator
from msd700d.fusion.yaw_only import update_yaw_only

NOISE = AugmentedNoise(0.01, 0.01, 1e-5, 0.1, 0.1)
CORES = [augmented.PyAugmentedEkf]
if augmented.IMPLEMENTATION == "c":
    CORES.append(augmented.CAugmentedEkf)


def _filter(core):
    ekf = core(0.325, 0.3, NOISE)
    state = [1.0, 2.0, 3.0, 0.8, 1.0, 0.5, -0.4, 0.01]
    ekf.reset(state, [1.0, 1.2, 0.6, 0.04, 0.01, 2.0, 2.0, 1e-4])
    # Drive an arc so the heading is correlated with position and scales.
    for _ in range(200):
        ekf.predict(1.0, 0.3, 0.02, 0.95, 1.05)
    return ekf


@pytest.mark.parametrize("core", CORES)
def test_only_the_heading_moves_and_the_covariance_is_the_schmidt_joseph_form(core):
    ekf = _filter(core)
    s0, p0 = list(ekf.s), np.array(ekf.p_flat).reshape(N, N)
    z, r = ekf.s[IYAW] + 0.4, math.radians(20.0) ** 2
    assert update_yaw_only(ekf, z, r)
    # The reference: the pure-Python core's general update, every other state frozen.
    ref = augmented.PyAugmentedEkf(0.325, 0.3, NOISE)
    ref.s, ref.p_flat = list(s0), p0.ravel().tolist()
    H = np.zeros((1, N))
    H[0, IYAW] = 1.0
    frozen = tuple(i for i in range(N) if i != IYAW)
    assert ref._update(np.array([0.4]), H, np.array([[r]]), math.inf, frozen)
    assert ekf.s == pytest.approx(ref.s, abs=1e-12)
    assert np.array(ekf.p_flat) == pytest.approx(np.array(ref.p_flat), abs=1e-12)
    assert [v for i, v in enumerate(ekf.s) if i != IYAW] == [
        v for i, v in enumerate(s0) if i != IYAW
    ]
    g = p0[IYAW, IYAW] / (p0[IYAW, IYAW] + r)
    assert ekf.s[IYAW] == pytest.approx(s0[IYAW] + g * 0.4)
    assert np.all(np.linalg.eigvalsh(np.array(ekf.p_flat).reshape(N, N)) > 0)


@pytest.mark.parametrize("core", CORES)
def test_a_measurement_beyond_the_gate_changes_nothing(core):
    ekf = _filter(core)
    s0, p0 = list(ekf.s), list(ekf.p_flat)
    z = ekf.s[IYAW] + 3.0  # ~170° off
    assert not update_yaw_only(ekf, z, math.radians(2.0) ** 2, gate=9.0)
    assert ekf.s == s0 and ekf.p_flat == p0


def _distrusted_estimator(asym_sigma_fraction: float):
    """An estimator past its first fix whose heading is lost (60° sigma), its wheel
    asymmetry known to ``asym_sigma_fraction`` of its prior."""
    est = Estimator(make_cfg())
    est.on_fix(make_fix(0.0))
    assert est.initialised
    ekf = est.ekf
    ekf.set_yaw(0.0, math.radians(60.0) ** 2)
    p = list(ekf.p_flat)
    p[IASYM * (N + 1)] = (asym_sigma_fraction * est.cfg.filter.wheel_asymmetry_sigma) ** 2
    ekf.p_flat = p
    return est


@pytest.mark.parametrize(
    ("asym_fraction", "gsf_sigma_deg", "used"),
    [
        (0.1, 3.0, True),  # asymmetry learnt, estimator confident: the floor is fused
        (1.0, 3.0, False),  # asymmetry not learnt: the estimator's yaw drifts with it
        (0.1, 60.0, False),  # the estimator itself is not confident
    ],
)
def test_the_floor_under_a_distrusted_heading_needs_a_learnt_asymmetry(
    asym_fraction, gsf_sigma_deg, used
):
    est = _distrusted_estimator(asym_fraction)
    yaw0, var0 = est.ekf.yaw, est.ekf.cov3()[8]
    est._gsf_floor(0.0, 0.5, math.radians(gsf_sigma_deg) ** 2)
    assert (est.stats["gsf_used"] == 1) is used
    if used:
        assert 0.0 < est.ekf.yaw < 0.5 and est.ekf.cov3()[8] < var0
    else:
        assert est.ekf.yaw == yaw0 and est.ekf.cov3()[8] == var0

"""tools/evaluate.py's measures: the oracle (the information limit) and the multipath twin."""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from msd700d.sim import evaluation, presets, simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import evaluate


def test_multipath_twin_shares_every_other_error():
    sc = presets.multipath(seed=7, duration_s=200)
    run = simulate(sc)
    twin = simulate(replace(sc, gps=replace(sc.gps, multipath_jumps=0)))
    a, b = run.fixes, twin.fixes
    assert a.multipath.sum() >= 3 and not b.multipath.any()
    clean = ~a.multipath
    assert np.array_equal(a.x[clean], b.x[clean]) and np.array_equal(a.y[clean], b.y[clean])
    assert np.abs(a.x[~clean] - b.x[~clean]).max() > 5.0  # the jumps themselves differ
    odo = run.stream("odo")
    assert odo == twin.stream("odo")


def test_oracle_is_the_information_limit():
    base = presets.nominal(seed=3, duration_s=300)
    white = simulate(replace(base, gps=replace(base.gps, wander_sigma_m=0.0)))
    t_from = white.calibration["finish"] + 1.0
    # White noise only: the offset is averaged down like 1/sqrt(n) (1.2 m per axis, >60 fixes).
    assert evaluation.oracle_errors(white, t_from).rmse < 0.25
    run = simulate(base)
    bound = evaluation.oracle_errors(run, t_from).rmse
    gps = evaluation.gps_errors(run, t_from).rmse
    # With the 30 s wander the limit is a sizeable part of the raw error, never all of it.
    assert 0.1 * gps < bound < 0.9 * gps


def test_evaluate_one_reports_the_counterfactual_jump_shift():
    r = evaluate.evaluate_one("multipath", 11, 200.0)
    assert r.multipath_shift is not None and 0.0 <= r.multipath_shift < 1.0
    assert r.fused.rmse < r.gps.rmse
    assert np.isfinite(r.oracle.rmse) and r.oracle.rmse > 0
    text = evaluate.table([r], ["multipath"]) + evaluate.per_seed([r])
    assert "oracle/GPS" in text and "jump moves est." in text


def test_true_model_tells_the_filter_the_simulated_errors():
    run = simulate(presets.skid_2_0(seed=5, duration_s=60))
    cfg = evaluate.operator_config(run, true_model=True)
    g = run.scenario.gps
    share = g.wander_sigma_m**2 / (g.white_sigma_m**2 + g.wander_sigma_m**2)
    assert abs(cfg.gps.bias_fraction - share) < 1e-12
    assert cfg.gps.bias_tau_s == g.wander_tau_s and cfg.gps.delay_s == g.latency_s
    assert not cfg.receiver_model.enabled
    # HDOP x UERE is the receiver's total sigma at the run's median HDOP.
    assert 0.9 < cfg.gps.uere_m * 0.95 / np.hypot(g.white_sigma_m, g.wander_sigma_m) < 1.1
    assert abs(cfg.noise.after.wheel_sigma_mps - run.scenario.odo.noise_mps / 50**0.5) < 1e-12
    assert cfg.noise.after.wheel_sigma_frac == 0.0 and cfg.noise.after.yaw_rate_frac == 0.0
    assert cfg.filter.yaw_rate_scale == 0.5 and cfg.filter.yaw_rate_scale_sigma == 0.0
    assert cfg.filter.wheel_asymmetry_sigma == 0.0
    # A robot with an asymmetry keeps learning it (no key sets where it starts).
    asym = evaluate.operator_config(simulate(presets.asymmetry(5, 60)), true_model=True)
    default = evaluate.config.Config().filter
    assert asym.filter.wheel_asymmetry_sigma == default.wheel_asymmetry_sigma

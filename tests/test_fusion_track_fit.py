"""The odometry's scales from a fit of the fix track (fusion.track_fit), and the
estimator's use of it on receivers without a course."""

import math

import numpy as np
import pytest
from conftest import make_cfg, make_fix

from msd700d import config
from msd700d.commands.replay import replay_frames
from msd700d.fusion import augmented
from msd700d.fusion.augmented import IASYM, IC, IK, AugmentedNoise, N
from msd700d.fusion.estimator import Estimator
from msd700d.fusion.heading_watch import HeadingWatch
from msd700d.fusion.track_fit import FitParams, ScaleFit, ScaleMeasurement, TrackFit, _whitening
from msd700d.messages import WheelSpeeds
from msd700d.sim import presets, simulate

L2 = 0.325


def _drive(k, c, a, *, white=1.2, wander=1.8, tau=30.0, yaw0=0.7, rotate=0.0, seed=1, outage=None):
    """A robot on slow S-bends at 0.7 m/s for 130 s: raw odometry whose turns are 1/k,
    speed 1/c and asymmetry a off the truth, and 1 Hz fixes (white + Gauss–Markov
    wander; none inside ``outage``, a (from, to) in s), the whole track turned by
    ``rotate``. Returns the fits."""
    rng = np.random.default_rng(seed)
    fit = TrackFit(FitParams(window_s=60.0, l2=L2))
    x = y = bx = by = t = 0.0
    yaw, dt, next_fix = yaw0, 0.02, 1.0
    cr, sr = math.cos(rotate), math.sin(rotate)
    fits = []
    while t < 130.0:
        v, w = 0.7, 0.3 * math.sin(t / 7.0)
        x += v * dt * math.cos(yaw)
        y += v * dt * math.sin(yaw)
        yaw += w * dt
        t += dt
        v_odo = v / c
        fit.on_odometry(t, v_odo, w / k + a * v_odo / L2, dt)
        if t >= next_fix:
            next_fix += 1.0
            rho = math.exp(-1.0 / tau)
            q = math.sqrt(1.0 - rho * rho) * wander
            bx, by = rho * bx + q * rng.normal(), rho * by + q * rng.normal()
            ex, ey = x + bx + white * rng.normal(), y + by + white * rng.normal()
            zx, zy = cr * ex - sr * ey, sr * ex + cr * ey
            if outage is not None and outage[0] < t < outage[1]:
                continue
            r = fit.on_fix(t, zx, zy, white**2 + 1e-9, wander**2 + 1e-9, tau)
            if r is not None:
                fits.append(r)
    return fits


def test_exact_fixes_give_the_scales_and_the_heading():
    fits = _drive(0.625, 1.05, 0.01, white=0.02, wander=0.02)
    assert len(fits) == 2
    for r in fits:
        assert r.scales[0] == pytest.approx(0.625, abs=2e-3)
        assert r.scales[1] == pytest.approx(1.05, abs=2e-3)
        assert r.scales[2] == pytest.approx(0.01, abs=2e-4)
        assert r.nis < 4.0
    # The first window starts at the first fix, at t = 1 s: yaw 0.7 + turn so far.
    true_yaw = 0.7 + 0.3 * 7.0 * (1.0 - math.cos(1.0 / 7.0))
    assert math.remainder(fits[0].theta - true_yaw, 2 * math.pi) == pytest.approx(0.0, abs=0.01)


def test_a_receivers_errors_leave_the_scales_within_their_sigma():
    errs = []
    for seed in range(4):
        for r in _drive(0.625, 1.0, 0.0, seed=seed):
            sk = math.sqrt(r.cov[0][0])
            errs.append((r.scales[0] - 0.625) / sk)
            assert abs(r.scales[0] - 0.625) < 0.15  # the prior says 1.0 ± 0.25
    assert abs(float(np.mean(errs))) < 1.5 and float(np.sqrt(np.mean(np.square(errs)))) < 2.0


def test_the_fit_does_not_depend_on_the_tracks_heading():
    a = _drive(0.8, 1.0, 0.005, seed=3)
    b = _drive(0.8, 1.0, 0.005, seed=3, rotate=2.0)
    assert len(a) == len(b) == 2
    for ra, rb in zip(a, b, strict=True):
        assert rb.scales == pytest.approx(ra.scales, abs=1e-4)
        assert math.remainder(rb.theta - ra.theta - 2.0, 2 * math.pi) == pytest.approx(
            0.0, abs=1e-4
        )
        for ma, mb in zip(ra.measurements, rb.measurements, strict=True):
            assert mb.z == pytest.approx(ma.z, rel=1e-3, abs=1e-4)


def test_a_window_ends_at_a_gap_in_the_fixes():
    # Across an outage the track's shape is the odometry's alone (its turn noise, which
    # the fit does not model, would read as a scale or an asymmetry): the window before
    # the gap is fitted on its own (it spans half a window), the next starts after it.
    fits = _drive(0.9, 1.0, 0.0, white=0.3, wander=0.3, outage=(40.0, 75.0))
    assert len(fits) == 1
    assert fits[0].t_end < 40.5 and fits[0].t_end - fits[0].t_start > 30.0
    assert fits[0].scales[0] == pytest.approx(0.9, abs=0.1)
    # Too short a stretch before the gap: dropped, and the window after it still whole.
    fits = _drive(0.9, 1.0, 0.0, white=0.3, wander=0.3, outage=(20.0, 50.0))
    assert len(fits) == 1 and fits[0].t_start > 50.0 and fits[0].t_end > 110.0


def test_a_standing_robot_gives_no_fit():
    fit = TrackFit(FitParams(window_s=10.0, l2=L2))
    out = []
    for i in range(1, 1500):
        t = i * 0.02
        fit.on_odometry(t, 0.0, 0.0, 0.02)
        if i % 50 == 0:
            out.append(fit.on_fix(t, 0.1 * (i % 3), 0.0, 1.0, 1.0, 30.0))
    assert not any(out)
    assert fit.refused >= 2 and fit.fits == 0


NOISE = AugmentedNoise(0.01, 0.01, 1e-5, 0.1, 0.1)
CORES = [augmented.PyAugmentedEkf]
if augmented.IMPLEMENTATION == "c":
    CORES.append(augmented.CAugmentedEkf)


@pytest.mark.parametrize("core", CORES)
def test_a_linear_scale_measurement_is_the_kalman_update(core):
    ekf = core(L2, 0.0, NOISE)
    ekf.reset([0.0, 0.0, 0.3, 0.9, 1.0, 0.0, 0.0, 0.0], [1, 1, 0.1, 0.04, 0.01, 2, 2, 1e-4])
    for _ in range(100):
        ekf.predict(1.0, 0.3, 0.02, 0.95, 1.05)
    s0, p0 = np.array(ekf.s), np.array(ekf.p_flat).reshape(N, N)
    h = (0.6, 0.8, 0.0)
    row = np.zeros(N)
    row[IK], row[IC] = 0.6, 0.8
    z, r = 0.6 * 0.7 + 0.8 * 1.02, 0.01
    assert ekf.update_linear((IK, IC, IASYM), h, z, r, 16.0)
    gain = p0 @ row / (row @ p0 @ row + r)
    assert np.array(ekf.s) == pytest.approx(s0 + gain * (z - row @ s0), abs=1e-12)
    p1 = np.array(ekf.p_flat).reshape(N, N)
    assert p1 == pytest.approx(p0 - np.outer(gain, row @ p0), abs=1e-12)
    # Far beyond the gate: nothing changes.
    assert not ekf.update_linear((IK, IC, IASYM), h, 50.0, r, 16.0)
    assert np.array(ekf.p_flat).reshape(N, N) == pytest.approx(p1, abs=0.0)


def _gga_run(duration):
    run = simulate(presets.preset("carpark", seed=6001, duration_s=duration))
    return run, {"datum": run.datum_section()}


def test_the_estimator_fuses_track_fits_without_a_course_only():
    run, data = _gga_run(150.0)
    res = replay_frames(run.frames, config.from_dict(data), keep=True)
    counters = res.estimator["counters"]
    assert counters["track_fit_used"] >= 2
    shown = res.estimator["heading_watch"]["track_fit"]
    assert shown["fits"] >= 1 and shown["last"]["yaw_rate_scale"] < 0.9  # skid 1.6
    off = {**data, "heading_aiding": {"track_fit_enabled": False}}
    res_off = replay_frames(run.frames, config.from_dict(off), keep=True)
    assert "track_fit_used" not in res_off.estimator["counters"]
    # The skid (k = 1/1.6) is learnt closer with the fits than without.
    k_on = res.pipeline.estimator.ekf.s[IK]
    k_off = res_off.pipeline.estimator.ekf.s[IK]
    assert abs(k_on - 0.625) < abs(k_off - 0.625) + 0.02
    # A receiver with a course never starts one (its course learns the scales).
    nominal = simulate(presets.preset("nocal_rmc", seed=6001, duration_s=150.0))
    res_rmc = replay_frames(nominal.frames, config.from_dict({"datum": nominal.datum_section()}))
    assert "track_fit_used" not in res_rmc.estimator["counters"]


@pytest.mark.parametrize(("course", "enabled"), [(True, True), (False, True), (True, False)])
def test_without_a_course_the_fixes_lean_does_not_distrust_the_odometry(
    course, enabled, monkeypatch
):
    """The lean test counts 50 fixes as independent; the wander (τ ~30 s) makes them one
    or two samples, so without a course it would fire on chance; with one, only when
    heading_watch.lateral_enabled (off by default: a 120 s wander fires it, docs/config)."""
    est = Estimator(make_cfg(heading_watch={"lateral_enabled": enabled}))
    est.on_fix(make_fix(0.0))
    for i in range(1, 20):
        est.on_wheels(WheelSpeeds(0.02 * i, 0.7, 0.7, 0.02))
    est.calibrated = True
    est._last_course_t = 0.3 if course else None
    est.ekf.update_position(0.3, 0.5, 1.0)  # an innovation across the track
    monkeypatch.setattr(HeadingWatch, "on_lateral", lambda self, y: True)  # always leaning
    est._watch_lateral(0.3)
    assert est.odometry_turn_distrusted is (course and enabled)


@pytest.mark.parametrize(("a", "opened"), [(0.03, True), (0.004, False)])
def test_an_asymmetry_the_track_shows_opens_the_filters(a, opened, monkeypatch):
    """The filter's narrow asymmetry start (against the wander, without a course) is
    widened as a course widens it once a fit sees an asymmetry beyond 3 of its sigmas."""
    est = Estimator(make_cfg())
    est.on_fix(make_fix(0.0))
    var_a = 0.005**2
    fit = ScaleFit(
        t_start=0.0,
        t_end=90.0,
        scales=(1.0, 1.0, a),
        cov=((0.01, 0.0, 0.0), (0.0, 0.001, 0.0), (0.0, 0.0, var_a)),
        theta=0.0,
        nis=1.0,
        fixes=90,
        measurements=(ScaleMeasurement((0.0, 0.0, 1.0), a, var_a),),
    )
    assert est.track_fit is not None
    monkeypatch.setattr(TrackFit, "on_fix", lambda self, *args: fit)
    before = est.ekf.p_flat[IASYM * (N + 1)]
    est._track_fit(1.0, 0.0, 0.0, 1.0, 1.0)
    assert (est.stats["asymmetry_opened_by_track_fit"] == 1) is opened
    assert est.stats["track_fit_used"] == 1
    moved = est.ekf.s[IASYM]
    # Opened, the measurement moves the asymmetry most of the way; else a little.
    assert (moved > 0.5 * a) is opened and moved > 0.0
    assert est.ekf.p_flat[IASYM * (N + 1)] < (0.02**2 if opened else before)


def test_the_whitening_inverts_the_receivers_covariance():
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.3, 2.0, 40))
    white, wander = rng.uniform(0.5, 2.0, 40), rng.uniform(1.0, 3.0, 40)
    cov = np.sqrt(np.outer(wander, wander)) * np.exp(-np.abs(t[:, None] - t) / 30.0)
    cov += np.diag(white)
    w = _whitening(t, white, wander, 30.0)
    assert w is not None
    assert w @ cov @ w.T == pytest.approx(np.eye(40), abs=1e-9)
    assert np.allclose(w, np.tril(w))


def test_no_asymmetry_is_read_into_a_window_across_an_outage():
    """gga_outages, seed 8016 (no asymmetry): a window across the 32 s outage read one of
    -0.012 at 3.7 sigma, opened the filter's, which learnt -0.0086 and turned the heading
    1°/s through the next 40 s outage: 7.9 m, 3.2x raw GPS."""
    from msd700d.sim import evaluation

    run = simulate(presets.preset("gga_outages", seed=8016, duration_s=300.0))
    res = replay_frames(run.frames, config.from_dict({"datum": run.datum_section()}), keep=True)
    assert "asymmetry_opened_by_track_fit" not in res.estimator["counters"]
    t_from = evaluation.scoring_start(run)
    fused = evaluation.pose_errors("fused", run, res.poses, t_from)
    assert fused.rmse < 1.6 * evaluation.gps_errors(run, t_from).rmse

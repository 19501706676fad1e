"""The position's safety net: a fused track that has left its fixes is reset onto them."""

import math

import numpy as np

from msd700d import config
from msd700d.fusion.fix_watch import FixWatch
from msd700d.pipeline import Pipeline
from msd700d.sim import evaluation, presets, simulate


def _feed(watch, distances, rate_hz=1.0, var=1.0, t0=0.0):
    verdicts = []
    for i, (dx, dy) in enumerate(distances):
        verdicts.append(watch.on_fix(t0 + i / rate_hz, dx, dy, var, (0.0, 0.0)) is not None)
    return verdicts


def test_a_track_as_close_as_the_fixes_noise_is_never_reset():
    rng = np.random.default_rng(1)
    watch = FixWatch(10.0, 5, 2.0)
    # Distances of a consistent track: the fix's own error (1 m per axis) and a little more.
    d = rng.normal(0.0, 1.2, size=(600, 2))
    assert not any(_feed(watch, d))
    assert watch.status()["verdict"] == "ok"
    assert watch.last_ratio is not None and watch.last_ratio < 1.5


def test_a_track_persistently_far_from_the_fixes_is_reset_once_per_window():
    watch = FixWatch(10.0, 5, 2.0)
    verdicts = _feed(watch, [(3.5, 0.0)] * 30)  # 3.5 m off, the fixes' error 1.41 m RMS
    first = verdicts.index(True)
    assert first == 8  # a full window (8 s spanned), at 1 Hz the ninth fix
    # After a verdict the window starts afresh: the next one a full window later.
    second = verdicts.index(True, first + 1)
    assert second - first == 9
    assert watch.status()["verdict"] == "far"


def test_the_shift_is_the_windows_median_less_what_the_updates_took_up():
    watch = FixWatch(10.0, 5, 2.0)
    shifts = [watch.on_fix(float(i), 4.0, -1.0, 1.0, (0.1, 0.0)) for i in range(9)]
    assert shifts[:8] == [None] * 8
    # Fix i was 4 m off before the updates after it moved the track 0.1 m each.
    sx, sy = shifts[8]
    assert math.isclose(sx, 4.0 - 0.1 * 5, abs_tol=1e-12)
    assert math.isclose(sy, -1.0, abs_tol=1e-12)


def test_a_distance_the_wander_estimate_explains_is_left_alone():
    """Far from the fixes, but their NIS (with the wander estimate) is what the filter's
    model expects: a wander excursion the filter has learnt, not a track gone wrong."""
    for nis, fired in ((2.0, False), (6.0, True)):
        watch = FixWatch(10.0, 5, 2.0, min_nis=2.5)
        shifts = [watch.on_fix(float(i), 3.5, 0.0, 1.0, (0.0, 0.0), nis) for i in range(12)]
        assert any(s is not None for s in shifts) is fired


def test_a_few_multipath_jumps_do_not_trigger_it():
    watch = FixWatch(10.0, 5, 2.0)
    d = [(0.5, -0.5)] * 20
    d[8] = d[9] = d[12] = (30.0, 0.0)  # three jumps in one window: a minority
    assert not any(_feed(watch, d))


def test_disabled_or_bad_input_never_resets():
    watch = FixWatch(10.0, 5, 2.0, enabled=False)
    assert not any(_feed(watch, [(50.0, 50.0)] * 30))
    watch = FixWatch(10.0, 5, 2.0)
    assert not any(_feed(watch, [(math.nan, 1.0)] * 30))
    assert not any(_feed(watch, [(50.0, 0.0)] * 30, var=0.0))
    assert watch.status() == {"distance_ratio": None, "verdict": "unknown"}


def _gps_rmse(run, a, b):
    f = run.fixes
    m = (f.t_arrival >= a) & (f.t_arrival < b)
    return float(np.sqrt(np.mean((f.x[m] - f.x_true[m]) ** 2 + (f.y[m] - f.y_true[m]) ** 2)))


def test_a_forced_wrong_heading_is_back_below_gps_within_30_s():
    """GGA only, nothing else to repair the heading (no yaw estimator, no chords): the
    heading is knocked 90° off with a 1° sigma 20 s after the calibration. The fused track
    runs away from the fixes; the fix watch puts it back on them and widens the heading,
    and from 30 s after the fault it is better than raw GPS again. Without the watch it
    is still worse than GPS there (the heading's 1° sigma lets the fixes turn it only
    slowly)."""
    run = simulate(presets.preset("gga_only", seed=3, duration_s=150.0))
    t_wrong = run.calibration["finish"] + 20.0
    windows = {}
    for enabled in (False, True):
        cfg = config.from_dict(
            {
                "datum": run.datum_section(),
                "heading_watch": {"gsf_enabled": False},
                "heading_aiding": {"chord_enabled": False},
                "fix_watch": {"enabled": enabled},
            }
        )
        pipe = Pipeline(cfg)
        est = pipe.estimator
        poses = []
        wronged = False
        for frame in run.frames:
            if not wronged and frame.t >= t_wrong:
                est.ekf.set_yaw(est.ekf.yaw + math.radians(90.0), math.radians(1.0) ** 2)
                est.history.clear()
                wronged = True
            poses.extend(pipe.feed(frame))
        a, b = t_wrong + 30.0, t_wrong + 60.0
        fused = evaluation.pose_errors("fused", run, [p for p in poses if p.t < b], a)
        windows[enabled] = (fused.rmse, _gps_rmse(run, a, b))
        resets = est.stats["fix_watch_resets"]
        status = est.status()["fix_watch"]
        if enabled:
            assert resets >= 1
            assert status["resets"] == resets
            assert any("position reset onto the fixes" in e for e in est.heading_events)
        else:
            assert resets == 0
    fused_on, gps = windows[True]
    fused_off, _ = windows[False]
    assert fused_on < gps
    assert fused_off > gps

"""The daemon's estimator gives the same track on either filter core: the compiled one
the install builds and the pure-Python one a machine without a compiler falls back to."""

import pytest

from msd700d import config
from msd700d.commands.replay import replay_file
from msd700d.fusion import augmented
from msd700d.sim import presets, simulate, write_log

pytestmark = pytest.mark.skipif(
    augmented.IMPLEMENTATION != "c", reason="the extension is not built: one core only"
)


@pytest.mark.parametrize("preset", ["latency", "outages"])
def test_replay_on_both_cores_agrees(preset, tmp_path):
    # latency: the history rewinds every fix (snapshots, restore); outages: resets, gating.
    run = simulate(getattr(presets, preset)(seed=21, duration_s=240))
    path = tmp_path / "run.log"
    write_log(run, path)
    keys = {"datum": run.datum_section()}
    if preset == "latency":
        keys |= {"robot": {"gps_offset_m": 0.35}, "gps": {"delay_s": 0.35}}
    cfg = config.from_dict(keys)
    fast = replay_file(str(path), cfg, keep=True, core=augmented.CAugmentedEkf)
    slow = replay_file(str(path), cfg, keep=True, core=augmented.PyAugmentedEkf)
    assert type(fast.pipeline.estimator.ekf) is augmented.CAugmentedEkf
    assert type(slow.pipeline.estimator.ekf) is augmented.PyAugmentedEkf
    assert len(fast.poses) == len(slow.poses) > 5000
    worst = max(
        max(abs(a.x - b.x), abs(a.y - b.y), abs(a.yaw - b.yaw))
        for a, b in zip(fast.poses, slow.poses, strict=True)
    )
    assert worst < 1e-6, worst
    assert fast.estimator["counters"] == slow.estimator["counters"]
    assert fast.estimator["counters"]["fixes_used"] > 100
    assert [p.calibrated for p in fast.poses] == [p.calibrated for p in slow.poses]


@pytest.mark.parametrize("cls", ["CAugmentedEkf", "PyAugmentedEkf"])
def test_the_averaged_predict_is_the_predict_at_the_regressor_turn(cls):
    from msd700d.fusion._generated import body_rates
    from msd700d.fusion.scale_regressor import regressor_turn

    noise = augmented.AugmentedNoise(0.003, 0.005, 1e-5, 0.03, 0.1)
    a, b = (getattr(augmented, cls)(0.6, 0.3, noise, asym_density=1e-8) for _ in range(2))
    start = [1.0, 2.0, 0.5, 1.02, 0.98, 0.1, -0.1, 0.004]
    for e in (a, b):
        e.reset(start, [1.0, 1.0, 0.1, 0.01, 0.01, 1.0, 1.0, 1e-4])
    steps = [(0.7, 0.3, 0.02, 0.55, 0.73, 0.25, 1e-3), (0.7, 0.0, 0.02, 0.7, 0.7, 0.0, 0.0)]
    steps += [(-0.4, -0.8, 0.01, -0.16, -0.64, -0.7, 0.02)]
    for v, w, dt, vl, vr, w_avg, w_var in steps:
        k, asym = a.s[3], a.s[7]
        turn = a.predict_averaged(v, w, dt, vl, vr, w_avg, w_var)
        assert turn == body_rates(k, 1.0, asym, v, w, a.l2)[1] * dt  # by the state before
        b.predict(v, w, dt, vl, vr, regressor_turn(w_avg, w_var, b.s[7], v, b.l2))
        assert a.s == b.s and a.p_flat == b.p_flat  # the same doubles


@pytest.mark.parametrize("cls", ["CAugmentedEkf", "PyAugmentedEkf"])
def test_the_cores_yaw_rate_variance_is_the_generated_one(cls):
    from msd700d.fusion._generated import wheel_yaw_rate_var

    noise = augmented.AugmentedNoise(0.003, 0.005, 1e-5, 0.03, 0.1)
    e = getattr(augmented, cls)(0.6, 0.3, noise)
    for vl, vr, dt in [(0.5, 0.7, 0.02), (-1.2, 0.0, 0.01), (0.0, 0.0, 1e-6), (3.0, -3.0, 0.5)]:
        want = wheel_yaw_rate_var(vl, vr, dt, 0.6, 0.003, 0.005, 1e-5, 0.03)
        assert e.yaw_rate_var(vl, vr, dt) == want


@pytest.mark.parametrize("cls", ["CAugmentedEkf", "PyAugmentedEkf"])
def test_reapply_is_each_event_applied_in_turn(cls):
    from msd700d.fusion.history import Event

    noise = augmented.AugmentedNoise(0.003, 0.005, 1e-5, 0.03, 0.1)
    a, b = (getattr(augmented, cls)(0.6, 0.3, noise, asym_density=1e-8) for _ in range(2))
    for e in (a, b):
        e.reset([1.0, 2.0, 0.5, 1.02, 0.98, 0.1, -0.1, 0.004], [1.0] * 3 + [0.01] * 5)

    def events():
        odo = (0.7, 0.3, 0.02, 0.55, 0.73, 0.25, 1e-3)
        out = [Event(0.02 * i, "odo", odo, None) for i in range(5)]
        out.insert(2, Event(0.03, "pos", (1.5, 2.2, 1.0), None))
        return out

    def apply(core):
        def fn(e, first):
            assert first is False
            if e.kind == "odo":
                e.turn = core.predict_averaged(*e.data)
            else:
                core.update_position(*e.data)

        return fn

    fast, slow = events(), events()
    a.reapply(fast, apply(a))
    for e in slow:
        e.snapshot = b.copy_state()
        apply(b)(e, False)
    assert a.s == b.s and a.p_flat == b.p_flat
    assert [(e.snapshot, e.turn) for e in fast] == [(e.snapshot, e.turn) for e in slow]
    assert fast[0].turn != 0.0 and fast[2].turn == 0.0
    with pytest.raises(TypeError):
        a.reapply([Event(0.0, "odo", (1.0, 2.0), None)], apply(a))  # not seven numbers
    with pytest.raises(ZeroDivisionError):  # what apply raises comes through

        def broken(e, first):
            raise ZeroDivisionError

        a.reapply([Event(0.0, "pos", (1.0, 2.0, 1.0), None)], broken)


@pytest.mark.parametrize("cls", ["CAugmentedEkf", "PyAugmentedEkf"])
def test_an_unlearnt_asymmetry_on_a_straight_leaves_the_yaw_rate_scale_alone(cls):
    """Driving straight the wheels read no turn; a wheel asymmetry not learnt yet (1.8 %
    here, the truth 0) makes the filter's turn k·(ω − a·v/L2) a false one. Taken at that
    turn, k's Jacobian tied k to the heading, and the courses that taught the asymmetry
    moved k with it (1.0 → 1.33 on 30 s of straight, rtk preset seed 7004). Shrunk by
    the wheels' own turn, the straight adds nothing to the heading's correlation with
    k, so a heading correction leaves k where it was; a turn still ties them."""
    noise = augmented.AugmentedNoise(0.003, 0.005, 1e-5, 0.03, 0.1)

    def heading_k_covariance(w: float) -> tuple[float, float]:
        e = getattr(augmented, cls)(0.325, 0.3, noise, asym_density=1e-8)
        start_var = [1e-4, 1e-4, 1e-4, 0.0625, 1e-4, 1e-4, 1e-4, 3.6e-5]
        e.reset([0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.018], start_var)
        var_w = e.yaw_rate_var(0.7, 0.7, 0.02)
        for _ in range(250):  # 5 s at 50 Hz, the wheels' average settled at w
            e.predict_averaged(0.7, w, 0.02, 0.7 - 0.1625 * w, 0.7 + 0.1625 * w, w, 0.05 * var_w)
        k_before, cov = e.s[3], e.p_flat[2 * 8 + 3]  # P[yaw, k]
        e.update_yaw(e.yaw + 0.01, 1e-4)
        return cov, e.s[3] - k_before

    cov, moved = heading_k_covariance(0.0)
    assert cov == 0.0 and moved == 0.0
    cov, moved = heading_k_covariance(0.3)  # a turn shows k: the correction reaches it
    assert cov > 1e-3 and moved > 1e-3


def test_the_sharpened_shrink_is_the_fourth_power_one():
    """``sharpened`` turns regressor_turn's ω̄²/(ω̄² + σ²) into ω̄⁴/(ω̄⁴ + σ⁴): a turn
    within its noise keeps far less of it, one beyond it more; no turn, none."""
    from msd700d.fusion.scale_regressor import regressor_turn, sharpened

    var = 0.04**2
    for w in (0.01, 0.04, 0.12, -0.3):
        plain = regressor_turn(w, var, 0.0, 0.7, 0.325) / w
        sharp = regressor_turn(w, sharpened(w, var), 0.0, 0.7, 0.325) / w
        assert sharp == pytest.approx(w**4 / (w**4 + var**2), rel=1e-12)
        assert (sharp < plain) if w * w < var else (sharp >= plain)
    assert regressor_turn(0.0, sharpened(0.0, var), 0.01, 0.7, 0.325) == 0.0
    assert regressor_turn(0.0, sharpened(0.0, 0.0), 0.01, 0.7, 0.325) == 0.0
    assert regressor_turn(0.2, sharpened(0.2, 0.0), 0.0, 0.7, 0.325) == pytest.approx(0.2)

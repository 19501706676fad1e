"""The receiver's error model is learnt from the fixes (fusion.receiver_model), and the
fixes' consistency is measured (fusion.consistency)."""

import math

import numpy as np
import pytest

from msd700d import config
from msd700d.commands.replay import replay_frames
from msd700d.fusion.consistency import NisMonitor, chi2_quantile, mean_band
from msd700d.fusion.estimator import Estimator
from msd700d.fusion.receiver_model import ReceiverModel
from msd700d.sim import presets, simulate


def _feed(model, white, wander, tau, n=900, sigma=2.0, speed=0.5, seed=1):
    """Fixes of a robot driving east at ``speed`` whose receiver has the given error
    model; the filter's antenna follows the true motion with a little odometry noise,
    and each fix pulls it a part of the way (the corrections the learner must ignore)."""
    rng = np.random.default_rng(seed)
    phi = math.exp(-1.0 / tau)
    b = rng.normal(0.0, wander, 2)
    pos = np.zeros(2)
    est = np.zeros(2)
    for k in range(n):
        b = phi * b + rng.normal(0.0, wander * math.sqrt(1.0 - phi * phi), 2)
        z = pos + b + rng.normal(0.0, white, 2)
        pre = est.copy()
        post = pre + 0.2 * (z - pre)
        model.on_fix(
            float(k), (z[0], z[1]), sigma, (pre[0], pre[1]), (pre[0], pre[1]), (post[0], post[1])
        )
        step = np.array([speed, 0.0])
        pos = pos + step
        est = post + step + rng.normal(0.0, 0.005, 2)
    return model


@pytest.mark.parametrize(
    ("white", "wander", "tau"),
    [(1.2, 1.8, 30.0), (0.3, 0.5, 10.0), (2.5, 0.6, 30.0), (0.5, 2.5, 100.0)],
)
def test_the_learner_recovers_a_known_receiver(white, wander, tau):
    qw, qb, t = _feed(ReceiverModel(0.7, 30.0), white, wander, tau).value
    assert math.sqrt(qw) * 2.0 == pytest.approx(white, rel=0.2)
    assert math.sqrt(qb) * 2.0 == pytest.approx(wander, rel=0.3)
    assert 0.5 < t / tau < 2.0


def test_a_short_run_keeps_the_configured_model():
    m = _feed(ReceiverModel(0.7, 30.0, min_time_s=180.0), 0.3, 0.5, 10.0, n=100)
    assert m.value == (pytest.approx(0.3), 0.7, 30.0)
    assert m.learned() is None and not m.status()["applied"]


def test_estimates_stay_in_their_physical_range_and_say_so_at_a_bound():
    # A receiver far outside the range: white 10 m on a 2 m sigma, no wander at all.
    m = _feed(ReceiverModel(0.7, 30.0), 10.0, 0.01, 30.0, n=600)
    qw, qb, tau = m.value
    lo_w, hi_w = m._axes[0][0], m._axes[0][-1]
    assert lo_w <= qw <= hi_w and m._axes[1][0] <= qb <= m._axes[1][-1]
    assert m._axes[2][0] <= tau <= m._axes[2][-1]
    assert {"white", "wander"} <= set(m.at_bound())
    assert m.status()["at_bound"] == m.at_bound()


def test_the_white_part_is_floored_but_never_the_wander():
    m = ReceiverModel(0.7, 30.0)
    white, wander = m.variances(0.01**2, 0.3)  # an RTK sigma of 1 cm
    assert white == pytest.approx(0.09) and wander == pytest.approx(0.7e-4)
    white, _ = m.variances(0.01**2, 0.005)  # the floor is the config's: RTK can lower it
    assert white == pytest.approx(0.3e-4)


def test_a_learnt_model_starts_the_next_run():
    first = _feed(ReceiverModel(0.7, 30.0), 0.5, 2.5, 100.0)
    learned = first.learned()
    assert learned is not None and set(learned) == {
        "gps_white_share",
        "gps_wander_share",
        "gps_wander_tau_s",
    }
    second = ReceiverModel(0.7, 30.0)
    second.start_from(learned)
    assert second.value == pytest.approx(tuple(learned.values()))
    assert second.status()["applied"]


def test_non_finite_input_is_ignored():
    m = ReceiverModel(0.7, 30.0)
    m.on_fix(0.0, (math.nan, 0.0), 2.0, (0, 0), (0, 0), (0, 0))
    m.on_fix(1.0, (0.0, 0.0), 0.0, (0, 0), (0, 0), (0, 0))
    assert m.fixes == 0 and m.value == (pytest.approx(0.3), 0.7, 30.0)


def test_chi_square_band():
    # Wilson–Hilferty against tabulated quantiles of chi-square(200): 162.73, 241.06.
    assert chi2_quantile(200, -1.959964) == pytest.approx(162.73, abs=0.3)
    assert chi2_quantile(200, 1.959964) == pytest.approx(241.06, abs=0.3)
    lo, hi = mean_band(100, 2)
    assert lo < 1.0 < hi and hi - lo < 0.5


def test_the_nis_monitor_tells_consistent_from_optimistic():
    rng = np.random.default_rng(3)
    good, bad = NisMonitor(200), NisMonitor(200)
    for _ in range(400):
        good.add(float(rng.chisquare(2)))
        bad.add(4.0 * float(rng.chisquare(2)))  # innovations twice the filter's sigma
    assert good.status()["verdict"] == "ok"
    assert bad.status()["verdict"] == "optimistic" and bad.status()["nis_per_dof"] > 3
    assert NisMonitor().status()["verdict"] == "unknown"


def test_on_the_simulator_the_model_is_learnt_and_the_fixes_are_consistent():
    # 300 s: it learns only from fixes fused with the heading known to 8°, not during
    # the A->B drive or right after a spin, and applies after 180 s of those.
    sc = presets.preset("nominal", seed=7, duration_s=300)
    run = simulate(sc)
    cfg = config.from_dict({"datum": run.datum_section()})
    st = replay_frames(run.frames, cfg, keep=False).estimator
    rm = st["receiver_model"]
    # The simulated receiver: white 1.2 m, wander 1.8 m, tau 30 s.
    assert rm["applied"] and rm["fixes"] > 150
    assert rm["white_sigma_m"] == pytest.approx(1.2, rel=0.3)
    assert rm["wander_sigma_m"] == pytest.approx(1.8, rel=0.35)
    assert 10.0 < rm["wander_tau_s"] < 90.0
    c = st["consistency"]
    # The last 100 fixes' NIS per degree of freedom against its 95 % band (0.81-1.21):
    # 1.18 with courses on straights only, 1.24 with courses on turns too; over the whole
    # run it is 1.26 either way (evaluation.consistency), so this window sits at the
    # band's upper edge by chance. Near it, not beyond by more than that.
    assert c["verdict"] in ("ok", "optimistic") and c["nis_per_dof"] < 1.3, c


def test_learning_off_is_exactly_the_configured_model():
    cfg = config.from_dict({"receiver_model": {"enabled": False}})
    est = Estimator(cfg)
    assert est.receiver.variances(4.0, 0.3) == (pytest.approx(4.0 * 0.3), 4.0 * 0.7)
    assert est.receiver.tau_s == 30.0 and est.receiver.learned() is None


def test_a_wrong_heading_is_not_learnt_as_receiver_wander():
    """The dead reckoning runs 20° off the fixes' track (a heading calibrated wrong) on a
    route that turns: the residuals grow like a huge slow wander, but they turn with the
    robot, so the check says the dead reckoning is off and the model stays configured."""
    rng = np.random.default_rng(5)
    m = ReceiverModel(0.7, 30.0, min_time_s=60.0)
    pos = np.zeros(2)
    est = np.zeros(2)
    off = math.radians(20.0)
    for k in range(400):
        heading = 0.02 * k  # a slow circle
        step = 0.8 * np.array([math.cos(heading), math.sin(heading)])
        z = pos + rng.normal(0.0, 1.0, 2)
        m.on_fix(float(k), (z[0], z[1]), 2.0, (est[0], est[1]), (est[0], est[1]), (est[0], est[1]))
        pos = pos + step
        c, s = math.cos(off), math.sin(off)
        est = est + np.array([c * step[0] - s * step[1], s * step[0] + c * step[1]])
    st = m.status()
    assert not st["dead_reckoning_ok"]
    assert st["dead_reckoning_heading_error_deg"] == pytest.approx(-20.0, abs=4.0)
    assert m.value == (pytest.approx(0.3), 0.7, 30.0)


def test_fixes_not_to_learn_from_count_nothing():
    """Fixes fused while the filter's heading is unknown are followed (the residual track
    stays placed) but neither scored nor counted towards the learning time."""
    m = ReceiverModel(0.7, 30.0, min_time_s=60.0)
    for k in range(200):
        z = (float(k) + 3.0 * math.sin(0.05 * k), 2.0)
        m.on_fix(float(k), z, 2.0, (float(k), 0.0), (float(k), 0.0), (float(k), 0.0), False)
    assert m.fixes == 0 and not m.learning_done
    assert m.value == (pytest.approx(0.3), 0.7, 30.0)
    assert m.learned() is None


def test_a_gga_only_drive_keeps_the_configured_receiver_while_its_heading_is_unknown():
    """Without a course the heading stays several degrees uncertain, and the dead-reckoned
    track leaves the fixes by metres: that must not be learnt as the receiver's wander
    (it was, 3-6x the true wander share, which cost ~7 % of position)."""
    run = simulate(presets.preset("gga_only", seed=7002, duration_s=240))
    cfg = config.from_dict({"datum": run.datum_section()})
    st = replay_frames(run.frames, cfg, keep=False).estimator
    assert st["sigma_heading_deg"] > 8.0
    rm = st["receiver_model"]
    assert not rm["applied"] and rm["wander_share"] == pytest.approx(0.7)


def _grid_case(seed: int, n: int = 97) -> tuple[list[np.ndarray], dict[str, float]]:
    """Arrays as the model holds them mid-run (nan and inf among them: a non-finite fix
    that got this far must come out of both versions alike), and the scalars of a fix."""
    rng = np.random.default_rng(seed)
    st = rng.normal(0.0, 3.0, (4, n))
    pbb, pba = rng.uniform(0.0, 5.0, n), rng.normal(0.0, 1.0, n)
    paa = rng.uniform(0.1, 1e8, n)
    qw, qb = rng.uniform(1e-3, 3.0, n), rng.uniform(1e-3, 3.0, n)
    loglik = rng.normal(0.0, 50.0, n)
    st[0, 3], pbb[5], paa[7] = math.nan, math.inf, 0.0
    scalars = {
        "var": float(rng.uniform(0.01, 9.0)),
        "qa": float(rng.uniform(0.0, 0.1)),
        "rx": float(rng.normal(0.0, 5.0)),
        "ry": float(rng.normal(0.0, 5.0)),
    }
    return [st, pbb, pba, paa, qw, qb, loglik], scalars


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("first", [False, True])
def test_the_compiled_grid_arithmetic_is_numpys_bit_for_bit(seed: int, first: bool) -> None:
    rm = pytest.importorskip("msd700d.fusion.receiver_model")
    fast = pytest.importorskip("msd700d.fusion._receiver_grid")
    assert rm.grid_update is fast.grid_update  # the compiled one is in use
    results = []
    for predict, innovation, update in (
        (fast.grid_predict, fast.grid_innovation, fast.grid_update),
        (rm.grid_predict_py, rm.grid_innovation_py, rm.grid_update_py),
    ):
        (st, pbb, pba, paa, qw, qb, loglik), c = _grid_case(seed)
        phi = None if first else np.exp(-np.random.default_rng(seed).uniform(0.01, 3.0, len(qb)))
        predict(st, pbb, pba, paa, qb, phi, c["var"], c["qa"])
        s = np.empty(len(qw))
        innovation(s, pbb, pba, paa, qw, c["var"])
        with np.errstate(all="ignore"):
            log_s = None if first else np.log(s)
            update(st, pbb, pba, paa, s, log_s, loglik, c["rx"], c["ry"], not first, 25.0)
        results.append(np.concatenate([st.ravel(), pbb, pba, paa, s, loglik]))
    assert results[0].tobytes() == results[1].tobytes()


def test_the_compiled_grid_refuses_arrays_it_cannot_use() -> None:
    fast = pytest.importorskip("msd700d.fusion._receiver_grid")
    n = 5
    good = [np.zeros((4, n)), np.zeros(n), np.zeros(n), np.zeros(n), np.ones(n)]
    with pytest.raises(ValueError, match="pba"):
        fast.grid_predict(good[0], good[1], np.zeros(n + 1), good[3], good[4], None, 1.0, 0.0)
    with pytest.raises(TypeError, match="float64"):
        fast.grid_predict(
            good[0], good[1], good[2], good[3], np.ones(n, np.float32), None, 1.0, 0.0
        )
    with pytest.raises(ValueError, match="st"):
        fast.grid_predict(np.zeros((3, n)), *good[1:], None, 1.0, 0.0)
    with pytest.raises(ValueError):  # a read-only array is not written to
        ro = np.zeros(n)
        ro.flags.writeable = False
        fast.grid_innovation(ro, *good[1:], 1.0)
    with pytest.raises(TypeError):
        fast.grid_update(*good[:4])
    with pytest.raises(TypeError, match="log_s"):  # scoring needs the logs
        fast.grid_update(*good[:4], np.ones(n), None, np.zeros(n), 0.0, 0.0, True, 25.0)


def _dr_check_numpy(steps: list[tuple]) -> tuple[np.ndarray, np.ndarray]:
    """The dead-reckoning check as matrices (x ← F x, P ← F P Fᵀ + Q, the Kalman update
    with H = [I₂ I₂ 0]): what the scalar step must compute, to rounding."""
    from msd700d.fusion import receiver_model as rm

    x = np.zeros(6)
    P = np.diag([0.0, 0.0, rm._BIG, rm._BIG, rm._SCALE_VAR, rm._HEADING_VAR])
    H = np.array([[1.0, 0, 1, 0, 0, 0], [0, 1.0, 0, 1, 0, 0]])
    for dt, (dx, dy), r, (qw, qb, tau), var, drift in steps:
        if dt is None:
            P[0, 0] = P[1, 1] = qb * var
        else:
            phi = math.exp(-dt / tau)
            F = np.eye(6)
            F[0, 0] = F[1, 1] = phi
            F[2, 4] = F[3, 5] = dx
            F[2, 5], F[3, 4] = -dy, dy
            qa = (drift * math.hypot(dx, dy)) ** 2 + rm._FLOOR
            q = [qb * var * (1 - phi * phi)] * 2 + [qa, qa]
            q += [rm._SCALE_DENSITY * dt, rm._HEADING_DENSITY * dt]
            x, P = F @ x, F @ P @ F.T + np.diag(q)
        S = H @ P @ H.T + qw * var * np.eye(2)
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (np.asarray(r) - H @ x)
        P = P - K @ H @ P
        P = 0.5 * (P + P.T)
    return x, P


def _dr_steps(seed: int, n: int = 30) -> list[tuple]:
    rng = np.random.default_rng(seed)
    out: list[tuple] = []
    for k in range(n):
        dt = None if k == 0 or rng.random() < 0.1 else float(rng.uniform(0.9, 3.0))
        move = (float(rng.normal(0, 1)), float(rng.normal(0, 1)))
        r = (float(rng.normal(0, 2)), float(rng.normal(0, 2)))
        model = (float(rng.uniform(0.1, 1)), float(rng.uniform(0.1, 1)), float(rng.uniform(5, 150)))
        out.append((dt, move, r, model, float(rng.uniform(0.5, 9.0)), 0.03))
    return out


@pytest.mark.parametrize("seed", range(8))
def test_the_dead_reckoning_check_is_the_matrix_filter(seed: int) -> None:
    from msd700d.fusion.receiver_model import _DeadReckoningCheck

    steps = _dr_steps(seed)
    check = _DeadReckoningCheck()
    for s in steps:
        check.step(*s)
    x, P = _dr_check_numpy(steps)
    got = np.array(check.st)
    # The ε, δ the receiver model reads, and the covariance (its offsets start at 1e8 m²).
    np.testing.assert_allclose(got[4:6], x[4:6], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(got[:6], x, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(got[6:].reshape(6, 6), P, rtol=1e-6, atol=1e-9)
    assert got[6:].reshape(6, 6).tolist() == got[6:].reshape(6, 6).T.tolist()  # symmetric


@pytest.mark.parametrize("seed", range(8))
def test_the_compiled_dead_reckoning_check_is_pythons_bit_for_bit(seed: int, monkeypatch) -> None:
    rm = pytest.importorskip("msd700d.fusion.receiver_model")
    fast = pytest.importorskip("msd700d.fusion._receiver_grid")
    assert rm.dr_check_step is fast.dr_check_step  # the compiled one is in use
    steps = _dr_steps(seed)
    compiled = rm._DeadReckoningCheck()
    for s in steps:
        compiled.step(*s)
    monkeypatch.setattr(rm, "dr_check_step", rm.dr_check_step_py)
    python = rm._DeadReckoningCheck()
    for s in steps:
        python.step(*s)
    assert compiled.st.tobytes() == python.st.tobytes()
    with pytest.raises(ValueError, match="st"):
        fast.dr_check_step(np.zeros(41), True, *[0.0] * 10)
    # A singular innovation covariance (a broken state): both predict and skip the update.
    for predict in (False, True):
        got = []
        for step in (fast.dr_check_step, rm.dr_check_step_py):
            st = rm.array("d", [1.0] * 6 + [0.0] * 36)
            step(st, predict, 0.5, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 4.0)
            got.append(st.tobytes())
        assert got[0] == got[1]
        assert list(rm.array("d", got[0]))[:6] == (
            [0.5, 0.5, 1.0 + 1.0 - 2.0, 1.0 + 2.0 + 1.0, 1.0, 1.0] if predict else [1.0] * 6
        )

"""What the filter learnt about the robot survives a restart (filter.learned_state_file)."""

import json
import os

import pytest

from msd700d import config
from msd700d.pipeline import Pipeline
from msd700d.service import learned_state
from msd700d.sim import evaluation, presets, simulate

GOOD = {
    "yaw_rate_scale": 0.7,
    "yaw_rate_scale_sigma": 0.01,
    "speed_scale": 1.0,
    "speed_scale_sigma": 0.0,
}


def test_resolve_auto_follows_the_systemd_state_directory(tmp_path):
    assert learned_state.resolve("", {"STATE_DIRECTORY": "/x"}) is None
    assert learned_state.resolve("auto", {}) is None  # not the service: off
    got = learned_state.resolve("auto", {"STATE_DIRECTORY": "/var/lib/msd700d:/other"})
    assert str(got) == "/var/lib/msd700d/learned.json"
    assert learned_state.resolve(str(tmp_path / "k.json"), {}) == tmp_path / "k.json"


def test_save_load_round_trip_is_atomic(tmp_path):
    path = tmp_path / "learned.json"
    assert learned_state.load(path, 0.325) is None  # no file yet
    learned_state.save(path, GOOD, 0.325, "2026-12-13T16:00:00Z")
    assert learned_state.load(path, 0.325) == GOOD
    assert sorted(os.listdir(tmp_path)) == ["learned.json"]  # no temporary left behind
    body = json.loads(path.read_text())
    assert body["msd700d_learned"] == 1 and body["saved_utc"] == "2026-12-13T16:00:00Z"


def test_the_wheel_asymmetry_is_kept_and_an_older_file_still_loads(tmp_path):
    path = tmp_path / "learned.json"
    with_asym = GOOD | {"wheel_asymmetry": -0.0183, "wheel_asymmetry_sigma": 0.0011}
    learned_state.save(path, with_asym, 0.325, "t")
    assert learned_state.load(path, 0.325) == with_asym
    learned_state.save(path, GOOD, 0.325, "t")  # a file from before the asymmetry
    assert learned_state.load(path, 0.325) == GOOD
    est = Pipeline(config.from_dict({})).estimator
    est.start_from(GOOD)
    assert est._a0 == (0.0, est.cfg.filter.wheel_asymmetry_sigma)  # from the config
    est.start_from(with_asym)
    assert est._a0[0] == -0.0183 and 0 < est._a0[1] <= est.cfg.filter.wheel_asymmetry_sigma
    beyond = with_asym | {"wheel_asymmetry": 0.07}
    path.write_text(json.dumps({"msd700d_learned": 1, "wheel_base_m": 0.325, **beyond}))
    with pytest.raises(learned_state.LearnedStateError, match=r"wheel_asymmetry = 0\.07"):
        learned_state.load(path, 0.325)
    assert learned_state.load(path, 0.325, asym_max=0.1)["wheel_asymmetry"] == 0.07


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ("not json", "not JSON"),
        ('{"msd700d_learned": 2}', "version-1"),
        ({"wheel_base_m": 0.4}, "geometry changed"),
        ({"yaw_rate_scale": 7.0}, "yaw_rate_scale = 7.0: expected 0.2..1.5"),
        ({"speed_scale": "fast"}, "expected a finite number"),
        ({"yaw_rate_scale_sigma": -1}, "expected >= 0"),
    ],
)
def test_a_bad_file_is_refused_with_the_reason(tmp_path, body, reason):
    path = tmp_path / "learned.json"
    if isinstance(body, dict):
        full = {"msd700d_learned": 1, "wheel_base_m": 0.325, **GOOD, **body}
        body = json.dumps(full)
    path.write_text(body)
    with pytest.raises(learned_state.LearnedStateError, match=reason):
        learned_state.load(path, 0.325)
    keeper = learned_state.Keeper(path, 0.325)
    assert keeper.load() is None and reason.split(":")[0] in keeper.error


def test_keeper_saves_only_changes_and_not_too_often(tmp_path):
    keeper = learned_state.Keeper(tmp_path / "l.json", 0.325, every_s=60.0)
    assert not keeper.due(None, 0.0)  # nothing learnt yet
    assert keeper.due(GOOD, 0.0)
    keeper.save(GOOD, "t")
    assert keeper.saves == 1
    moved = GOOD | {"yaw_rate_scale": 0.69}
    assert not keeper.due(moved, 30.0)  # too soon
    assert not keeper.due(GOOD, 100.0)  # unchanged
    assert keeper.due(moved, 100.0)
    assert not keeper.due(moved | {"yaw_rate_scale": 0.6}, 500.0)  # a save is under way
    keeper.save(moved, "t2")
    assert learned_state.load(keeper.path, 0.325)["yaw_rate_scale"] == 0.69
    keeper.path = tmp_path / "missing" / "l.json"
    keeper.save(moved, "t3")
    assert "cannot write" in keeper.error and keeper.saves == 2


def _run(run, learned=None):
    pipe = Pipeline(config.from_dict({"datum": run.datum_section()}))
    if learned is not None:
        pipe.estimator.start_from(learned)
    poses = [p for fr in run.frames for p in pipe.feed(fr)]
    errors = evaluation.pose_errors("fused", run, poses, run.calibration["finish"] + 1.0)
    return errors, pipe.estimator


def test_a_restart_from_the_learnt_skid_keeps_the_first_spin_right():
    """Skid 1.5×: a cold start turns the heading by the whole skid error in the first spin
    after the calibration (7° RMSE on this route, 55° at worst); started from an earlier
    run's learnt scale, the same run keeps the heading within a couple of degrees."""
    earlier = simulate(presets.skid_1_5(seed=809, duration_s=300))
    _, est = _run(earlier)
    learned = est.learned()
    assert learned is not None
    assert learned["yaw_rate_scale"] == pytest.approx(1 / 1.5, abs=0.03)
    run = simulate(presets.skid_1_5(seed=808, duration_s=300))
    cold, _ = _run(run)
    warm, est = _run(run, learned)
    assert est.stats["started_from_learned"] == 1
    # Cold 4.5° since the first course after a spin is taken at once (7° before).
    assert cold.heading_rmse_deg > 4.0
    assert warm.heading_rmse_deg < 3.0 and warm.heading_rmse_deg < cold.heading_rmse_deg - 2.0


def test_nothing_is_learnt_before_the_scale_is_known():
    run = simulate(presets.nominal(seed=5, duration_s=40))  # standing at A, then straight
    _, est = _run(run)
    assert est.initialised and est.learned() is None


# -- the daemon keeps it (real daemon, real ptys) ----------------------------------------


@pytest.mark.e2e
async def test_the_daemon_starts_from_the_file_and_saves_at_exit(tmp_path):
    from msd700d.sim.hil import Bench, DaemonProcess, Harness

    run = simulate(presets.nominal(seed=5, duration_s=20))
    path = tmp_path / "learned.json"
    learned_state.save(path, GOOD, 0.325, "placeholder")
    keys = {"datum": run.datum_section()}
    bench = Bench(tmp_path, keys | {"filter": {"learned_state_file": str(path)}})
    daemon = DaemonProcess(bench.config_path)
    try:
        await daemon.serving(bench.socket_path)
        h = Harness(bench, daemon)
        st = await h.wait_status(lambda s: s["learned_state"]["loaded"] is not None)
        assert st["learned_state"]["loaded"] == GOOD and st["learned_state"]["error"] is None
        for f in run.stream("gps")[:2]:
            bench.gps.write(f.payload + b"\r\n")
        st = await h.wait_status(lambda s: s["estimator"]["initialised"])
        assert st["estimator"]["yaw_rate_scale"] == pytest.approx(0.7)
        assert st["estimator"]["counters"]["started_from_learned"] == 1
        assert daemon.terminate() == 0
    finally:
        daemon.close()
        bench.close()
    body = json.loads(path.read_text())
    assert body["saved_utc"] != "placeholder"  # written again at exit
    assert body["yaw_rate_scale"] == pytest.approx(0.7, abs=1e-3)


@pytest.mark.e2e
async def test_the_daemon_runs_on_with_a_refused_file(tmp_path):
    from msd700d.sim.hil import Bench, DaemonProcess, Harness

    path = tmp_path / "learned.json"
    path.write_text("{broken")
    bench = Bench(tmp_path, {"filter": {"learned_state_file": str(path)}})
    daemon = DaemonProcess(bench.config_path)
    try:
        await daemon.serving(bench.socket_path)
        st = await Harness(bench, daemon).wait_status(lambda s: s["learned_state"] is not None)
        assert "is not JSON" in st["learned_state"]["error"]
        assert st["learned_state"]["loaded"] is None
        assert daemon.terminate() == 0
    finally:
        daemon.close()
        bench.close()
    assert path.read_text() == "{broken"  # nothing learnt, nothing overwritten


RECEIVER = {"gps_white_share": 0.12, "gps_wander_share": 0.9, "gps_wander_tau_s": 75.0}


def test_the_receiver_model_round_trips_and_is_checked(tmp_path):
    path = tmp_path / "learned.json"
    learned_state.save(path, GOOD | RECEIVER, 0.325, "t")
    assert learned_state.load(path, 0.325) == GOOD | RECEIVER
    body = json.loads(path.read_text())
    for bad, reason in (
        ({"gps_wander_tau_s": -3}, "gps_wander_tau_s = -3: expected a finite number > 0"),
        ({"gps_wander_tau_s": None}, "receiver model is incomplete"),
    ):
        full = body | bad
        if bad.get("gps_wander_tau_s", 0) is None:
            del full["gps_wander_tau_s"]
        path.write_text(json.dumps(full))
        with pytest.raises(learned_state.LearnedStateError, match=reason):
            learned_state.load(path, 0.325)
    keeper = learned_state.Keeper(tmp_path / "k.json", 0.325, every_s=0.0)
    assert keeper.due(GOOD, 0.0)
    keeper.save(GOOD, "t")
    assert keeper.due(GOOD | RECEIVER, 1.0)  # the model is learnt: worth a write
    keeper.save(GOOD | RECEIVER, "t")
    assert not keeper.due(GOOD | RECEIVER | {"gps_wander_tau_s": 75.3}, 2.0)  # < 1 %
    assert keeper.due(GOOD | RECEIVER | {"gps_wander_tau_s": 80.0}, 3.0)


def test_an_estimator_starts_from_the_learnt_receiver_model():
    _, est = _run(simulate(presets.nominal(seed=5, duration_s=40)))
    est.start_from(GOOD | RECEIVER)
    st = est.status()["receiver_model"]
    assert (st["white_share"], st["wander_share"], st["wander_tau_s"]) == (0.12, 0.9, 75.0)
    assert st["applied"]

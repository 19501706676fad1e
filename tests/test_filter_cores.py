"""The daemon's estimator gives the same track on either filter core: the compiled one
the install builds and the pure-Python one a machine without a compiler falls back to."""

import pytest

from msd700d import config
from msd700d.commands.replay import replay_file
from msd700d.fusion import augmented, estimator
from msd700d.sim import presets, simulate, write_log

pytestmark = pytest.mark.skipif(
    augmented.IMPLEMENTATION != "c", reason="the extension is not built: one core only"
)


def _replay(path, cfg, core, monkeypatch):
    with monkeypatch.context() as m:
        m.setattr(estimator, "AugmentedEkf", core)
        res = replay_file(str(path), cfg, keep=True)
    return res


@pytest.mark.parametrize("preset", ["latency", "outages"])
def test_replay_on_both_cores_agrees(preset, tmp_path, monkeypatch):
    # latency: the history rewinds every fix (snapshots, restore); outages: resets, gating.
    run = simulate(getattr(presets, preset)(seed=21, duration_s=240))
    path = tmp_path / "run.log"
    write_log(run, path)
    keys = {"datum": run.datum_section()}
    if preset == "latency":
        keys |= {"robot": {"gps_offset_m": 0.35}, "gps": {"delay_s": 0.35}}
    cfg = config.from_dict(keys)
    fast = _replay(path, cfg, augmented.CAugmentedEkf, monkeypatch)
    slow = _replay(path, cfg, augmented.PyAugmentedEkf, monkeypatch)
    assert len(fast.poses) == len(slow.poses) > 5000
    worst = max(
        max(abs(a.x - b.x), abs(a.y - b.y), abs(a.yaw - b.yaw))
        for a, b in zip(fast.poses, slow.poses, strict=True)
    )
    assert worst < 1e-6, worst
    assert fast.estimator["counters"] == slow.estimator["counters"]
    assert fast.estimator["counters"]["fixes_used"] > 100
    assert [p.calibrated for p in fast.poses] == [p.calibrated for p in slow.poses]

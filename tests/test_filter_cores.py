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

"""The compiled odometry sample (``fusion/_odofast.c``) against its Python twin
(``fusion.odo_sample.odo_sample_py``: the decoder's ``canonical_dt`` and the estimator's
``on_wheel_speeds``): the same poses byte for byte, the same counters, status and history,
on the simulator's presets, on either filter core, and on fuzzed sample sequences that
reach every branch the compiled path hands back to Python."""

from __future__ import annotations

import dataclasses
import io
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d import config
from msd700d.commands.replay import ReplayResult, replay_file, replay_lines
from msd700d.fusion.augmented import PyAugmentedEkf
from msd700d.fusion.odo_sample import odo_sample_py
from msd700d.protocol.pose_json import encode_pose_py
from msd700d.sim import presets, simulate, write_log

fast = pytest.importorskip("msd700d.fusion._odofast")


def _log(tmp_path_factory: Any, name: str, seed: int, duration: float) -> tuple[Any, list[bytes]]:
    sc = presets.preset(name, seed, duration)
    run = simulate(dataclasses.replace(sc, odo=dataclasses.replace(sc.odo, rate_hz=100.0)))
    path = tmp_path_factory.mktemp("odofast") / f"{name}.log"
    write_log(run, path)
    sections: dict[str, Any] = {"datum": run.datum_section()}
    if sc.robot.gps_offset_m:
        sections["robot"] = {"gps_offset_m": sc.robot.gps_offset_m}
    if sc.gps.latency_s:
        sections["gps"] = {"delay_s": sc.gps.latency_s}
    return config.from_dict(sections), path.read_bytes().splitlines(True)


def _replay(cfg: Any, lines: list[bytes], sample: Any, core: Any = None) -> tuple[bytes, Any, int]:
    out = io.BytesIO()
    handed = [0]

    def counted(*args: Any) -> Any:
        # The first call of each replay wraps the estimator's method: from then on the
        # compiled path's hand-overs are counted.
        est = args[1]
        if "on_wheel_speeds" not in vars(est):
            method = est.on_wheel_speeds

            def on_wheel_speeds(*a: Any) -> Any:
                handed[0] += 1
                return method(*a)

            est.on_wheel_speeds = on_wheel_speeds
        return sample(*args)

    res = replay_lines(lines, cfg, out, keep=True, core=core, sample=counted)
    return out.getvalue(), res, handed[0]


def _history(res: ReplayResult) -> list[tuple[Any, ...]]:
    h = res.pipeline.estimator.history  # type: ignore[union-attr]
    return [(e.t, e.kind, e.data, e.snapshot, e.turn) for e in h._events]


# (preset, seed, s): the common case; chords live (no course); a broken encoder (its side
# held, found implausible, the fallback); the RTK noise set; gaps; a lever arm and delay;
# a carpark's stops and turns at standstill.
CASES = [
    ("nominal", 7000, 120.0),
    ("gga_only", 7001, 120.0),
    ("broken_encoder", 7009, 150.0),
    ("rtk", 7002, 120.0),
    ("outages", 7004, 240.0),
    ("latency", 7007, 90.0),
    ("carpark", 5002, 150.0),
    ("slip", 7010, 90.0),
]


@pytest.mark.parametrize("name,seed,duration", CASES)
def test_compiled_sample_replays_like_the_python_one(
    tmp_path_factory, name, seed, duration
) -> None:
    cfg, lines = _log(tmp_path_factory, name, seed, duration)
    want, want_res, _ = _replay(cfg, lines, odo_sample_py)
    got, res, handed = _replay(cfg, lines, fast.odo_sample)
    assert got == want and want.count(b"\n") > 5000
    assert res.n_poses == want_res.n_poses and res.frames == want_res.frames
    assert repr(res.estimator) == repr(want_res.estimator)  # status, counters: nan-safe
    assert res.tallies == want_res.tallies
    assert _history(res) == _history(want_res)
    est, want_est = res.pipeline.estimator, want_res.pipeline.estimator  # type: ignore[union-attr]
    assert est.last_pose == want_est.last_pose
    assert repr(est.wheels._last) == repr(want_est.wheels._last)
    assert est.wheels._changed == want_est.wheels._changed
    assert est.scale_regressor._mean == want_est.scale_regressor._mean
    st_a, st_b = est.standstill, want_est.standstill
    assert (st_a._t, st_a._dl, st_a._dr, st_a.windows) == (
        st_b._t,
        st_b._dl,
        st_b._dr,
        st_b.windows,
    )
    assert est._chords_were_live == want_est._chords_were_live
    # The compiled path took the samples, not the Python method (rtk: its noise set
    # hands the samples after a fixed fix back; broken_encoder: those after a side is
    # found implausible).
    samples = res.tallies["odo"]["used"]
    assert handed < {"rtk": 0.95, "broken_encoder": 0.9}.get(name, 0.25) * samples


def test_compiled_sample_on_the_python_core(tmp_path_factory) -> None:
    cfg, lines = _log(tmp_path_factory, "nominal", 7003, 60.0)
    want, want_res, _ = _replay(cfg, lines, odo_sample_py, PyAugmentedEkf)
    got, res, handed = _replay(cfg, lines, fast.odo_sample, PyAugmentedEkf)
    assert got == want and want.count(b"\n") > 4000
    assert repr(res.estimator) == repr(want_res.estimator)
    assert handed < 0.25 * res.tallies["odo"]["used"]


@pytest.fixture(scope="module")
def started(tmp_path_factory) -> tuple[Any, list[bytes]]:
    """A log's first 20 s: the estimator initialised by its first fixes."""
    cfg, lines = _log(tmp_path_factory, "nominal", 7005, 20.0)
    return cfg, lines


def _two(started: Any) -> tuple[Any, Any]:
    cfg, lines = started
    return replay_lines(lines, cfg), replay_lines(lines, cfg)


# Samples: a counter step (0: a duplicate; large: a gap), two speeds (standing, creeping,
# driving, a side stuck, beyond the limit, not finite).
_SPEEDS = st.one_of(
    st.sampled_from([0.0, -0.0, 0.01, 0.04, 0.2, 1.0, -1.0, 3.5, 99.0, math.inf, math.nan]),
    st.floats(-2.0, 2.0),
)
_SAMPLES = st.lists(
    st.tuples(
        st.sampled_from([10, 10, 10, 10, 20, 0, 700, 5000, 2**32 - 10]),
        _SPEEDS,
        _SPEEDS,
        st.integers(0, 3),  # repeat the sample's speeds this many more times
    ),
    min_size=1,
    max_size=60,
)


@settings(max_examples=60, deadline=None)
@given(samples=_SAMPLES, yaw=st.sampled_from([None, math.pi, -math.pi, 0.0, -0.0, -1e-17, 1e-300]))
def test_fuzzed_samples_alike(started, samples, yaw) -> None:
    a, b = _two(started)
    pipes = [a.pipeline, b.pipeline]
    if yaw is not None:  # headings at the edges of [0, 360)
        for p in pipes:
            p.estimator.ekf.set_yaw(yaw, 0.01)  # type: ignore[union-attr]
    t_ms = pipes[0].decoders.odo._last_ms or 0  # type: ignore[union-attr]
    t = pipes[0].estimator._last_odo_t
    for step, vl, vr, repeat in samples:
        for _ in range(repeat + 1):
            t_ms = (t_ms + step) % 2**32
            t += max(step, 1) / 1000.0
            got = fast.odo_sample(pipes[0].decoders.odo, pipes[0].estimator, t, t_ms, vl, vr)
            want = odo_sample_py(pipes[1].decoders.odo, pipes[1].estimator, t, t_ms, vl, vr)
            assert type(got) is type(want)
            if want is not None and want is not False:
                assert encode_pose_py(got) == encode_pose_py(want)
                assert repr(got) == repr(want)
    ea, eb = pipes[0].estimator, pipes[1].estimator
    assert repr(ea.status()) == repr(eb.status())
    assert pipes[0].decoders.odo.tally == pipes[1].decoders.odo.tally  # type: ignore[union-attr]
    assert repr(_history(a)) == repr(_history(b))


def test_far_from_the_geodetic_reference(started) -> None:
    """A pose beyond the linearisation's reach goes through LocalFrame.to_geodetic."""
    a, b = _two(started)
    for res in (a, b):
        ekf = res.pipeline.estimator.ekf  # type: ignore[union-attr]
        s = list(ekf.s)
        s[0] += 500.0
        ekf.reset(s, [1.0] * len(s))
    t_ms = a.pipeline.decoders.odo._last_ms  # type: ignore[union-attr]
    args = (a.pipeline.estimator._last_odo_t + 0.01, t_ms + 10, 0.5, 0.52)  # type: ignore[union-attr]
    got = fast.odo_sample(a.pipeline.decoders.odo, a.pipeline.estimator, *args)  # type: ignore[union-attr]
    want = odo_sample_py(b.pipeline.decoders.odo, b.pipeline.estimator, *args)  # type: ignore[union-attr]
    assert got is not None and encode_pose_py(got) == encode_pose_py(want)
    assert a.pipeline.estimator.frame._ref == b.pipeline.estimator.frame._ref  # type: ignore[union-attr]


def test_wrong_arguments_are_a_type_error(started) -> None:
    a, _ = _two(started)
    dec, est = a.pipeline.decoders.odo, a.pipeline.estimator  # type: ignore[union-attr]
    with pytest.raises(TypeError):
        fast.odo_sample(dec, est, 1.0, 10, 0.5)
    with pytest.raises(TypeError):
        fast.odo_sample(dec, est, 1, 10, 0.5, 0.5)  # an int time: not what the log gives


def test_compiled_pose_is_the_estimators(started) -> None:
    """``_odofast.pose`` (the compiled sample's pose, timed by tools/stage_budget.py) is
    ``Estimator._pose``, ``last_pose`` too, at any yaw."""
    a, b = _two(started)
    ea, eb = a.pipeline.estimator, b.pipeline.estimator  # type: ignore[union-attr]
    for yaw in (0.3, -math.pi, math.pi, -0.0, -1e-17):
        for e in (ea, eb):
            e.ekf.set_yaw(yaw, 0.01)
        t = ea._last_odo_t + 0.5
        got, want = fast.pose(ea, t), eb._pose(t)
        assert repr(got) == repr(want) and ea.last_pose == got
        assert encode_pose_py(got) == encode_pose_py(want)


_HIDDEN = """
import importlib.abc, sys
class Hide(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.rsplit(".", 1)[-1] in ("_odofast", "_fastcodec", "_ekf7", "_receiver_grid"):
            raise ImportError(name)
sys.meta_path.insert(0, Hide())
from msd700d import config
from msd700d.commands.replay import replay_file
from msd700d.fusion import odo_sample
assert odo_sample.odo_sample is odo_sample.odo_sample_py, odo_sample.odo_sample
assert odo_sample.pose is odo_sample.pose_py
replay_file(sys.argv[1], config.load(sys.argv[2]), sys.stdout.buffer)
"""


def test_without_the_compiled_parts_replay_takes_the_twins() -> None:
    """No compiler, no ``.so``: the twins run, and the replay is the compiled one's."""
    golden = Path(__file__).parent / "data" / "golden"
    log, cfg = str(golden / "nominal.log"), str(golden / "nominal.toml")
    r = subprocess.run(
        [sys.executable, "-c", _HIDDEN, log, cfg], capture_output=True, check=False, timeout=600
    )
    assert r.returncode == 0, r.stderr.decode()
    want = io.BytesIO()
    replay_file(log, config.load(cfg), want)
    assert r.stdout == want.getvalue() and want.getvalue().count(b"\n") > 1000

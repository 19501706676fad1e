"""Replay's odometry fast path (a canonical ``$ODOM`` log line framed and decoded in one
call) against the general path: the same poses byte for byte, the same counts, on the
compiled line parser and on its pure-Python twin."""

from __future__ import annotations

import dataclasses
import io
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d import config
from msd700d.commands.replay import replay_frames, replay_lines
from msd700d.fusion.odo_sample import odo_sample, odo_sample_py
from msd700d.protocol.odom import encode_odom
from msd700d.recording import rawlog
from msd700d.recording.rawlog import LogStats, odo_log_line_py, parse_lines
from msd700d.sim import presets, simulate, write_log

_STAMPS = st.sampled_from([b"12.500000", b"0", b"7.", b"1234567890123456.25", b"1" * 17, b"-1"])
_PAYLOADS = st.one_of(
    st.builds(encode_odom, st.integers(0, 2**32 + 5), st.floats(), st.floats()),
    st.builds(encode_odom, st.integers(0, 99), st.floats(-3, 3), st.floats(-3, 3)).map(
        lambda p: p.replace(b"$", b"\\x24", 1)
    ),
    st.binary(max_size=30),
)
_LINES = st.builds(
    lambda t, stream, payload, end: t + b" " + stream + b" " + payload + end,
    _STAMPS,
    st.sampled_from([b"odo", b"gps", b"od", b"odo "]),
    _PAYLOADS,
    st.sampled_from([b"\n", b"\r\n", b"", b"\r", b"\r\r\n", b"\n\n"]),
)


@settings(max_examples=1500, deadline=None)
@given(line=_LINES)
def test_compiled_odo_log_line_matches_python(line: bytes) -> None:
    fast = pytest.importorskip("msd700d.protocol._fastcodec")
    assert fast.odo_log_line(line) == odo_log_line_py(line)


@settings(max_examples=300, deadline=None)
@given(line=_LINES)
def test_odo_log_line_gives_what_the_reader_and_decoder_give(line: bytes) -> None:
    parsed = odo_log_line_py(line)
    frames = list(parse_lines([line]))
    if parsed is not None:
        (frame,) = frames
        assert frame.stream == "odo" and frame.t == parsed[0]
        assert rawlog.canonical_odom_py(frame.payload) == parsed[1:]


@settings(max_examples=1500, deadline=None)
@given(line=_LINES)
def test_compiled_log_line_matches_python(line: bytes) -> None:
    fast = pytest.importorskip("msd700d.protocol._fastcodec")
    got, want = fast.log_line(line), rawlog.log_line_py(line)
    assert got == want
    if got is not None:  # by repr too: the sign of a zero time counts
        assert repr(got[0]) == repr(want[0]) and type(got[2]) is bytes  # type: ignore[index]


@settings(max_examples=500, deadline=None)
@given(line=_LINES)
def test_log_line_gives_the_frame_the_reader_gives(line: bytes) -> None:
    split = rawlog.log_line_py(line)
    stats = LogStats()
    frames = list(parse_lines([line], stats))
    if split is not None:
        (frame,) = frames
        assert (frame.t, frame.stream, frame.payload) == split
        assert stats.lines == 1 and not stats.bad_lines and not stats.torn
    elif frames:  # only an escaped payload is a frame the split leaves to the reader
        assert b"\\" in line


def _damaged(lines: list[bytes], seed: int) -> list[bytes]:
    """The log with what a reader must count: garbage, unknown streams, bad and good
    escapes, CRLF, blank lines, duplicates, comments."""
    rng = random.Random(seed)
    out = [lines[0]]
    for line in lines[1:]:
        r = rng.random()
        if r < 0.01:
            out.append(b"garbage line\n")
        elif r < 0.015:
            out.append(line.replace(b" odo ", b" odx "))
        elif r < 0.02:
            out.append(line[:-1] + b"\\q\n")
        elif r < 0.025:
            out.append(line[:-1] + b"\r\n")
        elif r < 0.03:
            out.append(line.replace(b"$ODOM", b"\\x24ODOM"))
        elif r < 0.035:
            out.append(b"\n")
        elif r < 0.04:
            out += [line, line]
        elif r < 0.042:
            out.append(b"# a comment\n")
        else:
            out.append(line)
    return out


@pytest.fixture(scope="module")
def damaged_log(tmp_path_factory):
    sc = presets.corrupted(seed=5, duration_s=60)
    run = simulate(dataclasses.replace(sc, odo=dataclasses.replace(sc.odo, rate_hz=100.0)))
    path = tmp_path_factory.mktemp("fast") / "run.log"
    write_log(run, path)
    return config.from_dict({"datum": run.datum_section()}), path.read_bytes().splitlines(True)


def _replay(cfg, lines, how):
    out = io.BytesIO()
    stats = LogStats()
    if how == "frames":
        res = replay_frames(parse_lines(lines, stats), cfg, out, keep=True)
    else:
        py = how == "python"
        odo_line = odo_log_line_py if py else rawlog.odo_log_line
        plain_line = rawlog.log_line_py if py else rawlog.log_line
        sample = odo_sample_py if py else odo_sample
        res = replay_lines(
            lines,
            cfg,
            out,
            keep=True,
            stats=stats,
            odo_line=odo_line,
            plain_line=plain_line,
            sample=sample,
        )
    return out.getvalue(), stats, res


# How a log may end: torn; an unparsable last line (torn too); a bad line, then good
# odometry lines (bad, then); a bad escape last (torn).
_TAILS = [[b"123.0 odo $ODOM,1"], [b"garbage\n"], [b"garbage\n", "odo", "odo"], [b"1.0 gps \\q\n"]]


@pytest.mark.parametrize("how", ["compiled", "python"])
@pytest.mark.parametrize("tail", range(len(_TAILS)))
def test_fast_path_replays_like_the_frame_path(damaged_log, how, tail) -> None:
    cfg, clean = damaged_log
    lines = _damaged(clean, seed=5)
    odo = [line for line in clean[-200:] if odo_log_line_py(line) is not None][-2:]
    lines += [odo.pop(0) if x == "odo" else x for x in _TAILS[tail]]
    want, want_stats, want_res = _replay(cfg, lines, "frames")
    got, stats, res = _replay(cfg, lines, how)
    assert want.count(b"\n") > 4000
    assert got == want
    assert stats == want_stats
    assert stats.bad_lines and stats.comments > 1
    assert stats.torn == (tail != 2)
    assert res.frames == want_res.frames and res.n_poses == want_res.n_poses
    assert res.fixes == want_res.fixes and len(res.fixes) > 50
    assert res.tallies == want_res.tallies
    assert res.tallies["odo"]["rejected:duplicate"] > 10
    assert res.estimator["counters"] == want_res.estimator["counters"]


def test_an_error_mid_replay_leaves_every_pose_before_it_written(damaged_log) -> None:
    """The pose lines are written in batches: an input that fails part-way (a read
    error) must still leave every pose replayed before it in the output."""
    cfg, clean = damaged_log
    n = 3001  # not a multiple of the batch

    def failing():
        yield from clean[:n]
        raise OSError("read error")

    out = io.BytesIO()
    with pytest.raises(OSError, match="read error"):
        replay_lines(failing(), cfg, out)
    want = io.BytesIO()
    replay_frames(parse_lines(clean[:n]), cfg, want)
    assert out.getvalue() == want.getvalue() and want.getvalue().count(b"\n") > 1000

"""The raw log contract: exact format, tolerant reader, and the recorder core."""

from __future__ import annotations

import errno
import os
import resource
import stat
from datetime import UTC, datetime
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d.messages import STREAMS, Frame
from msd700d.recording.rawlog import (
    HEADER,
    LogFormatError,
    LogStats,
    LogWriter,
    escape,
    format_line,
    looks_like_log,
    parse_lines,
    read_log,
    unescape,
)


def parse(data: bytes) -> tuple[list[Frame], LogStats]:
    stats = LogStats()
    frames = list(parse_lines(data.splitlines(keepends=True), stats))
    return frames, stats


# --- the format -------------------------------------------------------------------------


def test_header_is_the_contract() -> None:
    assert HEADER == b"# msd700d-log 1\n"
    assert looks_like_log(HEADER + b"1.0 gps x\n")
    assert not looks_like_log(b"$GPGGA,...")


def test_format_line_exact_bytes() -> None:
    gga = b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"
    assert format_line(Frame(12.5, "gps", gga)) == b"12.500000 gps " + gga + b"\n"
    assert format_line(Frame(0.0000004, "odo", b"")) == b"0.000000 odo \n"
    assert format_line(Frame(3.0, "ctl", b'{"cmd": "calibrate", "step": "a"}')) == (
        b'3.000000 ctl {"cmd": "calibrate", "step": "a"}\n'
    )
    assert format_line(Frame(1.0, "odo", b"\xff\xfe\x00a\\b")) == (
        b"1.000000 odo \\xff\\xfe\\x00a\\\\b\n"
    )


def test_escape_covers_exactly_the_non_printables_and_backslash() -> None:
    for i in range(256):
        b = bytes([i])
        if b == b"\\":
            assert escape(b) == b"\\\\"
        elif 0x20 <= i <= 0x7E:
            assert escape(b) == b
        else:
            assert escape(b) == b"\\x%02x" % i
    assert escape(b"\r\n\t") == b"\\x0d\\x0a\\x09"
    assert unescape(b"\\x0D\\x0a") == b"\r\n"  # the reader accepts upper-case hex


@pytest.mark.parametrize("text", [b"\\", b"a\\q", b"\\x4", b"\\xZZ", b"\\x4g"])
def test_unescape_rejects_malformed_escapes(text: bytes) -> None:
    with pytest.raises(ValueError):
        unescape(text)


@pytest.mark.parametrize(
    "frame", [Frame(float("nan"), "gps", b""), Frame(-1.0, "gps", b""), Frame(1.0, "x", b"")]
)
def test_format_line_refuses_unrepresentable_frames(frame: Frame) -> None:
    with pytest.raises(ValueError):
        format_line(frame)


@settings(max_examples=400, deadline=None)
@given(
    t=st.floats(0.0, 1e9, allow_nan=False),
    stream=st.sampled_from(STREAMS),
    payload=st.binary(max_size=300),
)
def test_round_trip(t: float, stream: str, payload: bytes) -> None:
    line = format_line(Frame(t, stream, payload))  # type: ignore[arg-type]
    assert line.count(b"\n") == 1 and line.endswith(b"\n")
    assert all(0x20 <= b <= 0x7E for b in line[:-1])
    frames, stats = parse(HEADER + line + line)
    assert len(frames) == 2 and frames[0] == frames[1] and not stats.bad
    frame = frames[0]
    assert frame.stream == stream
    assert frame.payload == payload
    assert abs(frame.t - t) <= 1e-6


@settings(max_examples=300, deadline=None)
@given(lines=st.lists(st.binary(max_size=40), max_size=30))
def test_reader_survives_arbitrary_lines_and_accounts_for_each(lines: list[bytes]) -> None:
    stats = LogStats()
    data = [line + b"\n" for line in lines if not line.startswith(b"# msd700d-log ")]
    frames = list(parse_lines(data, stats))
    assert stats.lines == len(data)
    assert stats.frames == len(frames)
    assert stats.frames + stats.comments + sum(stats.bad.values()) + stats.torn == len(data)


# --- the reader -------------------------------------------------------------------------


def test_comments_spaces_empty_payload_and_crlf() -> None:
    data = (
        HEADER
        + b"# a comment\n"
        + b"1.000000 gps  leading and trailing spaces \n"
        + b"2.000000 odo \n"
        + b"3.000000 ctl {}\r\n"
        + b"4.5 gps fewer digits\n"
    )
    frames, stats = parse(data)
    assert frames == [
        Frame(1.0, "gps", b" leading and trailing spaces "),
        Frame(2.0, "odo", b""),
        Frame(3.0, "ctl", b"{}"),
        Frame(4.5, "gps", b"fewer digits"),
    ]
    assert (stats.lines, stats.comments, stats.version, stats.torn) == (6, 2, 1, 0)
    assert not stats.bad


def test_malformed_lines_in_the_middle_are_counted_with_line_numbers() -> None:
    data = (
        HEADER
        + b"1.000000 gps ok\n"  # 2
        + b"garbage\n"  # 3
        + b"2.000000 imu x\n"  # 4
        + b"nan gps x\n"  # 5
        + b"-1.000000 gps x\n"  # 6
        + b"3.000000 gps raw\x00byte\n"  # 7
        + b"4.000000 gps bad\\escape\n"  # 8
        + b"\n"  # 9
        + b"5.000000 gps ok\n"  # 10
    )
    frames, stats = parse(data)
    assert [f.t for f in frames] == [1.0, 5.0]
    assert stats.bad_lines == [
        (3, "fields"),
        (4, "stream"),
        (5, "time"),
        (6, "time"),
        (7, "raw_byte"),
        (8, "escape"),
        (9, "blank"),
    ]
    assert sum(stats.bad.values()) == 7 and stats.torn == 0


@pytest.mark.parametrize(
    "tail",
    [b"6.000000 gps $GPGGA,12", b"6.000000 gp", b"6.0", b"\x00\x00\x00", b"6.000000 gps x\\"],
)
def test_torn_last_line_is_ignored(tail: bytes) -> None:
    data = HEADER + b"5.000000 gps ok\n" + tail
    frames, stats = parse(data)
    assert frames == [Frame(5.0, "gps", b"ok")]
    assert stats.torn == 1 and not stats.bad


def test_unparsable_last_line_with_newline_counts_as_torn() -> None:
    frames, stats = parse(HEADER + b"5.000000 gps ok\n6.00\x00\x00\n")
    assert len(frames) == 1 and stats.torn == 1 and not stats.bad


def test_other_version_is_refused_clearly() -> None:
    with pytest.raises(LogFormatError, match="version '2'"):
        parse(b"# msd700d-log 2\n1.000000 gps x\n")


def test_headerless_input_still_parses() -> None:
    frames, stats = parse(b"1.000000 gps x\n")
    assert frames == [Frame(1.0, "gps", b"x")] and stats.version is None


def test_read_log_from_file(tmp_path: Path) -> None:
    path = tmp_path / "a.log"
    frames = [Frame(i * 0.01, "odo" if i % 3 else "gps", b"%d\x01" % i) for i in range(100)]
    path.write_bytes(HEADER + b"".join(format_line(f) for f in frames))
    stats = LogStats()
    assert list(read_log(path, stats)) == [
        Frame(round(f.t, 6), f.stream, f.payload) for f in frames
    ]
    assert stats.frames == 100 and stats.lines == 101


# --- the writer -------------------------------------------------------------------------


def log_files(d: Path) -> list[Path]:
    return sorted(d.glob("msd700d-*.log"))


def frames_of(paths: list[Path]) -> list[Frame]:
    return [f for p in paths for f in read_log(p)]


def test_writer_one_file_named_by_stamp_header_and_mode(tmp_path: Path) -> None:
    d = tmp_path / "logs"  # created on demand
    started = datetime(2024, 5, 6, 7, 8, 9, tzinfo=UTC)
    frames = [Frame(100.0 + i, "gps", b"line %d" % i) for i in range(10)]
    with LogWriter(d, started) as w:
        assert w.active and w.error is None
        for f in frames:
            assert w.write(f)
        path = w.path
    assert path == d / "msd700d-20240506T070809Z-0000.log"
    assert path.read_bytes().startswith(HEADER)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert frames_of([path]) == frames
    assert (w.frames_written, w.files_opened, w.active) == (10, 1, False)
    assert not w.write(frames[0]) and w.frames_dropped == 1  # closed
    w.close()  # idempotent


def test_writer_never_overwrites_an_existing_run(tmp_path: Path) -> None:
    (tmp_path / "msd700d-run-0000.log").write_bytes(b"earlier\n")
    with LogWriter(tmp_path, "run") as w:
        assert w.path == tmp_path / "msd700d-run-0001.log"
    assert (tmp_path / "msd700d-run-0000.log").read_bytes() == b"earlier\n"


def test_writer_rejects_unsafe_stamp_and_bad_sizes(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="stamp"):
        LogWriter(tmp_path, "../x")
    with pytest.raises(ValueError, match="max_total_bytes"):
        LogWriter(tmp_path, "x", max_bytes=8192, max_total_bytes=4096)


def test_flush_makes_lines_visible_before_close(tmp_path: Path) -> None:
    w = LogWriter(tmp_path, "f")
    w.write(Frame(1.0, "odo", b"a"))
    w.write(Frame(2.0, "odo", b"b"))
    assert w.path is not None
    assert w.path.read_bytes() == HEADER  # still in the buffer
    w.flush()
    assert frames_of([w.path]) == [Frame(1.0, "odo", b"a"), Frame(2.0, "odo", b"b")]
    w.close()


@pytest.mark.parametrize("background", [False, True], ids=["fsync-inline", "fsync-thread"])
def test_rotation_by_size_keeps_every_frame_in_order(tmp_path: Path, background: bool) -> None:
    frames = [Frame(i * 0.01, "odo", b"$ODOM,%d,0.1000,0.1000*00" % i) for i in range(2000)]
    with LogWriter(
        tmp_path, "rot", max_bytes=4096, max_total_bytes=1 << 30, sync_in_background=background
    ) as w:
        for f in frames:
            assert w.write(f)
    # close() has waited for the background fsyncs: every rotated file is closed.
    assert w.sync_errors == 0 and w.sync_error is None
    if background:
        assert w._syncer is not None and w._syncer._shutdown
    files = log_files(tmp_path)
    assert len(files) == w.files_opened > 10
    for p in files:
        assert p.stat().st_size <= 4096
        assert p.read_bytes().startswith(HEADER)
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert frames_of(files) == [Frame(round(f.t, 6), f.stream, f.payload) for f in frames]


def test_total_size_cap_deletes_oldest_logs_only(tmp_path: Path) -> None:
    old = tmp_path / "msd700d-19700101T000000-0000.log"
    old.write_bytes(HEADER + b"1.000000 gps old\n" * 100)
    os.utime(old, (1, 1))
    other = tmp_path / "notes.txt"
    other.write_bytes(b"x" * 10_000)
    cap = 5 * 4096
    payload = b"p" * 60
    with LogWriter(tmp_path, "cap", max_bytes=4096, max_total_bytes=cap) as w:
        for i in range(3000):
            w.write(Frame(float(i), "gps", payload))
            total = sum(p.stat().st_size for p in log_files(tmp_path))
            assert total <= cap
    assert not old.exists()
    assert other.read_bytes() == b"x" * 10_000
    files = log_files(tmp_path)
    assert w.files_deleted == 1 + w.files_opened - len(files)
    # What survives is the newest run of consecutive files, ending with the last frame.
    seqs = [int(p.stem.rsplit("-", 1)[1]) for p in files]
    assert seqs == list(range(w.files_opened - len(files), w.files_opened))
    assert frames_of(files)[-1].t == 2999.0


def test_unwritable_directory_is_reported_not_raised_and_retry_recovers(tmp_path: Path) -> None:
    blocker = tmp_path / "logs"
    blocker.write_bytes(b"a file where the directory should be")
    w = LogWriter(blocker / "sub", "u")
    assert not w.active
    assert isinstance(w.error, OSError)
    assert not w.write(Frame(1.0, "gps", b"x"))
    w.flush()  # harmless while stopped
    assert w.frames_dropped == 1
    assert not w.retry()  # still blocked
    blocker.unlink()
    assert w.retry() and w.active and w.error is None
    assert w.write(Frame(2.0, "gps", b"y"))
    w.close()
    assert frames_of(log_files(blocker / "sub")) == [Frame(2.0, "gps", b"y")]


def test_disk_full_stops_recording_leaves_a_readable_log_and_retry_resumes(
    tmp_path: Path,
) -> None:
    # RLIMIT_FSIZE makes the kernel fail writes past the limit (EFBIG; Python ignores
    # SIGXFSZ), which is what a full disk looks like to the writer: a failing write(2).
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    w = LogWriter(tmp_path, "full", buffer_size=1024)
    first = w.path
    assert first is not None
    try:
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, hard))
        for i in range(2000):
            w.write(Frame(float(i), "odo", b"o" * 40))
            w.flush()
        assert not w.active
        assert w.error is not None and w.error.errno == errno.EFBIG
        assert w.frames_dropped > 0
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    stats = LogStats()
    got = list(read_log(first, stats))
    assert w.frames_written > 100
    assert w.frames_written - w.frames_lost <= len(got) <= w.frames_written
    assert got == [Frame(float(i), "odo", b"o" * 40) for i in range(len(got))]
    assert stats.torn <= 1 and not stats.bad  # at most the torn last line is lost
    assert w.retry() and w.error is None and w.path != first
    assert w.write(Frame(5000.0, "odo", b"after"))
    w.close()
    assert frames_of(log_files(tmp_path))[-1] == Frame(5000.0, "odo", b"after")

"""The raw log: every frame as received, with its receive time. A contract.

Live recording writes it, ``msd700d replay`` reads it, and outside tools may do either,
so the format is fixed exactly::

    # msd700d-log 1
    <t> <stream> <payload>

- ``t``: receive time in seconds on the monotonic clock, decimal, exactly 6 fraction
  digits when written (the reader also accepts fewer or more).
- ``stream``: ``gps``, ``odo`` or ``ctl``.
- ``payload``: the frame as received, without its line terminator. Bytes outside
  0x20–0x7E are written as ``\\xNN`` (two lowercase hex digits; the reader accepts upper
  case too), a backslash as ``\\\\``. Spaces are kept as they are: the payload is
  everything after the second space. ``ctl`` payloads are control commands as JSON.
- Lines starting with ``#`` are comments; ``# msd700d-log N`` declares the version, and
  a version other than 1 is refused (:class:`LogFormatError`).
- A torn last line (no trailing newline, or unparsable at the end of the input: what a
  crash leaves) is ignored. A malformed line elsewhere is counted in :class:`LogStats`
  with its line number and skipped.

:class:`LogWriter` is the recorder's synchronous core: one file per run, size rotation,
a cap on the total size, and it never raises on I/O errors (it stops and says so).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import BinaryIO

from msd700d.messages import STREAMS, Frame, Stream
from msd700d.protocol.odom import canonical_odom_py
from msd700d.service.durable import fsync_dir

__all__ = [
    "HEADER",
    "LineReader",
    "LogFormatError",
    "LogStats",
    "LogWriter",
    "escape",
    "format_line",
    "log_line",
    "log_line_py",
    "looks_like_log",
    "odo_log_line",
    "odo_log_line_py",
    "parse_lines",
    "read_log",
    "unescape",
]

VERSION = 1
HEADER = b"# msd700d-log 1\n"
_HEADER_PREFIX = b"# msd700d-log "

# --- escaping ---------------------------------------------------------------------------

_NEEDS_ESCAPE = re.compile(rb"[^\x20-\x5b\x5d-\x7e]")  # outside 0x20-0x7E, or a backslash
_ESCAPED = [bytes([i]) if 0x20 <= i <= 0x7E else b"\\x%02x" % i for i in range(256)]
_ESCAPED[0x5C] = b"\\\\"
_ESCAPE_SEQ = re.compile(rb"\\(x[0-9a-fA-F]{2}|\\)?")
_UNESCAPED = {b"\\": b"\\"} | {b"x%02x" % i: bytes([i]) for i in range(256)}
_UNESCAPED |= {b"x%02X" % i: bytes([i]) for i in range(256)}


def escape(payload: bytes) -> bytes:
    """Payload bytes -> the log's printable form (see the module docstring)."""
    if _NEEDS_ESCAPE.search(payload) is None:
        return bytes(payload)
    return b"".join([_ESCAPED[b] for b in payload])


def _unescape_one(m: re.Match[bytes]) -> bytes:
    seq = m[1]
    if seq is None:
        raise ValueError(f"bad escape at offset {m.start()}")
    return _UNESCAPED[seq]


def unescape(text: bytes) -> bytes:
    """Inverse of :func:`escape`. Raises ValueError on a malformed escape."""
    if b"\\" not in text:
        return bytes(text)
    return _ESCAPE_SEQ.sub(_unescape_one, text)


# --- writing one line -------------------------------------------------------------------

_STREAM_BYTES: dict[str, bytes] = {s: s.encode() for s in STREAMS}
_BYTES_STREAM: dict[bytes, Stream] = {s.encode(): s for s in STREAMS}


def format_line(frame: Frame) -> bytes:
    """One log line for ``frame``, including the trailing ``\\n``.

    Raises ValueError for a frame the format cannot represent (non-finite or negative
    time, unknown stream).
    """
    t = frame.t
    if not (math.isfinite(t) and t >= 0.0):
        raise ValueError(f"frame time must be finite and >= 0, got {t!r}")
    stream = _STREAM_BYTES.get(frame.stream)
    if stream is None:
        raise ValueError(f"unknown stream {frame.stream!r}")
    return b"%.6f %s %s\n" % (t, stream, escape(frame.payload))


def looks_like_log(head: bytes) -> bool:
    """True if ``head`` (the start of a file) is an msd700d raw log's header line."""
    return head.startswith(_HEADER_PREFIX)


# --- reading ----------------------------------------------------------------------------


class LogFormatError(ValueError):
    """The input declares a log version this reader does not understand."""


@dataclass
class LogStats:
    """What the reader saw. ``bad`` counts skipped lines by reason; ``bad_lines`` keeps
    ``(line_number, reason)`` for the first :attr:`MAX_KEPT` of them (1-based numbers)."""

    MAX_KEPT = 100

    lines: int = 0
    frames: int = 0
    comments: int = 0
    torn: int = 0
    version: int | None = None
    bad: Counter[str] = field(default_factory=Counter)
    bad_lines: list[tuple[int, str]] = field(default_factory=list)

    def _bad(self, lineno: int, reason: str) -> None:
        self.bad[reason] += 1
        if len(self.bad_lines) < self.MAX_KEPT:
            self.bad_lines.append((lineno, reason))


# The fast path: one C-level match validates a whole good line and splits it. The integer
# part is bounded so float() cannot overflow; payload bytes must all be printable (raw
# bytes mean the line was not written by format_line: corrupt); CRLF is tolerated.
_LINE = re.compile(rb"(\d{1,16}(?:\.\d*)?) (gps|odo|ctl) ([\x20-\x7e]*)\r?\n")
_PRINTABLE = bytes(range(0x20, 0x7F))


def _comment(line: bytes, lineno: int, stats: LogStats) -> None:
    stats.comments += 1
    if line.startswith(_HEADER_PREFIX):
        version = line[len(_HEADER_PREFIX) :].strip()
        if version != b"1":
            raise LogFormatError(
                f"line {lineno}: msd700d-log version {version.decode(errors='replace')!r}"
                f" is not supported (this reader knows version {VERSION})"
            )
        stats.version = VERSION


def _diagnose(line: bytes) -> str:
    """Why a complete, non-comment line failed the fast path (for the stats)."""
    parts = line.rstrip(b"\r\n").split(b" ", 2)
    if len(parts) != 3:
        return "blank" if line.isspace() else "fields"
    ts, sname, payload = parts
    if sname not in _BYTES_STREAM:
        return "stream"
    if re.fullmatch(rb"\d{1,16}(?:\.\d*)?", ts) is None:
        return "time"
    if payload.translate(None, _PRINTABLE):
        return "raw_byte"
    return "fields"


class LineReader:
    """The reader's state, one line at a time: :func:`parse_lines` is a loop over
    :meth:`feed`, and a caller with a faster parser for some lines (``msd700d replay``'s
    odometry fast path, :func:`odo_log_line`) hands it the rest and calls :meth:`took`
    for each line it parsed itself, so the counts and the bad-line verdicts are the same
    either way."""

    __slots__ = ("frames", "lineno", "pending", "stats")

    def __init__(self, stats: LogStats | None = None) -> None:
        self.stats = stats if stats is not None else LogStats()
        # An unparsable line is only "bad" once we know it was not the last one.
        self.pending: tuple[int, str] | None = None
        self.lineno = 0
        self.frames = 0

    def feed(self, line: bytes) -> Frame | None:
        """The frame of the next line, or None (a comment, a bad or a torn line)."""
        self.lineno += 1
        m = _LINE.fullmatch(line)
        if self.pending is not None:
            self.stats._bad(*self.pending)
            self.pending = None
        if m is not None:
            ts, sname, payload = m.groups()
            if b"\\" in payload:
                try:
                    payload = unescape(payload)
                except ValueError:
                    self.pending = (self.lineno, "escape")
                    return None
            self.frames += 1
            return Frame(float(ts), _BYTES_STREAM[sname], payload)
        if line[-1:] != b"\n":
            self.stats.torn += 1
        elif line[:1] == b"#":
            _comment(line, self.lineno, self.stats)
        else:
            self.pending = (self.lineno, _diagnose(line))
        return None

    def took(self, n: int) -> None:
        """``n`` more lines were good frames, parsed by the caller (so a bad line before
        them was not the last one)."""
        if n:
            if self.pending is not None:
                self.stats._bad(*self.pending)
                self.pending = None
            self.lineno += n
            self.frames += n

    def end(self) -> None:
        """The input ended: an unparsable last line was a torn one."""
        if self.pending is not None:
            self.stats.torn += 1
            self.pending = None

    def close(self) -> None:
        """Add the counts to the stats (once; also when reading stopped on an error)."""
        self.stats.lines += self.lineno
        self.stats.frames += self.frames
        self.lineno = self.frames = 0


def parse_lines(lines: Iterable[bytes], stats: LogStats | None = None) -> Iterator[Frame]:
    """Frames from log lines as iterating a binary file yields them (with ``\\n``).

    A line without the ``\\n`` terminator is a torn line (only the last one can be, in a
    file) and is skipped; so is an unparsable last line. Both count in ``stats.torn``.
    Other unparsable lines count in ``stats.bad`` / ``stats.bad_lines`` by reason
    (``fields``, ``blank``, ``stream``, ``time``, ``raw_byte``, ``escape``).
    Raises :class:`LogFormatError` on a version header other than 1.
    """
    reader = LineReader(stats)
    feed = reader.feed
    try:
        for line in lines:
            frame = feed(line)
            if frame is not None:
                yield frame
        reader.end()
    finally:
        reader.close()


def odo_log_line_py(line: bytes) -> tuple[float, int, float, float] | None:
    """(t, t_ms, v_left, v_right) of a log line whose frame is a canonical ``$ODOM`` line
    (protocol/odom.py), else None: what :class:`LineReader` and the decoder's fast path
    give for it, in one call (the compiled version is ``odo_log_line``)."""
    m = _LINE.fullmatch(line)
    if m is None or m[2] != b"odo":
        return None
    parsed = canonical_odom_py(m[3])  # no escapes: a backslash is not canonical
    if parsed is None:
        return None
    return (float(m[1]), *parsed)


def log_line_py(line: bytes) -> tuple[float, Stream, bytes] | None:
    """(t, stream, payload) of a log line of a plain frame (a payload without escapes),
    else None: the fields of the ``Frame`` :meth:`LineReader.feed` gives for it, without
    its bookkeeping (the caller hands that over with :meth:`LineReader.took`); anything
    else, comments and bad lines included, goes through the reader (the compiled version
    is ``log_line``)."""
    m = _LINE.fullmatch(line)
    if m is None or b"\\" in m[3]:
        return None
    return float(m[1]), _BYTES_STREAM[m[2]], m[3]


try:  # the same in C (protocol/_fastcodec.c), held to these by the tests
    from msd700d.protocol._fastcodec import log_line, odo_log_line
except ImportError:  # pragma: no cover - built wherever a C compiler is
    odo_log_line = odo_log_line_py
    log_line = log_line_py


def read_log(path: str | os.PathLike[str], stats: LogStats | None = None) -> Iterator[Frame]:
    """Frames of the log file at ``path``, in file order (see :func:`parse_lines`)."""
    with open(path, "rb") as f:
        yield from parse_lines(f, stats)


# --- the recorder core ------------------------------------------------------------------

_LOG_NAME = re.compile(r"msd700d-[0-9A-Za-z._-]+\.log")
_STAMP = re.compile(r"[0-9A-Za-z._-]+")
_MIB = 1 << 20


def _stamp(started: datetime | str) -> str:
    if isinstance(started, datetime):
        if started.tzinfo is not None:
            return started.astimezone(UTC).strftime("%Y%m%dT%H%M%SZ")
        return started.strftime("%Y%m%dT%H%M%S")
    if not _STAMP.fullmatch(started):
        raise ValueError(f"log name stamp must match [0-9A-Za-z._-]+, got {started!r}")
    return started


class LogWriter:
    """Writes frames to size-rotated log files in ``directory``, never raising on I/O.

    Files are named ``msd700d-<stamp>-<seq>.log`` (``stamp`` from ``started``, passed in
    because this class reads no clock; ``seq`` counts files of this run from 0000 and
    skips names that already exist). Each starts with :data:`HEADER`, is created 0600,
    and is fsync'd when rotated away or closed. A file is rotated before a line would
    take it past ``max_bytes``. Before each new file, the oldest ``msd700d-*.log`` files
    in the directory (by mtime, then name) are deleted until the others plus a full new
    file fit in ``max_total_bytes``.

    With ``sync_in_background`` the fsyncs (of a file rotated away, and of the directory
    after a new name) run on a worker thread, so the caller's loop never waits for the
    storage: on an SD card the fsync of a 64 MiB file can take a tenth of a second or more,
    i.e. ten odometry samples. :meth:`close` waits for them. An fsync that fails there is
    counted in ``sync_errors`` (the lines were already handed to the OS; only their
    durability across a power cut is in doubt) and kept in :attr:`sync_error`.

    On any OSError (disk full, unwritable, deleted directory) the writer stops recording,
    keeps the error in :attr:`error` and counts frames it could not write in
    ``frames_dropped``; :meth:`retry` starts a new file. The caller calls :meth:`flush`
    at least once a second, and :meth:`close` at exit.

    Counters: ``frames_written`` (accepted into the file's buffer), ``frames_lost`` (of
    those, accepted since the last successful flush when an error stopped recording: an
    upper bound of what did not reach the disk), ``frames_dropped`` (refused while
    stopped or on the failing write), ``frames_invalid`` (not representable),
    ``files_opened``, ``files_deleted`` (by the size cap).
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        started: datetime | str,
        *,
        max_bytes: int = 64 * _MIB,
        max_total_bytes: int = 1024 * _MIB,
        buffer_size: int = 64 * 1024,
        sync_in_background: bool = False,
    ) -> None:
        if max_bytes < 4096:
            raise ValueError(f"max_bytes must be at least 4096, got {max_bytes!r}")
        if max_total_bytes < max_bytes:
            raise ValueError(
                f"max_total_bytes ({max_total_bytes}) must be >= max_bytes ({max_bytes})"
            )
        self.directory = Path(directory)
        self.stamp = _stamp(started)
        self.max_bytes = max_bytes
        self.max_total_bytes = max_total_bytes
        self._buffer_size = buffer_size
        self._seq = 0
        self._file: _OpenLog | None = None
        self._error: OSError | None = None
        self._closed = False
        self.frames_written = 0
        self.frames_lost = 0
        self.frames_dropped = 0
        self.frames_invalid = 0
        self._unflushed = 0
        self.files_opened = 0
        self.files_deleted = 0
        self.sync_errors = 0
        self.sync_error: OSError | None = None
        self._syncer = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="rawlog-fsync")
            if sync_in_background
            else None
        )
        self._start()

    # -- public --

    @property
    def active(self) -> bool:
        """True while frames are being recorded."""
        return self._file is not None

    @property
    def error(self) -> OSError | None:
        """The error that stopped recording, or None. Cleared by a successful retry."""
        return self._error

    @property
    def path(self) -> Path | None:
        """The file being written, or None."""
        return self._file.path if self._file is not None else None

    def write(self, frame: Frame) -> bool:
        """Append one frame; False if it was not recorded (stopped, or unrepresentable)."""
        f = self._file
        if f is None:
            self.frames_dropped += 1
            return False
        try:
            line = format_line(frame)
        except ValueError:
            self.frames_invalid += 1
            return False
        try:
            if f.size + len(line) > self.max_bytes and f.size > len(HEADER):
                self._rotate()
                f = self._file
                assert f is not None
            f.file.write(line)
            f.size += len(line)
        except OSError as exc:
            self._fail(exc)
            self.frames_dropped += 1
            return False
        self.frames_written += 1
        self._unflushed += 1
        return True

    def flush(self) -> None:
        """Hand buffered lines to the OS (a process crash then loses nothing more)."""
        if self._file is not None:
            try:
                self._file.file.flush()
            except OSError as exc:
                self._fail(exc)
            else:
                self._unflushed = 0

    def retry(self) -> bool:
        """After an error, try to start a new file. True if recording."""
        if self._file is None and not self._closed:
            self._start()
        return self._file is not None

    def close(self) -> None:
        """Flush, fsync and close (waiting for background fsyncs); later writes are
        dropped. Idempotent."""
        self._closed = True
        f, self._file = self._file, None
        if f is not None:
            try:
                f.finish()
            except OSError as exc:
                self._error = exc
                self.frames_lost += self._unflushed
            self._unflushed = 0
        if self._syncer is not None:
            self._syncer.shutdown(wait=True)

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- internals --

    def _start(self) -> None:
        try:
            self._open_next()
        except OSError as exc:
            self._fail(exc)
        else:
            self._error = None

    def _rotate(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            if self._syncer is None:
                f.finish()
            else:
                f.file.flush()  # a full disk still fails here, on the caller's side
                self._sync_later(f.finish)
        self._unflushed = 0
        self._open_next()

    def _sync_later(self, fn: Callable[[], None]) -> None:
        assert self._syncer is not None

        def run() -> None:
            try:
                fn()
            except OSError as exc:
                self.sync_errors += 1
                self.sync_error = exc

        self._syncer.submit(run)

    def _fail(self, exc: OSError) -> None:
        self._error = exc
        self.frames_lost += self._unflushed
        self._unflushed = 0
        f, self._file = self._file, None
        if f is not None:
            f.abandon()

    def _open_next(self) -> None:
        self.directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        self._enforce_cap(reserve=self.max_bytes)
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC
        while True:
            path = self.directory / f"msd700d-{self.stamp}-{self._seq:04d}.log"
            self._seq += 1
            try:
                fd = os.open(path, flags, 0o600)
            except FileExistsError:
                continue  # a file of an earlier run with the same stamp: never overwrite
            break
        try:
            os.fchmod(fd, 0o600)  # exact, whatever the umask
            file = os.fdopen(fd, "wb", buffering=self._buffer_size)
        except BaseException:
            os.close(fd)
            raise
        log = _OpenLog(path, file)
        self._file = log  # set first, so a failure below abandons this file
        self.files_opened += 1
        file.write(HEADER)
        file.flush()
        log.size = len(HEADER)
        # The new name survives a power cut.
        if self._syncer is None:
            fsync_dir(self.directory)
        else:
            directory = self.directory
            self._sync_later(lambda: fsync_dir(directory))

    def _enforce_cap(self, reserve: int) -> None:
        logs = []
        for entry in os.scandir(self.directory):
            if _LOG_NAME.fullmatch(entry.name) and entry.is_file(follow_symlinks=False):
                st = entry.stat(follow_symlinks=False)
                logs.append((st.st_mtime_ns, entry.name, st.st_size))
        logs.sort()
        total = sum(size for _, _, size in logs)
        for _, name, size in logs:
            if total + reserve <= self.max_total_bytes:
                break
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.directory / name)
                self.files_deleted += 1
            total -= size


@dataclass
class _OpenLog:
    path: Path
    file: BinaryIO
    size: int = 0

    def finish(self) -> None:
        f = self.file
        try:
            f.flush()
            os.fsync(f.fileno())
        finally:
            with contextlib.suppress(OSError):
                f.close()

    def abandon(self) -> None:
        # close() flushes again and fails again on a full disk; the fd is closed anyway.
        with contextlib.suppress(OSError):
            self.file.close()
        # A file that never got past its header holds no frame: don't leave one such file
        # per retry while the disk stays full.
        with contextlib.suppress(OSError):
            if self.path.stat().st_size <= len(HEADER):
                self.path.unlink()

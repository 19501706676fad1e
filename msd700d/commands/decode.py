"""``msd700d decode FILE [--csv]``: one row per GPS epoch of a capture.

Input is either a plain NMEA capture (gpsd-style ``*.log``: ``#`` comment lines, binary
junk and all), read as bytes through the same
:class:`~msd700d.protocol.framing.LineFramer` the daemon uses, or an msd700d raw log
(first line ``# msd700d-log 1``), read with :mod:`msd700d.recording.rawlog`'s reader;
only its ``gps`` frames are decoded, with their receive times. Either way the lines go
through the daemon's :class:`~msd700d.protocol.nmea.NmeaDecoder`.

Output columns: ``time`` (ISO 8601 UTC with milliseconds when the date is known, e.g.
``2017-01-10T00:09:41.000Z``, which gpsd_oracle.py ``--compare`` reads), ``tod`` (the
receiver's time of day, always present when the epoch has a time), ``lat``, ``lon``
(degrees, 9 decimals as gpsd prints them), ``alt`` (m), ``quality``, ``satellites``,
``hdop``, ``speed`` (m/s), ``course`` (degrees true). In CSV an unknown value is an
empty cell; in the table it is ``-``. The table shows ``time`` if known, else ``tod``.
The summary (sentences used, ignored and rejected by reason) goes to ``err``.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from typing import BinaryIO, TextIO

from msd700d.messages import GpsEpoch, Message
from msd700d.protocol.framing import LineFramer
from msd700d.protocol.nmea import NmeaDecoder
from msd700d.protocol.tally import Tally
from msd700d.recording.rawlog import LogFormatError, LogStats, looks_like_log, parse_lines

__all__ = ["CSV_COLUMNS", "epoch_row", "run_decode"]

CSV_COLUMNS = (
    "time", "tod", "lat", "lon", "alt", "quality", "satellites", "hdop", "speed", "course",
)  # fmt: skip
_CHUNK = 1 << 16


def _fmt(v: float | int | None, spec: str) -> str:
    return "" if v is None else format(v, spec)


def _tod(utc: float) -> str:
    ms = round(utc * 1000.0)
    s, ms = divmod(ms, 1000)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    return f"{h:02d}:{m:02d}:{s:02d}.{ms:03d}"


def epoch_row(ep: GpsEpoch) -> dict[str, str]:
    """The decode columns of one epoch as strings ('' = unknown)."""
    tod = _tod(ep.utc) if ep.utc is not None else ""
    time = ""
    if ep.date is not None and tod:
        y, mo, d = ep.date
        time = f"{y:04d}-{mo:02d}-{d:02d}T{tod}Z"
    return {
        "time": time,
        "tod": tod,
        "lat": _fmt(ep.lat, ".9f"),
        "lon": _fmt(ep.lon, ".9f"),
        "alt": _fmt(ep.alt, ".3f"),
        "quality": _fmt(ep.quality, "d"),
        "satellites": _fmt(ep.satellites, "d"),
        "hdop": _fmt(ep.hdop, ".2f"),
        "speed": _fmt(ep.speed_mps, ".3f"),
        "course": _fmt(ep.course_deg, ".2f"),
    }


_TABLE = (
    ("utc", 24, "<"), ("lat", 13, ">"), ("lon", 14, ">"), ("alt", 10, ">"), ("q", 2, ">"),
    ("sats", 4, ">"), ("hdop", 6, ">"), ("speed", 8, ">"), ("course", 7, ">"),
)  # fmt: skip


def _table_line(cells: list[str]) -> str:
    return "  ".join(f"{c:{a}{w}}" for c, (_, w, a) in zip(cells, _TABLE, strict=True)).rstrip()


def _table_cells(row: dict[str, str]) -> list[str]:
    keys = ("lat", "lon", "alt", "quality", "satellites", "hdop", "speed", "course")
    return [row["time"] or row["tod"] or "-"] + [row[k] or "-" for k in keys]


class _Run:
    """One decode run: routes lines to the decoder and rows to the output."""

    def __init__(self, out: TextIO, csv: bool, require_checksum: bool) -> None:
        self.out = out
        self.csv = csv
        self.framer = LineFramer()
        self.decoder = NmeaDecoder(require_checksum=require_checksum)
        self.lines = Tally()  # decode-level: comment, gps, other streams
        self.rawlog: LogStats | None = None
        self.epochs = 0
        self.with_position = 0
        self.with_time = 0

    def header(self) -> None:
        if self.csv:
            self.out.write(",".join(CSV_COLUMNS) + "\n")
        else:
            self.out.write(_table_line([name for name, _, _ in _TABLE]) + "\n")

    def emit(self, messages: list[Message]) -> None:
        for m in messages:
            if not isinstance(m, GpsEpoch):
                continue
            self.epochs += 1
            row = epoch_row(m)
            if row["lat"]:
                self.with_position += 1
                if row["time"]:
                    self.with_time += 1
            if self.csv:
                self.out.write(",".join(row[c] for c in CSV_COLUMNS) + "\n")
            else:
                self.out.write(_table_line(_table_cells(row)) + "\n")

    def nmea(self, line: bytes) -> None:
        """A line of a plain capture; ``t`` is the line's number among GPS lines."""
        if line[:1] == b"#":
            self.lines["comment"] += 1
            return
        self.lines["gps"] += 1
        self.emit(self.decoder.decode(float(self.lines["gps"]), line))

    def run(self, fh: BinaryIO) -> None:
        # No seek: the input may be a pipe. The first line (bounded) decides the format.
        first = fh.readline(_CHUNK)
        if looks_like_log(first):
            self._rawlog(itertools.chain((first,), fh))
        else:
            self._capture(first, fh)
        self.emit(self.decoder.flush(0.0))

    def _capture(self, first: bytes, fh: BinaryIO) -> None:
        framer = self.framer
        for line in framer.feed(first):
            self.nmea(line)
        while chunk := fh.read(_CHUNK):
            for line in framer.feed(chunk):
                self.nmea(line)
        # The last line of a capture may lack its terminator; it is still a sentence.
        for line in framer.flush():
            self.nmea(line)

    def _rawlog(self, lines: Iterable[bytes]) -> None:
        """Only ``gps`` frames of the raw log; the shared reader skips torn and bad
        lines and counts them in :attr:`rawlog`."""
        self.rawlog = LogStats()
        decode = self.decoder.decode
        count = self.lines
        for frame in parse_lines(lines, self.rawlog):
            if frame.stream == "gps":
                count["gps"] += 1
                self.emit(decode(frame.t, frame.payload))
            else:
                count["stream:" + frame.stream] += 1
        count["comment"] += self.rawlog.comments

    def summary(self, err: TextIO, path: str) -> None:
        tally = self.decoder.tally
        w = err.write
        w(f"{path}: {self.lines['gps']} GPS lines, {self.lines['comment']} comment lines\n")
        for key, n in sorted(self.lines.items()):
            if key not in ("gps", "comment"):
                w(f"  skipped {key}: {n}\n")
        if self.rawlog is not None:
            for reason, n in sorted(self.rawlog.bad.items()):
                w(f"  skipped malformed log lines ({reason}): {n}\n")
            if self.rawlog.torn:
                w(f"  ignored torn last line: {self.rawlog.torn}\n")
        if self.framer.tally["rejected:overlong"]:
            w(
                f"  dropped overlong lines: {self.framer.tally['rejected:overlong']}"
                f" ({self.framer.dropped_bytes} bytes)\n"
            )
        w(f"  sentences used: {tally['used']}\n")
        for kind in ("ignored", "rejected"):
            reasons = tally.by_kind(kind)
            total = sum(reasons.values())
            detail = ", ".join(f"{k} {v}" for k, v in reasons.items())
            w(f"  {kind}: {total}" + (f" ({detail})" if detail else "") + "\n")
        w(
            f"  epochs: {self.epochs}, with position: {self.with_position},"
            f" with position and date: {self.with_time}\n"
        )


def run_decode(
    path: str, *, csv: bool, out: TextIO, err: TextIO, require_checksum: bool = True
) -> int:
    """Decode ``path``: one row per GPS epoch to ``out`` (an aligned table, or CSV with
    a header if ``csv``), a summary of accepted and rejected sentences to ``err``.
    Returns 0, or 2 with a message on ``err`` if the file cannot be read."""
    run = _Run(out, csv, require_checksum)
    try:
        with open(path, "rb") as fh:
            run.header()
            run.run(fh)
    except BrokenPipeError:
        raise  # the reader went away (| head): the CLI exits quietly
    except OSError as e:
        err.write(f"msd700d decode: cannot read {path}: {e.strerror or e}\n")
        return 2
    except LogFormatError as e:
        err.write(f"msd700d decode: {path}: {e}\n")
        return 2
    run.summary(err, path)
    return 0

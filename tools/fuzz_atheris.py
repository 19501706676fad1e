#!/usr/bin/env python3
"""Coverage-guided fuzzing of the input parsers with atheris (libFuzzer for Python).

    python tools/fuzz_atheris.py TARGET [libFuzzer options, e.g. -max_total_time=600]

TARGET is one of: nmea, odom, csv, rosserial, framer, rawlog, control. Each input is
split into lines (or fed as a byte stream) and run through the real decoder; an
exception escaping it, or a tally that does not add up (one count per frame), is a
crash: libFuzzer stops and writes the input to ``crash-<sha1>``. Turn each crash into a
regression test in tests/test_fuzz.py. ``pip install atheris`` first (a wheel for
CPython 3.11 on x86-64 Linux); tests/test_fuzz.py is the hypothesis-based equivalent
that runs in the normal suite. See docs/reliability.md.
"""

from __future__ import annotations

import io
import sys
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

try:
    import atheris
except ImportError:
    sys.exit("atheris is not installed: pip install atheris")

with atheris.instrument_imports():
    from msd700d.protocol import control, framing, nmea, odom
    from msd700d.recording import rawlog

    try:
        from msd700d.protocol import rosserial
    except ImportError:
        rosserial = None  # type: ignore[assignment]


def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


def fuzz_nmea(data: bytes) -> None:
    dec = nmea.NmeaDecoder(require_checksum=bool(data[:1]) and data[0] & 1 == 1)
    lines = _lines(data)
    for i, line in enumerate(lines):
        dec.decode(i * 0.1, line)
    dec.flush(len(lines) * 0.1)
    assert dec.tally.frames == len(lines), dec.tally


def fuzz_odom(data: bytes) -> None:
    dec = odom.OdomDecoder(require_checksum=bool(data[:1]) and data[0] & 1 == 1)
    lines = _lines(data)
    for i, line in enumerate(lines):
        for m in dec.decode(i * 0.02, line):
            assert abs(m.v_left) <= dec.max_wheel_speed and abs(m.v_right) <= dec.max_wheel_speed
    assert dec.tally.frames == len(lines), dec.tally


def fuzz_csv(data: bytes) -> None:
    dec = odom.CsvOdomDecoder()
    lines = _lines(data)
    for i, line in enumerate(lines):
        dec.decode(i * 0.02, line)
    assert dec.tally.frames == len(lines), dec.tally


def fuzz_rosserial(data: bytes) -> None:
    if rosserial is None:
        return
    split = rosserial.FrameSplitter()
    dec = rosserial.RosserialDecoder()
    cut = len(data) // 2
    units = split.feed(data[:cut]) + split.feed(data[cut:]) + split.flush()
    assert b"".join(units) == data
    for i, unit in enumerate(units):
        dec.decode(i * 0.02, unit)
    assert dec.tally.frames == len(units), dec.tally


def fuzz_framer(data: bytes) -> None:
    a = framing.LineFramer(64)
    b = framing.LineFramer(64)
    whole = a.feed(data)
    parts = [ln for i in range(0, len(data), 7) for ln in b.feed(data[i : i + 7])]
    assert whole == parts and a.tally == b.tally


def fuzz_rawlog(data: bytes) -> None:
    stats = rawlog.LogStats()
    try:
        frames = list(rawlog.parse_lines(io.BytesIO(data), stats))
    except rawlog.LogFormatError:
        return
    assert stats.frames == len(frames)
    assert stats.frames + stats.comments + stats.torn + sum(stats.bad.values()) == stats.lines


def fuzz_control(data: bytes) -> None:
    try:
        req = control.parse_request(data)
    except control.RequestError:
        return
    assert control.parse_request(control.encode(req)) == req


TARGETS: dict[str, Callable[[bytes], None]] = {
    "nmea": fuzz_nmea,
    "odom": fuzz_odom,
    "csv": fuzz_csv,
    "rosserial": fuzz_rosserial,
    "framer": fuzz_framer,
    "rawlog": fuzz_rawlog,
    "control": fuzz_control,
}


def _nmea(body: bytes) -> bytes:
    ck = 0
    for b in body:
        ck ^= b
    return b"$%s*%02X" % (body, ck)


def seeds(target: str) -> list[bytes]:
    """Valid inputs to start from: checksums are out of a blind fuzzer's reach."""
    if target == "nmea":
        out = [
            _nmea(b"GPGGA,123519.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),
            _nmea(b"GPRMC,123519.00,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W,A"),
            _nmea(b"GNGNS,123519.00,4807.038,N,01131.000,E,AAN,12,0.8,545.4,46.9,,"),
            _nmea(b"GPGST,123519.00,1.2,0.5,0.4,30.0,0.5,0.4,0.9"),
            _nmea(b"GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1"),
            _nmea(b"GPVTG,054.7,T,034.4,M,005.5,N,010.2,K,A"),
            _nmea(b"GPZDA,123519.00,23,03,2024,00,00"),
            _nmea(b"GPGLL,4807.038,N,01131.000,E,123519.00,A,A"),
        ]
        return [*out, b"\n".join(out)]
    if target in ("odom", "framer"):
        return [odom.encode_odom(1000, 0.5, -0.5), odom.encode_odom(2**32 - 1, 0, 0) + b"\r\n"]
    if target == "csv":
        return [b"0.5000,0.4000", b"-1.0,1e-3\n0,0"]
    if target == "rosserial" and rosserial is not None:
        return [rosserial.encode_frame(125, bytes(88)), rosserial.encode_log(2, "ready")]
    if target == "rawlog":
        return [rawlog.HEADER + b"12.500000 gps $GPGGA*00\n13.000000 odo a\\x00b\n"]
    if target == "control":
        return [b'{"cmd": "status"}', b'{"cmd": "set_heading", "deg": 90.5}']
    return []


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in TARGETS:
        sys.exit(f"usage: {sys.argv[0]} {{{','.join(TARGETS)}}} [libFuzzer options] [CORPUS]")
    name = sys.argv[1]
    args = sys.argv[2:]
    if not any(not a.startswith("-") for a in args):
        # No corpus directory given: one in ./fuzz-corpus/<target>, seeded.
        corpus = Path("fuzz-corpus") / name
        corpus.mkdir(parents=True, exist_ok=True)
        for i, seed in enumerate(seeds(name)):
            (corpus / f"seed-{i}").write_bytes(seed)
        args.append(str(corpus))
    atheris.Setup([sys.argv[0], *args], TARGETS[name])
    atheris.Fuzz()


if __name__ == "__main__":
    main()

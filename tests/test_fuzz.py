"""Property fuzzing of everything that parses outside input: never raise, count every frame.

Decoders (NMEA, odom, csv, rosserial), the line framer, the raw-log reader and the control
request parser get random bytes and mutations of valid input. The properties:

- no exception escapes (only the documented ones: ``LogFormatError`` for a foreign log
  version); each decoder call adds exactly one to its tally (used + ignored + rejected);
- what comes out is sane (finite numbers in range, lines without terminators, every byte
  handed out exactly once by the rosserial splitter, normalised requests re-parse to
  themselves).

Bounded for the normal suite (a few seconds). A longer run:
``MSD700D_FUZZ_EXAMPLES=20000 .venv/bin/python -m pytest tests/test_fuzz.py`` (see
docs/reliability.md; tools/fuzz_atheris.py does coverage-guided runs with atheris).
"""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from msd700d.messages import GpsEpoch, GpsFix, WheelSpeeds
from msd700d.protocol import rosserial
from msd700d.protocol.checksum import xor_checksum
from msd700d.protocol.control import MAX_LINE, RequestError, encode, parse_request
from msd700d.protocol.framing import LineFramer
from msd700d.protocol.nmea import NmeaDecoder
from msd700d.protocol.odom import CsvOdomDecoder, OdomDecoder, encode_odom
from msd700d.recording.rawlog import LogFormatError, LogStats, parse_lines

EXAMPLES = int(os.environ.get("MSD700D_FUZZ_EXAMPLES", "150"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=EXAMPLES <= 150,  # the normal suite is reproducible; long runs explore
)

DATA = Path(__file__).resolve().parent / "data"


def _nmea(body: str) -> bytes:
    b = body.encode()
    return b"$%s*%02X" % (b, xor_checksum(b))


SEED_NMEA = [
    _nmea("GPGGA,123519.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),
    _nmea("GPRMC,123519.00,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W,A"),
    _nmea("GNGNS,123519.00,4807.038,N,01131.000,E,AAN,12,0.8,545.4,46.9,,"),
    _nmea("GPGST,123519.00,1.2,0.5,0.4,30.0,0.5,0.4,0.9"),
    _nmea("GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1"),
    _nmea("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K,A"),
    _nmea("GPZDA,123519.00,23,03,2024,00,00"),
    _nmea("GPGLL,4807.038,N,01131.000,E,123519.00,A,A"),
    _nmea("GPGSV,3,1,11,03,03,111,00,04,15,270,00,06,01,010,00,13,06,292,00"),
]


def _capture_lines(limit: int = 300) -> list[bytes]:
    """Real receiver output from the captures in tests/data."""
    out: list[bytes] = []
    for p in sorted(DATA.rglob("*")):
        if p.is_file() and p.stat().st_size < 2_000_000:
            for line in p.read_bytes().splitlines():
                if line.startswith((b"$", b"!")) and len(line) < 200:
                    out.append(line)
                    if len(out) >= limit:
                        return out
    return out


SEEDS = SEED_NMEA + _capture_lines()


@st.composite
def mutated(draw: st.DrawFn, seeds: list[bytes]) -> bytes:
    """A valid line with a few bytes flipped, inserted, deleted, or glued to another."""
    line = bytearray(draw(st.sampled_from(seeds)))
    for _ in range(draw(st.integers(0, 4))):
        op = draw(st.sampled_from(("flip", "insert", "delete", "truncate", "glue", "digits")))
        pos = draw(st.integers(0, max(len(line) - 1, 0)))
        if op == "flip" and line:
            line[pos] ^= 1 << draw(st.integers(0, 7))
        elif op == "insert":
            line[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete" and line:
            del line[pos]
        elif op == "truncate":
            del line[pos:]
        elif op == "glue":
            line += draw(st.sampled_from(seeds))
        elif op == "digits":
            line[pos:pos] = draw(st.sampled_from((b"9" * 40, b"-", b"1e308", b"nan", b",,,")))
    return bytes(line)


def lines_for(seeds: list[bytes]) -> st.SearchStrategy[list[bytes]]:
    one = st.one_of(mutated(seeds), st.binary(max_size=120), st.sampled_from(seeds))
    return st.lists(one, max_size=25)


# --- NMEA ---------------------------------------------------------------------------------


def _check_gps(msg: object) -> None:
    assert isinstance(msg, GpsFix | GpsEpoch)
    if msg.lat is not None:
        assert -90.0 <= msg.lat <= 90.0
    if msg.lon is not None:
        assert -180.0 <= msg.lon <= 180.0
    for v in (msg.alt, msg.hdop, msg.speed_mps, msg.sigma_lat, msg.sigma_lon):
        assert v is None or math.isfinite(v)
    if msg.utc is not None:
        assert 0.0 <= msg.utc < 86401.0


@FUZZ
@given(lines_for(SEEDS), st.booleans())
def test_nmea_decoder_never_raises_and_counts_each_line(lines: list[bytes], ck: bool) -> None:
    dec = NmeaDecoder(require_checksum=ck)
    for i, line in enumerate(lines):
        for msg in dec.decode(float(i), line):
            _check_gps(msg)
        assert dec.tally.frames == i + 1
    for msg in dec.flush(float(len(lines))):
        _check_gps(msg)
    assert dec.tally.frames == len(lines)


# --- odometry (text protocols) -------------------------------------------------------------

ODOM_SEEDS = [
    encode_odom(1000, 0.5, 0.5),
    encode_odom(2**32 - 5, -1.25, 0.75),
    encode_odom(0, 0.0, 0.0),
    b"0.5000,0.4000",
    b"-1.0,1e-3",
]


@FUZZ
@given(lines_for(ODOM_SEEDS), st.booleans(), st.floats(0.01, 2.0))
def test_odometry_decoders_never_raise_and_count_each_line(
    lines: list[bytes], ck: bool, max_dt: float
) -> None:
    for dec in (
        OdomDecoder(max_dt=max_dt, require_checksum=ck),
        CsvOdomDecoder(max_dt=max_dt),
    ):
        for i, line in enumerate(lines):
            for msg in dec.decode(i * 0.01, line):
                assert isinstance(msg, WheelSpeeds)
                assert math.isfinite(msg.v_left) and abs(msg.v_left) <= dec.max_wheel_speed
                assert math.isfinite(msg.v_right) and abs(msg.v_right) <= dec.max_wheel_speed
                assert msg.dt is None or 0.0 <= msg.dt <= max_dt + 1e-9
            assert dec.tally.frames == i + 1


# --- framing ----------------------------------------------------------------------------


@FUZZ
@given(
    st.lists(
        st.one_of(st.binary(max_size=300), st.sampled_from([b"\r\n", b"\x00", b"x" * 97])),
        max_size=30,
    ),
    st.integers(1, 128),
    st.data(),
)
def test_line_framer_any_chunking_same_lines(parts: list[bytes], max_line: int, data) -> None:
    stream = b"".join(parts)
    whole = LineFramer(max_line)
    expect = whole.feed(stream)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    pieces = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    chunked = LineFramer(max_line)
    got = [ln for p in pieces for ln in chunked.feed(p)]
    assert got == expect
    assert chunked.tally == whole.tally
    assert chunked.pending <= max_line
    for ln in got:
        assert ln and len(ln) <= max_line and not set(ln) & {0, 10, 13}


# --- rosserial ---------------------------------------------------------------------------


def _ros_seeds() -> list[bytes]:
    r = rosserial
    seeds = [
        r.encode_frame(r.ID_TIME),
        r.encode_frame(125, bytes(88)),
        r.encode_frame(126, bytes(104)),
    ]
    seeds.append(r.encode_log(2, "motor driver ready"))
    seeds.append(b"debug: hello\r\n")
    return seeds


@FUZZ
@given(st.data())
def test_rosserial_splitter_and_decoder(data) -> None:
    seeds = _ros_seeds()
    parts = data.draw(st.lists(st.one_of(mutated(seeds), st.binary(max_size=200)), max_size=20))
    stream = b"".join(parts)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    split = rosserial.FrameSplitter()
    dec = rosserial.RosserialDecoder()
    units: list[bytes] = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        units += split.feed(stream[a:b])
    units += split.flush()
    assert b"".join(units) == stream  # every byte handed out exactly once, in order
    assert split.tally.frames == len(units)
    for i, unit in enumerate(units):
        for msg in dec.decode(i * 0.01, unit):
            assert isinstance(msg, WheelSpeeds)
            assert math.isfinite(msg.v_left) and math.isfinite(msg.v_right)
        assert dec.tally.frames == i + 1
    # Random units (not from the splitter) are counted too.
    for i, unit in enumerate(data.draw(st.lists(st.binary(max_size=150), max_size=10))):
        before = dec.tally.frames
        dec.decode(100.0 + i, unit)
        assert dec.tally.frames == before + 1


# --- the raw-log reader ------------------------------------------------------------------

LOG_SEEDS = [
    b"# msd700d-log 1\n",
    b"12.500000 gps $GPGGA,1*00\n",
    b"13.000001 odo $ODOM,1,0.1,0.1*00\n",
    b'14.000000 ctl {"cmd": "reset"}\n',
    b"15.000000 odo a\\x00b\\\\c\n",
    b"# comment\n",
]


@FUZZ
@given(st.lists(st.one_of(mutated(LOG_SEEDS), st.binary(max_size=80)), max_size=30))
def test_raw_log_reader_accounts_for_every_line(chunks: list[bytes]) -> None:
    data = b"".join(chunks)
    lines = list(io.BytesIO(data))  # as iterating a binary file splits: at \n only
    stats = LogStats()
    try:
        frames = list(parse_lines(lines, stats))
    except LogFormatError:
        return  # a foreign version header: the one documented refusal
    assert stats.lines == len(lines)
    assert stats.frames == len(frames)
    # Every line is a frame, a comment, the torn last line, or a counted bad line.
    assert stats.frames + stats.comments + stats.torn + sum(stats.bad.values()) == stats.lines
    assert stats.torn <= 1
    for f in frames:
        assert f.stream in ("gps", "odo", "ctl") and math.isfinite(f.t)


# --- the control request parser ----------------------------------------------------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda kids: (
        st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4)
    ),
    max_leaves=12,
)
requests = st.fixed_dictionaries(
    {"cmd": st.sampled_from(["status", "calibrate", "set_heading", "reset", "fly", ""])},
    optional={
        "step": json_values | st.sampled_from(["a", "b", "move", "finish"]),
        "deg": json_values | st.floats(allow_nan=True),
        "x": json_values,
    },
)


def _check_request(line: bytes) -> None:
    try:
        req = parse_request(line)
    except RequestError as e:
        assert str(e)
        return
    # Normalised: encodes (no NaN), and re-parses to itself.
    again = encode(req)
    assert parse_request(again) == req
    assert json.loads(again) == req


@FUZZ
@given(
    st.one_of(
        st.binary(max_size=200),
        requests.map(lambda r: json.dumps(r).encode()),
        json_values.map(lambda v: json.dumps(v).encode()),
        st.integers(1, 3000).map(lambda n: b"[" * n + b"]" * n),
        st.integers(1, 3000).map(lambda n: b'{"a":' * n + b"1" + b"}" * n),
    )
)
def test_control_parser_total(line: bytes) -> None:
    _check_request(line)


def test_control_parser_edge_cases() -> None:
    for line in (
        b'{"cmd": "set_heading", "deg": 1e400}',
        b'{"cmd": "set_heading", "deg": NaN}',
        b'{"cmd": "set_heading", "deg": ' + b"9" * 5000 + b"}",
        b"[" * 200_000,
        b'{"cmd": "status"}' + b" " * MAX_LINE,
        b"\xff\xfe{}",
    ):
        _check_request(line)


# Found by tests/test_control_abuse.py: float() of a 400-digit integer overflowed.
def test_control_parser_huge_integer() -> None:
    _check_request(b'{"cmd": "set_heading", "deg": 1' + b"0" * 400 + b"}")

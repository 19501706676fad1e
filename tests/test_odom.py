"""The motor-controller text protocols: odom ($ODOM with controller time) and csv."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d.protocol.checksum import xor_checksum
from msd700d.protocol.odom import (
    DECODERS,
    CsvOdomDecoder,
    OdomDecoder,
    encode_csv,
    encode_odom,
)

U32 = 2**32


def with_checksum(body: bytes) -> bytes:
    return b"$%s*%02X" % (body, xor_checksum(body))


def test_checksum_matches_a_known_nmea_sentence() -> None:
    # From the NMEA 0183 literature: $GPGGA,...*47
    body = b"GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"
    assert xor_checksum(body) == 0x47


def test_encode_odom_format() -> None:
    line = encode_odom(1234, 0.5, -0.25)
    assert line.startswith(b"$ODOM,1234,0.5000,-0.2500*")
    assert int(line[-2:], 16) == xor_checksum(line[1:-3])
    assert b"\n" not in line and b"\r" not in line
    assert encode_odom(U32 + 5, 0.0, 0.0).startswith(b"$ODOM,5,")
    assert encode_csv(0.5, -0.25) == b"0.5000,-0.2500"


def test_first_sample_has_no_dt_then_dt_from_controller_clock() -> None:
    dec = OdomDecoder()
    # Receive times deliberately jittered: dt must come from t_ms, not from t.
    (a,) = dec.decode(10.0, encode_odom(1000, 0.1, 0.2))
    (b,) = dec.decode(10.037, encode_odom(1020, 0.3, -0.4))
    assert a.dt is None and (a.v_left, a.v_right, a.t) == (0.1, 0.2, 10.0)
    assert b.dt == pytest.approx(0.020, abs=1e-12)
    assert (b.v_left, b.v_right, b.t) == (0.3, -0.4, 10.037)
    assert dec.tally == {"used": 2}


def test_counter_wrap_gives_small_positive_dt() -> None:
    dec = OdomDecoder()
    dec.decode(0.0, encode_odom(U32 - 10, 0.0, 0.0))
    (ws,) = dec.decode(0.02, encode_odom(10, 0.0, 0.0))
    assert ws.dt == pytest.approx(0.020, abs=1e-12)


def test_duplicate_line_is_rejected_and_does_not_move_the_anchor() -> None:
    dec = OdomDecoder()
    line = encode_odom(500, 0.1, 0.1)
    dec.decode(0.0, line)
    assert dec.decode(0.001, line) == []
    (ws,) = dec.decode(0.02, encode_odom(520, 0.1, 0.1))
    assert ws.dt == pytest.approx(0.020)
    assert dec.tally == {"used": 2, "rejected:duplicate": 1}


@pytest.mark.parametrize(
    ("t_ms_next", "why"),
    [(1000 + 501, "lost lines"), (3, "controller restarted, counter back near 0")],
)
def test_gap_beyond_max_dt_reanchors(t_ms_next: int, why: str) -> None:
    dec = OdomDecoder(max_dt=0.5)
    dec.decode(0.0, encode_odom(1000, 0.1, 0.1))
    (gap,) = dec.decode(1.0, encode_odom(t_ms_next, 0.1, 0.1))
    (after,) = dec.decode(1.02, encode_odom(t_ms_next + 20, 0.1, 0.1))
    assert gap.dt is None, why
    assert after.dt == pytest.approx(0.020)
    assert dec.tally == {"used": 3}


def test_gap_exactly_max_dt_is_integrated() -> None:
    dec = OdomDecoder(max_dt=0.5)
    dec.decode(0.0, encode_odom(0, 0.0, 0.0))
    (ws,) = dec.decode(0.5, encode_odom(500, 0.0, 0.0))
    assert ws.dt == pytest.approx(0.5)


def test_rejected_sample_interval_is_covered_by_next_good_one() -> None:
    dec = OdomDecoder()
    dec.decode(0.0, encode_odom(0, 0.1, 0.1))
    assert dec.decode(0.02, encode_odom(20, 99.0, 0.1)) == []
    (ws,) = dec.decode(0.04, encode_odom(40, 0.1, 0.1))
    assert ws.dt == pytest.approx(0.040)
    assert dec.tally == {"used": 2, "rejected:range": 1}


@pytest.mark.parametrize(
    ("line", "key"),
    [
        (b"$ODOM,100,0.1000,0.2000*00", "rejected:checksum"),
        (b"$ODOM,100,0.1000,0.2000", "rejected:no_checksum"),
        (b"$ODOM,100,0.1000,0.2000*G1", "rejected:syntax"),
        (b"$ODOM,100,0.1000,0.2000*1", "rejected:syntax"),
        (with_checksum(b"ODOM,100,0.1"), "rejected:syntax"),
        (with_checksum(b"ODOM,100,0.1,0.2,0.3"), "rejected:syntax"),
        (with_checksum(b"ODOM,-100,0.1,0.2"), "rejected:syntax"),
        (with_checksum(b"ODOM,1.5,0.1,0.2"), "rejected:syntax"),
        (with_checksum(b"ODOM,100,abc,0.2"), "rejected:syntax"),
        (with_checksum(b"ODOM,100,1_0,0.2"), "rejected:syntax"),
        (with_checksum(b"ODOM,100,,0.2"), "rejected:syntax"),
        (with_checksum(b"ODOM,4294967296,0.1,0.2"), "rejected:range"),
        (with_checksum(b"ODOM,100,nan,0.2"), "rejected:non_finite"),
        (with_checksum(b"ODOM,100,0.1,-inf"), "rejected:non_finite"),
        (with_checksum(b"ODOM,100,5.01,0.2"), "rejected:range"),
        (with_checksum(b"ODOM,100,0.1,-1e3"), "rejected:range"),
        (with_checksum(b"DBG,hello"), "ignored:sentence"),
        (with_checksum(b"odom,1,2,3"), "rejected:syntax"),
        (b"", "ignored:empty"),
        (b"\r", "ignored:empty"),
        (b"garbage without dollar", "rejected:syntax"),
        (b"\x00\x00\xff", "rejected:syntax"),
    ],
)
def test_bad_lines_are_counted_by_reason(line: bytes, key: str) -> None:
    dec = OdomDecoder()
    assert dec.decode(1.0, line) == []
    assert dec.tally == {key: 1}


def test_speed_limit_is_inclusive_and_configurable() -> None:
    dec = OdomDecoder(max_wheel_speed=2.0)
    assert len(dec.decode(0.0, encode_odom(0, 2.0, -2.0))) == 1
    assert dec.decode(0.0, encode_odom(1, 2.0001, 0.0)) == []


def test_checksum_optional_but_verified_when_present() -> None:
    dec = OdomDecoder(require_checksum=False)
    (ws,) = dec.decode(0.0, b"$ODOM,100,0.1,0.2")
    assert (ws.v_left, ws.v_right) == (0.1, 0.2)
    assert dec.decode(0.0, b"$ODOM,101,0.1,0.2*00") == []
    assert dec.tally == {"used": 1, "rejected:checksum": 1}


def test_leading_garbage_and_trailing_cr_tolerated() -> None:
    dec = OdomDecoder()
    (ws,) = dec.decode(0.0, b"\x00M,12,0.1*3$x" + encode_odom(7, 0.25, 0.5) + b"\r")
    assert (ws.v_left, ws.v_right, ws.dt) == (0.25, 0.5, None)
    # lowercase checksum hex is accepted
    body = b"ODOM,27,0.2500,0.5000"
    (ws,) = dec.decode(0.02, b"$%s*%02x" % (body, xor_checksum(body)))
    assert ws.dt == pytest.approx(0.02)


def test_reset_forgets_the_anchor() -> None:
    dec = OdomDecoder()
    dec.decode(0.0, encode_odom(0, 0.0, 0.0))
    dec.reset()
    (ws,) = dec.decode(0.02, encode_odom(20, 0.0, 0.0))
    assert ws.dt is None


@pytest.mark.parametrize("cls", [OdomDecoder, CsvOdomDecoder])
@pytest.mark.parametrize(
    "kwargs", [{"max_dt": 0.0}, {"max_dt": math.nan}, {"max_wheel_speed": -1.0}]
)
def test_bad_limits_raise_clearly(cls: type, kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="max_"):
        cls(**kwargs)


def test_registry_names() -> None:
    assert {"odom": OdomDecoder, "csv": CsvOdomDecoder} == DECODERS


@settings(max_examples=300, deadline=None)
@given(
    t_ms=st.integers(0, U32 - 1),
    v=st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)),
    step=st.integers(1, 500),
)
def test_encode_decode_round_trip(t_ms: int, v: tuple[float, float], step: int) -> None:
    dec = OdomDecoder()
    dec.decode(0.0, encode_odom(t_ms, 0.0, 0.0))
    (ws,) = dec.decode(1.0, encode_odom(t_ms + step, *v))
    assert ws.dt == pytest.approx(step / 1000.0, abs=1e-12)
    assert ws.v_left == pytest.approx(v[0], abs=5e-5)
    assert ws.v_right == pytest.approx(v[1], abs=5e-5)


@settings(max_examples=500, deadline=None)
@given(lines=st.lists(st.binary(max_size=60), max_size=20), checksum=st.booleans())
def test_arbitrary_bytes_never_raise_and_every_line_counts_once(
    lines: list[bytes], checksum: bool
) -> None:
    for dec in (OdomDecoder(require_checksum=checksum), CsvOdomDecoder()):
        for i, line in enumerate(lines):
            out = dec.decode(float(i), line)
            assert len(out) <= 1
            for ws in out:
                assert math.isfinite(ws.v_left) and math.isfinite(ws.v_right)
                assert abs(ws.v_left) <= 5.0 and abs(ws.v_right) <= 5.0
                assert ws.dt is None or 0.0 <= ws.dt <= 0.5
        assert dec.tally.frames == len(lines)


@settings(max_examples=200, deadline=None)
@given(
    body=st.lists(
        st.sampled_from([b"ODOM", b",", b"1", b"0", b".", b"-", b"e", b"nan", b"9" * 11]),
        max_size=12,
    )
)
def test_near_miss_sentences_with_valid_checksum_never_raise(body: list[bytes]) -> None:
    dec = OdomDecoder()
    dec.decode(0.0, with_checksum(b"".join(body)))
    assert dec.tally.frames == 1


@settings(max_examples=400, deadline=None)
@given(
    lines=st.lists(
        st.one_of(
            st.builds(
                lambda t, a, b: encode_odom(t, a, b),
                st.integers(0, 3000) | st.sampled_from([U32 - 1, 0]),
                st.floats(-6.0, 6.0),
                st.floats(-6.0, 6.0),
            ),
            st.lists(
                st.sampled_from(
                    [b"ODOM", b",", b"1", b"0", b".", b"-", b"+", b"5", b"9" * 11, b"e", b"inf"]
                ),
                max_size=10,
            ).map(lambda parts: with_checksum(b"".join(parts))),
            st.binary(max_size=30).map(lambda junk: b"$ODOM,1," + junk),
        ),
        max_size=25,
    ),
    max_dt=st.sampled_from([0.5, 0.015]),
)
def test_canonical_fast_path_gives_what_the_general_path_gives(
    lines: list[bytes], max_dt: float
) -> None:
    fast = OdomDecoder(max_dt=max_dt)
    general = OdomDecoder(max_dt=max_dt)
    for i, line in enumerate(lines):
        assert fast.decode(float(i), line) == general._decode_general(float(i), line)
    assert fast.tally == general.tally


# --- csv ---------------------------------------------------------------------------


def test_csv_dt_from_receive_times() -> None:
    dec = CsvOdomDecoder(max_dt=0.5)
    (a,) = dec.decode(5.0, b"0.1,0.2")
    (b,) = dec.decode(5.02, b" -0.3 , 0.4 \r")
    (c,) = dec.decode(5.02, encode_csv(0.5, 0.5))  # same read chunk: dt 0, still used
    (d,) = dec.decode(6.0, b"0,0")  # gap
    (e,) = dec.decode(5.5, b"0,0")  # time went backwards
    assert a.dt is None and (a.v_left, a.v_right) == (0.1, 0.2)
    assert b.dt == pytest.approx(0.02) and (b.v_left, b.v_right) == (-0.3, 0.4)
    assert c.dt == 0.0
    assert d.dt is None and e.dt is None
    assert dec.tally == {"used": 5}


@pytest.mark.parametrize(
    ("line", "key"),
    [
        (b"v_left,v_right", "rejected:syntax"),
        (b"0.1", "rejected:syntax"),
        (b"0.1,0.2,0.3", "rejected:syntax"),
        (b"0.1,inf", "rejected:non_finite"),
        (b"NaN,0", "rejected:non_finite"),
        (b"7,0", "rejected:range"),
        (b"  ", "ignored:empty"),
    ],
)
def test_csv_bad_lines_are_counted(line: bytes, key: str) -> None:
    dec = CsvOdomDecoder()
    assert dec.decode(0.0, line) == []
    assert dec.tally == {key: 1}

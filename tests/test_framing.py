"""LineFramer: terminators, empty lines, bounded buffer, arbitrary chunking."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d.protocol.framing import LineFramer


def feed_all(framer: LineFramer, chunks: list[bytes]) -> list[bytes]:
    out: list[bytes] = []
    for c in chunks:
        out += framer.feed(c)
    return out


def bytewise(data: bytes) -> list[bytes]:
    return [data[i : i + 1] for i in range(len(data))]


def test_cr_lf_crlf_and_nul_all_terminate() -> None:
    f = LineFramer()
    assert f.feed(b"a\rb\nc\r\nd\x00e\n") == [b"a", b"b", b"c", b"d", b"e"]
    assert f.tally["used"] == 5


def test_empty_lines_are_not_frames() -> None:
    f = LineFramer()
    assert f.feed(b"\r\n\r\n\n\x00\x00\x00\x00x\r\n\n") == [b"x"]
    assert f.tally == {"used": 1}


def test_nul_burst_resyncs_before_a_sentence() -> None:
    f = LineFramer()
    assert f.feed(b"\x00" * 50 + b"$GPGGA,1*00\r\n") == [b"$GPGGA,1*00"]


def test_partial_line_waits_for_its_terminator() -> None:
    f = LineFramer()
    assert f.feed(b"$GPG") == []
    assert f.pending == 4
    assert f.feed(b"GA,1") == []
    assert f.feed(b"\r") == [b"$GPGGA,1"]
    assert f.feed(b"\n") == []  # the LF of a split CRLF is an empty line
    assert f.pending == 0


def test_flush_returns_the_pending_partial_line() -> None:
    f = LineFramer()
    assert f.feed(b"a\nbc") == [b"a"]
    assert f.flush() == [b"bc"]
    assert f.flush() == []
    assert f.tally["used"] == 2


def test_overlong_line_is_dropped_and_counted() -> None:
    f = LineFramer(max_line=10)
    out = f.feed(b"ok\n" + b"x" * 11 + b"\nalso ok\n")
    assert out == [b"ok", b"also ok"]
    assert f.tally["rejected:overlong"] == 1
    assert f.dropped_bytes == 11


def test_line_of_exactly_max_line_is_kept() -> None:
    f = LineFramer(max_line=10)
    assert f.feed(b"x" * 10 + b"\n") == [b"x" * 10]
    assert f.feed(b"y" * 5) == []
    assert f.feed(b"y" * 5 + b"\n") == [b"y" * 10]
    assert f.tally["rejected:overlong"] == 0


def test_overlong_partial_is_dropped_up_to_the_next_terminator() -> None:
    f = LineFramer(max_line=8)
    assert f.feed(b"abcdefghij") == []  # already too long: dropped at once
    assert f.pending == 0
    assert f.feed(b"klm") == []  # still the same line: discarded
    assert f.feed(b"nop\nnext\n") == [b"next"]
    assert f.tally["rejected:overlong"] == 1
    assert f.dropped_bytes == len(b"abcdefghijklmnop")
    assert f.flush() == []


def test_flush_while_discarding_returns_nothing() -> None:
    f = LineFramer(max_line=4)
    f.feed(b"123456")
    assert f.flush() == []
    assert f.feed(b"ab\n") == [b"ab"]  # after flush a fresh line starts


def test_one_megabyte_without_newline_keeps_memory_bounded() -> None:
    f = LineFramer(max_line=4096)
    chunk = b"\xb5b" * 2048  # 4 KiB of binary junk per read
    for _ in range(256):  # 1 MiB
        assert f.feed(chunk) == []
        assert f.pending <= 4096
    assert f.feed(b"tail\n$GPGGA,x*00\n") == [b"$GPGGA,x*00"]
    assert f.tally["rejected:overlong"] == 1
    assert f.dropped_bytes == 256 * 4096 + 4


def test_bad_max_line_is_refused() -> None:
    with pytest.raises(ValueError, match="max_line"):
        LineFramer(max_line=0)


SAMPLE = (
    b"\x00\x00$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n"
    b"$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A\n\r"
    b"garbage\xff\xfe\r\r\n$GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1*39\x00"
    + b"z" * 300
    + b"\r\nlast"
)


def test_byte_by_byte_gives_the_same_lines() -> None:
    whole = LineFramer(max_line=200)
    lines = whole.feed(SAMPLE) + whole.flush()
    split = LineFramer(max_line=200)
    assert feed_all(split, bytewise(SAMPLE)) + split.flush() == lines
    assert split.tally == whole.tally
    assert split.dropped_bytes == whole.dropped_bytes == 300
    assert len(lines) == 5


@settings(max_examples=300, deadline=None)
@given(
    data=st.binary(max_size=400),
    cuts=st.lists(st.integers(min_value=0, max_value=400), max_size=20),
    max_line=st.integers(min_value=1, max_value=64),
)
def test_any_chunking_gives_the_same_result(data: bytes, cuts: list[int], max_line: int) -> None:
    ref = LineFramer(max_line)
    expected = ref.feed(data) + ref.flush()
    bounds = sorted({0, len(data), *(c for c in cuts if c <= len(data))})
    f = LineFramer(max_line)
    got = feed_all(f, [data[a:b] for a, b in itertools.pairwise(bounds)])
    got += f.flush()
    assert got == expected
    assert f.tally == ref.tally
    assert f.dropped_bytes == ref.dropped_bytes
    for line in got:
        assert 0 < len(line) <= max_line
        assert not any(c in line for c in b"\r\n\x00")
    # Nothing is lost silently: kept bytes + dropped bytes + terminators = input.
    terminators = sum(data.count(c) for c in (b"\r", b"\n", b"\x00"))
    assert sum(map(len, got)) + f.dropped_bytes + terminators == len(data)


def test_discard_drops_the_half_line_counted_as_torn():
    f = LineFramer()
    assert f.feed(b"$GPGGA,1,2\r\n$GPRMC,12") == [b"$GPGGA,1,2"]
    assert f.discard() == 9
    assert f.tally["rejected:torn"] == 1
    assert f.feed(b"3*00\r\n") == [b"3*00"]
    assert f.discard() == 0 and f.tally["rejected:torn"] == 1

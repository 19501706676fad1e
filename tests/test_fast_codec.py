"""The compiled per-sample codecs (protocol/_fastcodec.c) against their Python versions,
byte for byte: the canonical $ODOM line and the pose JSON."""

from __future__ import annotations

import contextlib
import math
import random
import struct
from collections.abc import Iterator

import pytest
from conftest import memory_growth
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d.messages import Pose
from msd700d.protocol import checksum, odom, pose_json
from msd700d.protocol.checksum import xor_checksum
from msd700d.protocol.odom import encode_odom
from msd700d.recording import rawlog

fast = pytest.importorskip("msd700d.protocol._fastcodec")


def test_the_codecs_in_use_are_the_compiled_ones() -> None:
    assert odom.canonical_odom is fast.canonical_odom
    assert pose_json.encode_pose is fast.encode_pose
    assert checksum.xor_checksum is fast.xor_checksum


@settings(max_examples=500, deadline=None)
@given(data=st.binary(max_size=300))
def test_xor_checksum_matches_python(data: bytes) -> None:
    want = checksum.xor_checksum_py(data)
    assert fast.xor_checksum(data) == want
    assert fast.xor_checksum(bytearray(data)) == fast.xor_checksum(memoryview(data)) == want


def _with_checksum(body: bytes) -> bytes:
    return b"$%s*%02X" % (body, xor_checksum(body))


_PIECES = [b"ODOM", b",", b"1", b"0", b"9", b".", b"-", b"+", b"e", b"inf", b" ", b"7" * 11]
lines = st.one_of(
    st.builds(encode_odom, st.integers(0, 2**32 + 5), st.floats(), st.floats()),
    st.lists(st.sampled_from(_PIECES), max_size=12).map(lambda p: _with_checksum(b"".join(p))),
    st.lists(st.sampled_from(_PIECES), max_size=12).map(lambda p: b"$" + b"".join(p) + b"*00"),
    st.binary(max_size=40).map(lambda junk: b"$ODOM,12," + junk),
    st.binary(max_size=40),
)


@settings(max_examples=1500, deadline=None)
@given(line=lines)
def test_canonical_odom_matches_python(line: bytes) -> None:
    assert fast.canonical_odom(line) == odom.canonical_odom_py(line)


_decimals = st.builds(
    lambda sign, whole, dot, frac: sign + whole + dot + frac,
    st.sampled_from([b"", b"-", b"+"]),
    st.from_regex(rb"\A[0-9]{1,17}\Z"),
    st.sampled_from([b"", b"."]),
    st.from_regex(rb"\A[0-9]{0,17}\Z"),
)


@settings(max_examples=1500, deadline=None)
@given(left=_decimals, right=_decimals, stamp=_decimals)
def test_numbers_parse_as_float_does(left: bytes, right: bytes, stamp: bytes) -> None:
    # Up to 15 digits go by one exact division, longer ones through Python's own parser:
    # either way float()'s value, to the last bit.
    # repr, not ==: -0.0 == 0.0, but a pose prints the sign.
    line = _with_checksum(b"ODOM,7," + left + b"," + right)
    assert repr(fast.canonical_odom(line)) == repr(odom.canonical_odom_py(line))
    log_line = stamp.lstrip(b"+-") + b" odo " + line + b"\n"
    assert repr(fast.odo_log_line(log_line)) == repr(rawlog.odo_log_line_py(log_line))


def test_canonical_odom_known_lines() -> None:
    line = encode_odom(4294967295, -1.25, 0.5)
    assert fast.canonical_odom(line) == (4294967295, -1.25, 0.5)
    wrong = line[:-2] + b"%02X" % (int(line[-2:], 16) ^ 1)
    assert fast.canonical_odom(wrong) is None
    assert fast.canonical_odom(b" " + line) is None  # leading garbage: the general path
    long = _with_checksum(b"ODOM,5,0." + b"1" * 200 + b",2")
    assert fast.canonical_odom(long) == odom.canonical_odom_py(long)


numbers = st.one_of(
    st.floats(),
    st.floats(-1e4, 1e4),
    st.floats(-1e-3, 1e-3),
    st.sampled_from([0.0, -0.0, 0.5, 1e300, -1e-300, 5e-324]),
    st.integers(-(10**6), 10**6),
)


@settings(max_examples=1500, deadline=None)
@given(
    v=st.lists(numbers, min_size=7, max_size=7),
    cov=st.tuples(*[numbers] * 9),
    calibrated=st.booleans(),
    fix_age=st.none() | numbers,
    newline=st.booleans(),
)
def test_encode_pose_matches_python(v, cov, calibrated, fix_age, newline) -> None:
    p = Pose(*v, cov, calibrated, fix_age)
    assert fast.encode_pose(p, newline) == pose_json.encode_pose_py(p, newline)
    if not newline:
        assert fast.encode_pose(p) == pose_json.encode_pose_py(p)


def _edge_numbers(rng: random.Random) -> Iterator[float]:
    """Where an exact printer can go wrong: ties (k/2^n, x.5 at the last printed digit),
    both sides of powers of ten, the 2^63 and 25-decimal edges, subnormals, any bits."""
    while True:
        k = rng.randrange(6)
        if k == 0:
            x = rng.randrange(-(10**7), 10**7) / 2 ** rng.randrange(0, 40)
        elif k == 1:
            x = 10.0 ** rng.randrange(-26, 14)
            for _ in range(rng.randrange(4)):
                x = math.nextafter(x, math.inf if rng.random() < 0.5 else -math.inf)
        elif k == 2:
            x = struct.unpack("d", struct.pack("Q", rng.getrandbits(64)))[0]
        elif k == 3:
            x = (rng.randrange(10**7) + 0.5) / 10 ** rng.randrange(0, 12)
        elif k == 4:
            x = rng.choice([0.0, 5e-324, 1e300, 2.0**63, 9.2e9, 9.3e9, 999999.5, 0.5, 2.5])
        else:
            x = rng.uniform(-1, 1) * 10 ** rng.uniform(-22, 13)
        yield x if rng.random() < 0.5 else -x


def test_encode_pose_matches_python_at_the_printer_edges() -> None:
    # The compiled encoder prints most numbers exactly by integer arithmetic and the rest
    # through Python's own printer: both must give Python's bytes.
    numbers = _edge_numbers(random.Random(12))
    for _ in range(3000):
        v = [next(numbers) for _ in range(17)]
        p = Pose(*v[:7], tuple(v[7:16]), True, v[16])
        assert fast.encode_pose(p) == pose_json.encode_pose_py(p), p


def test_encode_pose_refuses_a_bad_cov_like_python() -> None:
    p = Pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, (1.0, 2.0), True, None)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        pose_json.encode_pose_py(p)
    with pytest.raises(TypeError):
        fast.encode_pose(p)


def test_no_reference_leaks() -> None:
    p = Pose(1.5, -6.9, 107.6, 1.0, 2.0, 0.3, 12.0, (1e-3,) * 9, True, 0.25)
    good = encode_odom(1000, 0.5, -0.25)
    bad_cov = Pose(1.5, -6.9, 107.6, 1.0, 2.0, 0.3, 12.0, (1.0,), False, None)  # type: ignore[arg-type]

    def calls(n: int) -> None:
        for _ in range(n):
            fast.encode_pose(p, True)
            fast.canonical_odom(good)
            fast.canonical_odom(b"$ODOM,1,2,3*00")
            # Not pytest.raises: its records would be counted as growth.
            with contextlib.suppress(TypeError):
                fast.encode_pose(bad_cov)

    grown = memory_growth(calls)
    assert grown < 50_000, grown

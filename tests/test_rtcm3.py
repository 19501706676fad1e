"""The RTCM 3 framer: CRC-24Q, byte-exact frames, resynchronisation, every byte counted."""

from __future__ import annotations

import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from msd700d.protocol.rtcm3 import (
    MAX_FRAME,
    Rtcm3Framer,
    crc24q,
    encode_frame,
    message_number,
)

# The message 1005 example of RTCM 10403 (station 2003, ECEF antenna reference point).
RTCM_1005 = bytes.fromhex("D300133ED7D30202980EDEEF34B4BD62AC0941986F33360B98")


def _payload(number: int, n: int, rng: random.Random) -> bytes:
    body = bytearray(rng.randbytes(max(n, 2)))
    body[0] = number >> 4
    body[1] = ((number & 0x0F) << 4) | (body[1] & 0x0F)
    return bytes(body)


def _frames(rng: random.Random, count: int) -> list[bytes]:
    kinds = [(1005, 19), (1074, 180), (1084, 150), (1094, 200), (1230, 6), (4072, 1023)]
    out = []
    for _ in range(count):
        number, size = rng.choice(kinds)
        out.append(encode_frame(_payload(number, size, rng)))
    return out


def _balance(f: Rtcm3Framer) -> int:
    c = f.counts
    return c["frame_bytes"] + c["garbage_bytes"] + c["torn_bytes"] + f.pending


def test_crc24q_known_vectors():
    assert crc24q(b"") == 0
    assert crc24q(b"123456789") == 0xCDE703  # CRC-24Q / CRC-24/LTE-A check value
    assert crc24q(RTCM_1005[:-3]) == int.from_bytes(RTCM_1005[-3:], "big")
    # Incremental: the CRC of a concatenation continues from the first part's.
    assert crc24q(b"56789", crc24q(b"1234")) == 0xCDE703


def test_the_standard_example_frames_whole():
    f = Rtcm3Framer()
    assert f.feed(RTCM_1005) == [RTCM_1005]
    assert message_number(RTCM_1005) == 1005
    assert encode_frame(RTCM_1005[3:-3]) == RTCM_1005
    assert f.counts["frames"] == 1 and f.counts["garbage_bytes"] == 0


def test_encoder_refuses_an_oversized_payload():
    with pytest.raises(ValueError, match="1023"):
        encode_frame(bytes(1024))
    assert len(encode_frame(bytes(1023))) == MAX_FRAME


def test_byte_at_a_time_gives_the_same_frames():
    rng = random.Random(1)
    frames = _frames(rng, 40)
    stream = b"".join(frames)
    f = Rtcm3Framer()
    got = [fr for i in range(len(stream)) for fr in f.feed(stream[i : i + 1])]
    assert got == frames
    assert f.counts["frames"] == 40 and f.pending == 0


def test_garbage_html_and_a_corrupted_frame_are_counted_and_skipped():
    rng = random.Random(2)
    a, b, c, d = _frames(rng, 4)
    html = b"<html><body>\xd3 503 Service Unavailable</body></html>\r\n"
    bad = bytearray(c)
    bad[len(bad) // 2] ^= 0x40  # one bit flipped in the payload
    stream = html + a + b"\x00\xd3\xff\xd3" + b + bytes(bad) + d
    f = Rtcm3Framer()
    got = []
    for i in range(0, len(stream), 97):
        got += f.feed(stream[i : i + 97])
    assert got == [a, b, d]
    assert f.counts["crc_errors"] >= 1
    assert f.counts["garbage_bytes"] == len(html) + 4 + len(bad)
    assert _balance(f) == len(stream)


def test_half_frame_then_discard_is_torn_not_forwarded():
    rng = random.Random(3)
    a, b = _frames(rng, 2)
    f = Rtcm3Framer()
    assert f.feed(a + b[: len(b) // 2]) == [a]
    f.discard()
    assert f.counts["torn_bytes"] == len(b) // 2 and f.pending == 0
    # The next link starts clean: its first frame comes out whole.
    assert f.feed(b) == [b]


def test_false_preamble_with_a_long_length_does_not_hide_frames_forever():
    rng = random.Random(4)
    a, b = _frames(rng, 2)
    fake = b"\xd3\x03\xff"  # claims a 1023-byte payload
    stream = fake + a + b + bytes(MAX_FRAME)
    f = Rtcm3Framer()
    got = f.feed(stream)
    assert got == [a, b]
    assert f.pending < MAX_FRAME
    assert f.counts["crc_errors"] == 1


@given(st.binary(max_size=3000), st.integers(min_value=1, max_value=400))
def test_any_input_is_accounted_for_and_buffer_bounded(noise, step):
    rng = random.Random(len(noise))
    frames = _frames(rng, 3)
    stream = noise[: len(noise) // 2] + frames[0] + noise[len(noise) // 2 :] + b"".join(frames[1:])
    f = Rtcm3Framer()
    got = []
    for i in range(0, len(stream), step):
        got += f.feed(stream[i : i + step])
        assert f.pending <= MAX_FRAME
    for fr in got:
        assert crc24q(fr[:-3]) == int.from_bytes(fr[-3:], "big")
    assert frames[1:] == got[-2:]  # frames after the noise always survive
    assert _balance(f) == len(stream)


def test_agrees_with_pyrtcm_when_installed():
    pyrtcm = pytest.importorskip("pyrtcm")
    rng = random.Random(5)
    for fr in [RTCM_1005, *_frames(rng, 20)]:
        # pyrtcm's own CRC check accepts every frame our encoder writes.
        assert pyrtcm.calc_crc24q(fr) == 0
        assert Rtcm3Framer().feed(fr) == [fr]

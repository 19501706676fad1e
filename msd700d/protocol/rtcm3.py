"""RTCM 3 transport frames (pure): a byte stream in, whole CRC-checked frames out.

A frame is ``0xD3``, 6 reserved bits (zero), a 10-bit payload length, the payload
(0–1023 bytes; its first 12 bits are the message number) and a CRC-24Q over all of
that. :class:`Rtcm3Framer` cuts a stream into frames byte-exact, so they can be handed to
the receiver whole; it resynchronises after anything else (an HTML page, a half frame,
line noise) by looking for the next preamble that starts a frame with a good CRC, and
counts every byte it did not pass on. The CRC is why: a receiver fed a frame with one
bad byte drops it anyway, but a frame cut short and glued to the next costs two.
"""

from __future__ import annotations

from collections import Counter

__all__ = ["MAX_FRAME", "PREAMBLE", "Rtcm3Framer", "crc24q", "encode_frame", "message_number"]

PREAMBLE = 0xD3
HEADER = 3  # preamble, reserved bits + length
TRAILER = 3  # CRC-24Q
MAX_PAYLOAD = 1023
MAX_FRAME = HEADER + MAX_PAYLOAD + TRAILER
_POLY = 0x1864CFB  # CRC-24Q (Qualcomm), as in RTCM 10403 and RTKLIB


def _table() -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte << 16
        for _ in range(8):
            crc <<= 1
            if crc & 0x1000000:
                crc ^= _POLY
        out.append(crc & 0xFFFFFF)
    return tuple(out)


_TABLE = _table()


def crc24q(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-24Q of ``data`` (initial value 0, no final xor)."""
    table = _TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFFFF) ^ table[(crc >> 16) ^ b]
    return crc


def encode_frame(payload: bytes) -> bytes:
    """The frame carrying ``payload`` (for tests, the fake caster and the benchmark)."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"an RTCM 3 payload holds at most {MAX_PAYLOAD} bytes, got {len(payload)}")
    head = bytes((PREAMBLE, len(payload) >> 8, len(payload) & 0xFF)) + payload
    return head + crc24q(head).to_bytes(3, "big")


def message_number(frame: bytes) -> int | None:
    """The message number (first 12 payload bits), or None for a payload under 2 bytes."""
    if len(frame) < HEADER + 2 + TRAILER:
        return None
    return (frame[3] << 4) | (frame[4] >> 4)


class Rtcm3Framer:
    """Incremental framer. ``feed`` returns the complete frames found so far.

    ``counts``: ``frames`` and ``frame_bytes`` passed on; ``crc_errors`` (a preamble and
    a plausible header whose CRC failed); ``garbage_bytes`` skipped while looking for a
    frame (bytes of a failed candidate included); ``torn_bytes`` of a partial frame
    forgotten by :meth:`discard`. Every byte fed ends up in exactly one of
    ``frame_bytes``, ``garbage_bytes``, ``torn_bytes`` or :attr:`pending`. The buffer
    never holds more than one maximum frame plus the last chunk.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.counts: Counter[str] = Counter()

    @property
    def pending(self) -> int:
        """Bytes held back: the start of a frame not yet complete."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        counts = self.counts
        out: list[bytes] = []
        pos = 0
        n = len(buf)
        while pos < n:
            start = buf.find(PREAMBLE, pos)
            if start < 0:
                counts["garbage_bytes"] += n - pos
                pos = n
                break
            if start > pos:
                counts["garbage_bytes"] += start - pos
                pos = start
            if n - pos < HEADER:
                break  # wait for the length
            if buf[pos + 1] & 0xFC:
                # Reserved bits set: not a frame start (0xD3 inside other data).
                counts["garbage_bytes"] += 1
                pos += 1
                continue
            end = pos + HEADER + (((buf[pos + 1] & 0x03) << 8) | buf[pos + 2]) + TRAILER
            if end > n:
                break  # wait for the rest
            body = memoryview(buf)[pos : end - TRAILER]
            ok = crc24q(body) == int.from_bytes(buf[end - TRAILER : end], "big")
            body.release()
            if ok:
                out.append(bytes(buf[pos:end]))
                counts["frames"] += 1
                counts["frame_bytes"] += end - pos
                pos = end
            else:
                # Skip only the preamble: a real frame may start inside the bad one.
                counts["crc_errors"] += 1
                counts["garbage_bytes"] += 1
                pos += 1
        del buf[:pos]
        return out

    def discard(self) -> None:
        """Forget a partial frame (the stream it came from is gone), counted as torn."""
        if self._buf:
            self.counts["torn_bytes"] += len(self._buf)
            self._buf.clear()

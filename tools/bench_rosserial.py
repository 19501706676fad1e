"""Benchmark (not a test): rosserial splitting + decoding speed and resync cost.

Builds one hour of 50 Hz v1 HardwareState frames (180,000 frames, 96 bytes each), feeds
them in 64-byte chunks (what a 57600-baud link delivers) and prints frames/s for the
splitter alone and splitter + decoder; then corrupts 1 % of the frames (one flipped
byte, or 15 bytes dropped) with debug text between frames, and reports how many good
frames were lost beyond the damaged ones and the bytes held back at worst.

    .venv/bin/python tools/bench_rosserial.py [--seconds 3600] [--chunk 64]
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from msd700d.protocol import rosserial as rs

INFO = rs.encode_frame(
    0,
    rs.encode_topic_info(
        rs.TopicInfo(
            125, "hardware_state", "msd700_msg/HardwareState", rs.HARDWARE_STATE_V1.md5sum, 512
        )
    ),
)


def frame(i: int) -> bytes:
    state = rs.HardwareState(
        i % 40, -(i % 37), 90.0, 0.0, 0.0, (0.0, 0.0, 9.81), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    )
    return rs.encode_frame(125, rs.encode_hardware_state(state, rs.HARDWARE_STATE_V1))


def chunks(data: bytes, size: int) -> list[bytes]:
    return [data[i : i + size] for i in range(0, len(data), size)]


def run(data: bytes, size: int, decode: bool) -> tuple[float, int, rs.RosserialDecoder, int]:
    sp = rs.FrameSplitter()
    dec = rs.RosserialDecoder()
    pieces = chunks(data, size)
    worst = 0
    t0 = time.perf_counter()
    t = 0.0
    n = 0
    for c in pieces:
        t += 0.011
        for u in sp.feed(c):
            n += 1
            if decode:
                dec.decode(t, u)
        worst = max(worst, sp.pending)
    return time.perf_counter() - t0, n, dec, worst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=int, default=3600)
    ap.add_argument("--chunk", type=int, default=64)
    args = ap.parse_args(argv)
    n = args.seconds * 50
    frames = [frame(i) for i in range(n)]
    clean = INFO + b"".join(frames)
    for decode in (False, True):
        dt, units, _, _ = run(clean, args.chunk, decode)
        what = "split + decode" if decode else "split only    "
        print(f"{what}: {n / dt:,.0f} frames/s ({len(clean) / dt / 1e6:.1f} MB/s, {units} units)")

    rng = random.Random(1)
    damaged = 0
    parts = [INFO]
    for f in frames:
        if rng.random() < 0.01:
            damaged += 1
            if rng.random() < 0.5:
                b = bytearray(f)
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                f = bytes(b)
            else:
                k = rng.randrange(len(f) - 15)
                f = f[:k] + f[k + 15 :]
        parts.append(f + b"12.34\t-5.67\t\r\n")
    dt, units, dec, worst = run(b"".join(parts), args.chunk, True)
    good = dec.tally["used"] + dec.tally["ignored:coalesced"]
    lost = n - damaged - good
    rejected = dec.tally.by_kind("rejected")
    print(
        f"1 % damaged ({damaged} frames) + debug text: {good}/{n - damaged} undamaged frames "
        f"decoded, {max(lost, 0)} lost to resync; rejected {rejected}; "
        f"worst bytes held back {worst}; {n / dt:,.0f} frames/s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

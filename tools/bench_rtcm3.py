#!/usr/bin/env python3
"""Time to frame RTCM 3: msd700d's hand framer against pyrtcm (if installed).

    python tools/bench_rtcm3.py [--mb 1] [--repeat 3]

Builds ``--mb`` megabytes of valid frames (message sizes of a 4-constellation MSM4
stream plus 1005/1230), feeds them in 4 KiB chunks as the NTRIP client does, and prints
the best wall time of ``--repeat`` runs for: ``protocol.rtcm3.Rtcm3Framer`` (CRC-checked
frames out); pyrtcm's ``RTCMReader`` framing only (``parsed=0``: it checks the CRC only
when it parses, so none is checked); and that plus pyrtcm's ``calc_crc24q`` on each frame.
The payloads are random bytes behind valid headers, so decoding them is not timed
(pyrtcm would reject them as messages).
A benchmark, not a test: the numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import io
import platform
import random
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from msd700d.protocol.rtcm3 import Rtcm3Framer, encode_frame  # noqa: E402


def stream(megabytes: float, seed: int = 1) -> tuple[bytes, int]:
    rng = random.Random(seed)
    kinds = [(1005, 19), (1074, 250), (1084, 200), (1094, 260), (1124, 230), (1230, 6)]
    out = bytearray()
    n = 0
    while len(out) < megabytes * 1e6:
        number, size = rng.choice(kinds)
        body = bytes([number >> 4, (number & 0xF) << 4]) + rng.randbytes(size - 2)
        out += encode_frame(body)
        n += 1
    return bytes(out), n


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mb", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    data, n = stream(args.mb)
    print(f"{len(data) / 1e6:.2f} MB, {n} frames; Python {platform.python_version()}")

    def hand() -> None:
        f = Rtcm3Framer()
        got = 0
        for i in range(0, len(data), 4096):
            got += len(f.feed(data[i : i + 4096]))
        assert got == n, got

    t = best(hand, args.repeat)
    print(f"msd700d Rtcm3Framer      {t * 1e3:8.1f} ms  ({t / n * 1e6:.1f} µs/frame)")
    try:
        from pyrtcm import RTCMReader, calc_crc24q
    except ImportError:
        print("pyrtcm not installed: pip install pyrtcm to compare")
        return 0

    def pyrtcm_run(parsed: int) -> None:
        r = RTCMReader(io.BytesIO(data), parsed=parsed)
        got = 0
        for raw, _ in r:
            got += raw is not None
        assert got == n, got

    t = best(lambda: pyrtcm_run(0), args.repeat)
    print(
        f"pyrtcm framing (parsed=0) {t * 1e3:8.1f} ms  ({t / n * 1e6:.1f} µs/frame), no CRC check"
    )

    def pyrtcm_crc() -> None:
        r = RTCMReader(io.BytesIO(data), parsed=0)
        good = sum(calc_crc24q(raw) == 0 for raw, _ in r)
        assert good == n, good

    t = best(pyrtcm_crc, args.repeat)
    print(f"pyrtcm framing + CRC      {t * 1e3:8.1f} ms  ({t / n * 1e6:.1f} µs/frame)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

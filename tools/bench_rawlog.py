"""Benchmark (not a test): raw-log write and read speed on one hour of traffic.

One hour at 100 Hz odometry + 10 Hz GPS is 396,000 lines. Prints lines/s for
format_line alone, LogWriter.write (to a temp dir) and read_log.

    .venv/bin/python tools/bench_rawlog.py [--seconds 3600]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from msd700d.messages import Frame
from msd700d.protocol.odom import encode_odom
from msd700d.recording.rawlog import LogStats, LogWriter, format_line, read_log

GGA = b"$GPGGA,123519.00,4807.0381234,N,01131.0001234,E,4,12,0.7,545.4,M,46.9,M,1.0,0000*6A"


def frames(seconds: int) -> list[Frame]:
    out: list[Frame] = []
    t0 = 1000.0
    for i in range(seconds * 100):
        t = t0 + i * 0.01
        out.append(Frame(t, "odo", encode_odom(i * 10, 0.5123, 0.4987)))
        if i % 10 == 0:
            out.append(Frame(t + 0.003, "gps", GGA))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=int, default=3600)
    args = ap.parse_args(argv)
    fs = frames(args.seconds)
    n = len(fs)

    t = time.perf_counter()
    for f in fs:
        format_line(f)
    fmt = time.perf_counter() - t

    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        with LogWriter(d, "bench", max_bytes=1 << 30, max_total_bytes=1 << 30) as w:
            for f in fs:
                w.write(f)
            path = w.path
        wr = time.perf_counter() - t
        assert path is not None and w.frames_written == n
        size = path.stat().st_size

        stats = LogStats()
        t = time.perf_counter()
        count = sum(1 for _ in read_log(path, stats))
        rd = time.perf_counter() - t
        assert count == n, (count, n, stats)

    print(f"{n} lines, {size / 1e6:.1f} MB")
    print(f"format_line     {n / fmt:>12,.0f} lines/s")
    print(f"LogWriter.write {n / wr:>12,.0f} lines/s  ({wr:.2f} s for the run)")
    print(f"read_log        {n / rd:>12,.0f} lines/s  ({rd:.2f} s for the run)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

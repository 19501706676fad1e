"""Benchmark (not a test): SerialPort on a pty — read latency, unplug detection, and the
time from replug to the first byte, with the default backoff (0.1 s doubling to 2 s).

    .venv/bin/python tools/bench_serial.py
"""

from __future__ import annotations

import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from msd700d.transport.pty import FakePty
from msd700d.transport.serial import SerialPort


async def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        link = Path(d) / "dev"
        fake = FakePty(link)
        arrived = asyncio.Event()
        state = asyncio.Event()
        port = SerialPort(str(link), 115200, on_state=lambda o, n: state.set())

        async def consume() -> None:
            async for _ in port.chunks():
                arrived.set()

        task = asyncio.create_task(consume())

        async def until_state(name: str) -> None:
            while port.state != name:
                state.clear()
                await asyncio.wait_for(state.wait(), 10)

        async def one_byte() -> float:
            arrived.clear()
            t = time.perf_counter()
            fake.write(b"$ODOM,1,0.0,0.0*00\n")
            await asyncio.wait_for(arrived.wait(), 10)
            return time.perf_counter() - t

        await until_state("open")
        lat = sorted([await one_byte() for _ in range(2000)])
        print(
            f"read latency (pty write -> chunk): p50 {lat[1000] * 1e6:.0f} us, "
            f"p99 {lat[1980] * 1e6:.0f} us, max {lat[-1] * 1e6:.0f} us"
        )
        for gone in (0.05, 0.5, 3.0):
            detect, back = [], []
            for _ in range(3):
                t = time.perf_counter()
                fake.unplug()
                await until_state("waiting")
                detect.append(time.perf_counter() - t)
                await asyncio.sleep(gone)  # how long the cable stays out
                t = time.perf_counter()
                fake.replug()
                await until_state("open")
                await one_byte()  # written once open: bytes sent before open are flushed
                back.append(time.perf_counter() - t)
            print(
                f"unplugged {gone:4.2f} s: detected in {statistics.median(detect) * 1e3:.1f} ms, "
                f"replug -> data {statistics.median(back) * 1e3:.0f} ms (median of 3, "
                f"max {max(back) * 1e3:.0f} ms)"
            )
        port.close()
        await task
        fake.close()


if __name__ == "__main__":
    asyncio.run(main())

#!/usr/bin/env python3
"""A fake MSD700 firmware (rosserial) on a pty, for trying the daemon without the robot.

    tools/fake_rosserial.py /tmp/msd700-motor [--rate 50] [--version v1] [--speed 0.3 0.3]

publishes a pty at PATH (point ``[odometry] device`` at it, ``protocol = "rosserial"``)
and runs the fake firmware of msd700d/sim/devices/rosserial.py until Ctrl-C, printing
its counters every 5 s. With ``--bench SECONDS`` it instead starts ``msd700d run`` itself
on a bench folder and measures, for the HardwareState path, the latency from a frame
written on the pty to its pose datagram (p50/p99/max) and the daemon's CPU %. A tool,
not a test.
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from msd700d.protocol.nmea_encode import gga
from msd700d.sim.devices.rosserial import FakeFirmware
from msd700d.sim.hil import Bench, DaemonProcess
from msd700d.transport.pty import FakePty

LAT, LON = -6.8915, 107.6107


class _Timed(FakePty):
    """A FakePty remembering when each HardwareState frame was written."""

    def __init__(self, *a: object, **k: object) -> None:
        self.writes: list[float] = []
        super().__init__(*a, **k)  # type: ignore[arg-type]

    def write(self, data: bytes) -> int:
        if len(data) > 40 and data[5:7] == b"\x7d\x00":  # a HardwareState frame (id 125)
            self.writes.append(time.monotonic())  # before: the daemon may read it at once
        return super().write(data)


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q / 100 * (len(s) - 1)))]


async def serve(args: argparse.Namespace) -> None:
    pty = FakePty(args.path)
    fw = FakeFirmware(pty, rate_hz=args.rate, version=args.version, debug_text=args.debug_text)
    fw.set_speeds(*args.speed)
    print(f"{args.path} -> {pty.slave_path}", file=sys.stderr)
    task = asyncio.create_task(fw.run())
    try:
        while True:
            await asyncio.sleep(5)
            print(json.dumps(dict(fw.counts) | {"configured": fw.configured}), file=sys.stderr)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        pty.close()


async def bench(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory() as d:
        b = Bench(
            Path(d),
            {
                "datum": {"lat": LAT, "lon": LON},
                "odometry": {"protocol": "rosserial", "baud": 57600},
            },
        )
        b.odo.close()
        b.odo = _Timed(Path(d) / "odo")
        daemon = DaemonProcess(b.config_path)
        try:
            await daemon.wait_notify("READY=1", timeout=15)
            fw = FakeFirmware(b.odo, rate_hz=args.rate, version=args.version)
            task = asyncio.create_task(fw.run())
            await asyncio.wait_for(fw.configured_event.wait(), 10)
            for i in range(3):
                b.gps.write(gga(3600.0 + i, LAT, LON, 4, 12, 0.6, 700.0) + b"\r\n")
            fw.set_speeds(*args.speed)
            await asyncio.sleep(1.0)
            b.poses.drain()
            cpu0, t0 = _cpu_seconds(daemon.proc.pid), time.monotonic()
            got: list[tuple[float, bytes]] = []
            while (left := args.bench - (time.monotonic() - t0)) > 0:
                with contextlib.suppress(TimeoutError):
                    data = await b.poses.recv(left)
                    got.append((time.monotonic(), data))
            cpu = (_cpu_seconds(daemon.proc.pid) - cpu0) / (time.monotonic() - t0) * 100
            task.cancel()
            writes = b.odo.writes
            lat_ms, read_ms = [], []
            for arrived, data in got:
                t = json.loads(data)["t"]  # the daemon's receive stamp of the frame
                k = bisect.bisect_right(writes, t + 1e-6) - 1  # the frame this pose came from
                if k >= 0:
                    lat_ms.append((arrived - writes[k]) * 1000)
                    read_ms.append((t - writes[k]) * 1000)
            print(
                f"{len(got)} poses in {args.bench:.0f} s at {args.rate:g} Hz ({args.version}): "
                f"pty → pose datagram p50 {_pct(lat_ms, 50):.2f} ms, "
                f"p99 {_pct(lat_ms, 99):.2f} ms, max {max(lat_ms):.2f} ms "
                f"(of which pty → read p50 {_pct(read_ms, 50):.2f} ms); "
                f"daemon CPU {cpu:.1f} % of one core; firmware {dict(fw.counts)}"
            )
        finally:
            daemon.close()
            b.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("path", nargs="?", help="symlink to create for the pty (serve mode)")
    ap.add_argument("--rate", type=float, default=50.0, help="publish rate, Hz")
    ap.add_argument("--version", choices=("v0", "v1", "v2"), default="v1")
    ap.add_argument("--speed", type=float, nargs=2, default=(0.3, 0.3), metavar=("L", "R"))
    ap.add_argument("--debug-text", action="store_true", help="print firmware debug text too")
    ap.add_argument("--bench", type=float, metavar="SECONDS", help="measure the daemon instead")
    args = ap.parse_args(argv)
    if args.bench:
        asyncio.run(bench(args))
    elif args.path:
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(serve(args))
    else:
        ap.error("give PATH, or --bench SECONDS")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

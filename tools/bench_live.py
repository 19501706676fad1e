#!/usr/bin/env python3
"""Benchmark the live daemon: pty → pose datagram latency, CPU, memory, start-up.

    python tools/bench_live.py [--seconds 60] [--odo-hz 100] [--gps-hz 10]

Runs ``msd700d run`` as a subprocess on two fake serial ports, plays a simulated drive at
the given rates in real time with recording on (``--no-record``: off), and measures: the
latency from writing an odometry line on the pty to receiving its pose datagram over UDP
(p50, p99, max), the daemon's CPU time as % of one core, its peak RSS, the time from exec
to READY=1, and the budget per stage of the same lines (tools/stage_budget.py; the rest
of the daemon's CPU is its reads, event loop and wake-ups), and alongside it, on the same
lines at the same moments, the floor: a bare asyncio process that reads each line and
sends a datagram per odometry line (what handling lines as they come costs before any
work; the machine's load moves both alike), with the wake-ups (voluntary context
switches) and reads per input line of both from /proc. ``--event-loop uvloop`` runs the
daemon on uvloop. The daemon runs with the ``Environment=`` of the shipped systemd unit
(``--no-unit-env``: without it). Targets on a 2-core machine:
p50 ≤ 0.5 ms, p99 ≤ 2 ms, CPU ≤ 1 %, RSS ≤ 60 MB, READY ≤ 1 s. A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import os
import shlex
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "tools"))

from stage_budget import measure, table  # noqa: E402

from msd700d import config  # noqa: E402
from msd700d.protocol.pose_json import decode_pose  # noqa: E402
from msd700d.recording.rawlog import format_line  # noqa: E402
from msd700d.sim import presets, simulate  # noqa: E402
from msd700d.sim.hil import Bench, DaemonProcess  # noqa: E402
from msd700d.transport.pty import FakePty  # noqa: E402

# The process-model floor: an asyncio process that only reads each line from the pty and
# sends one datagram per odometry line — what any daemon handling lines as they come pays
# for its wake-ups before doing any work.
_FLOOR = r"""
import asyncio, os, socket, sys
async def main():
    fd = os.open(sys.argv[1], os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setblocking(False)
    addr = ("127.0.0.1", int(sys.argv[2]))
    def ready():
        data = os.read(fd, 4096)
        if b"$ODOM" in data:
            s.sendto(data, addr)
    asyncio.get_running_loop().add_reader(fd, ready)
    await asyncio.Event().wait()
asyncio.run(main())
"""


def unit_environment(unit: Path = ROOT / "systemd" / "msd700d.service") -> dict[str, str]:
    """The ``Environment=`` the shipped systemd unit runs the daemon with."""
    env: dict[str, str] = {}
    for line in unit.read_text().splitlines():
        if line.startswith("Environment="):
            for item in shlex.split(line.removeprefix("Environment=")):
                key, _, value = item.partition("=")
                env[key] = value
    return env


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime + stime


def _sys_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[12]) / os.sysconf("SC_CLK_TCK")  # stime: the kernel's share


def _switches(pid: int) -> tuple[int, int, int]:
    """(voluntary context switches over all threads, read-type and write-type syscalls):
    a voluntary switch is the process going to sleep, so each is one wake-up after it;
    /proc/PID/io's syscr counts read(2) and its kin (not epoll_wait, not sendto)."""
    vol = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            for line in (task / "status").read_text().splitlines():
                if line.startswith("voluntary_ctxt_switches:"):
                    vol += int(line.split()[1])
    try:
        io = dict(line.split(": ") for line in Path(f"/proc/{pid}/io").read_text().splitlines())
        return vol, int(io["syscr"]), int(io["syscw"])
    except (OSError, KeyError, ValueError):  # not readable here: the wake-ups only
        return vol, 0, 0


def _rss_mb(pid: int, key: str = "VmHWM") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q / 100 * (len(s) - 1)))]


async def bench(
    seconds: float,
    odo_hz: float,
    gps_hz: float,
    record: bool,
    event_loop: str = "asyncio",
    env: dict[str, str] | None = None,
) -> None:
    sc = presets.nominal(seed=2, duration_s=seconds + 5)
    sc = dataclasses.replace(
        sc,
        odo=dataclasses.replace(sc.odo, rate_hz=odo_hz),
        gps=dataclasses.replace(sc.gps, rate_hz=gps_hz),
    )
    run = simulate(sc)
    sc_datum = run.datum_section()
    frames = [f for f in run.frames if f.stream != "ctl"]
    with tempfile.TemporaryDirectory() as d:
        sections = {"datum": run.datum_section(), "daemon": {"event_loop": event_loop}}
        if record:
            sections["record"] = {"dir": str(Path(d) / "rec")}
        bench = Bench(Path(d), sections)
        daemon = DaemonProcess(bench.config_path, env=env)
        floor_pty = FakePty(Path(d) / "floor")
        floor_rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        floor_rx.bind(("127.0.0.1", 0))
        floor = subprocess.Popen(
            [sys.executable, "-c", _FLOOR, str(floor_pty.link), str(floor_rx.getsockname()[1])]
        )
        try:
            await (await daemon.serving(bench.socket_path)).close()
            ready_s = next(t for t, f in daemon.messages if f == "READY=1") - daemon.started
            pid = daemon.proc.pid
            odo_writes: list[float] = []
            played = []
            received: list[tuple[float, bytes]] = []
            loop = asyncio.get_running_loop()
            stop = False

            async def rx() -> None:
                while not stop:
                    try:
                        data = await bench.poses.recv(0.5)
                    except TimeoutError:
                        continue
                    received.append((time.monotonic(), data))

            rx_task = asyncio.create_task(rx())
            cpu0 = _cpu_seconds(pid)
            sys0 = _sys_seconds(pid)
            floor0 = _cpu_seconds(floor.pid)
            sw0 = _switches(pid)
            floor_sw0 = _switches(floor.pid)
            wall0 = time.monotonic()
            t0_log = frames[0].t
            t0 = loop.time()
            for f in frames:
                if f.t - t0_log > seconds:
                    break
                delay = t0 + (f.t - t0_log) - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
                now = time.monotonic()
                bench.device(f.stream).write(f.payload + b"\r\n")
                floor_pty.write(f.payload + b"\r\n")  # after: the latency is the daemon's
                played.append(f)
                if f.stream == "odo":
                    odo_writes.append(now)
            await asyncio.sleep(0.5)
            stop = True
            await rx_task
            cpu = _cpu_seconds(pid) - cpu0
            kernel = _sys_seconds(pid) - sys0
            floor_cpu = _cpu_seconds(floor.pid) - floor0
            sw = [b - a for a, b in zip(sw0, _switches(pid), strict=True)]
            floor_sw = [b - a for a, b in zip(floor_sw0, _switches(floor.pid), strict=True)]
            wall = time.monotonic() - wall0
            rss = _rss_mb(pid)
        finally:
            floor.kill()
            floor.wait()
            floor_pty.close()
            floor_rx.close()
            daemon.terminate()
            daemon.close()
            bench.close()
    # Poses start with the first fix; the last len(received) odometry writes match them.
    first = len(odo_writes) - len(received)
    lat_ms = [
        (t_rx - odo_writes[first + i]) * 1e3
        for i, (t_rx, _) in enumerate(received)
        if first + i >= 0
    ]
    decode_pose(received[-1][1])
    print(
        f"odometry {odo_hz:g} Hz + GPS {gps_hz:g} Hz for {seconds:g} s: "
        f"{len(odo_writes)} odometry lines, {len(received)} poses received"
    )
    print(
        f"latency pty write → pose datagram: p50 {_pct(lat_ms, 50):.3f} ms, "
        f"p99 {_pct(lat_ms, 99):.3f} ms, max {max(lat_ms):.3f} ms"
    )
    print(
        f"daemon CPU {cpu / wall * 100:.2f} % of one core ({cpu / len(played) * 1e6:.0f} µs "
        f"per input line, {kernel / cpu * 100 if cpu else 0:.0f} % of it in the kernel, "
        f"recording {'on' if record else 'off'}); peak RSS {rss:.1f} MB; "
        f"exec → READY {ready_s * 1e3:.0f} ms"
    )
    print(
        f"floor, measured alongside: an asyncio process that only reads the same lines and "
        f"sends a datagram per odometry line takes {floor_cpu / wall * 100:.2f} % of one core "
        f"({floor_cpu / len(played) * 1e6:.0f} µs per line): the wake-ups alone"
    )
    lines = len(played)
    print(
        f"per input line: daemon {sw[0] / lines:.2f} wake-ups, {sw[1] / lines:.2f} reads, "
        f"{sw[2] / lines:.3f} writes (the recording's; a UDP send per pose is not counted); "
        f"floor {floor_sw[0] / lines:.2f} wake-ups, {floor_sw[1] / lines:.2f} reads"
    )
    # The same lines through the daemon's components one stage at a time; what the daemon
    # spent beyond their sum is its reads, event loop and wake-ups.
    cfg = config.from_dict({"datum": sc_datum})
    budget, n, _ = measure([format_line(f) for f in played], cfg, live=True)
    if not record:
        budget = [b for b in budget if b[0] != "record"]
    print(table(budget, n, cpu, "read, event loop, wake-ups"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--odo-hz", type=float, default=100.0)
    ap.add_argument("--gps-hz", type=float, default=10.0)
    ap.add_argument("--no-record", action="store_true", help="run with recording off")
    ap.add_argument(
        "--event-loop",
        choices=["asyncio", "uvloop"],
        default="asyncio",
        help="the daemon's [daemon] event_loop (uvloop: the uvloop extra)",
    )
    ap.add_argument(
        "--no-unit-env",
        action="store_true",
        help="run the daemon without the systemd unit's Environment= (its malloc settings)",
    )
    args = ap.parse_args(argv)
    env = {} if args.no_unit_env else unit_environment()
    print(f"daemon environment: {' '.join(f'{k}={v}' for k, v in env.items()) or '(inherited)'}")
    asyncio.run(
        bench(args.seconds, args.odo_hz, args.gps_hz, not args.no_record, args.event_loop, env)
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Hardware in the loop without hardware: the real daemon against fake devices on ptys.

Used by ``msd700d sim``, ``tools/playlog.py``, ``tools/bench_live.py`` and the
end-to-end tests, like gpsd's gpsfake:

- :class:`Bench` lays out a folder with two fake serial devices (FakePty symlinks
  ``gps`` and ``odo``), a control socket path, a config file and a UDP receiver;
- :class:`DaemonProcess` runs ``python -m msd700d run --config …`` as a subprocess and
  learns READY / WATCHDOG / STATUS from it over its own NOTIFY_SOCKET, exactly as
  systemd would;
- :func:`play` writes a simulated run's frames to the devices in real time (× speed) and
  sends its control commands through the socket.

Frames are written with the real codecs' bytes (the simulator builds them with
``protocol.nmea_encode`` and ``protocol.odom``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Collection, Iterable
from pathlib import Path
from typing import Any, Protocol

from ..config import toml_value
from ..messages import Frame
from ..transport.clock import SPEED_ENV
from ..transport.pty import FakePty


def write_config(path: Path, sections: dict[str, dict[str, Any]]) -> None:
    """Write nested dicts as TOML tables ([noise.before] and the like)."""
    lines: list[str] = []

    def table(name: str, keys: dict[str, Any]) -> None:
        leaves = {k: v for k, v in keys.items() if not isinstance(v, dict)}
        if leaves or not keys:
            lines.append(f"[{name}]")
            lines.extend(f"{k} = {toml_value(v)}" for k, v in leaves.items())
            lines.append("")
        for k, v in keys.items():
            if isinstance(v, dict):
                table(f"{name}.{k}", v)

    for name, keys in sections.items():
        table(name, keys)
    path.write_text("\n".join(lines))


class PoseReceiver:
    """A UDP socket on loopback collecting pose datagrams."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Room for a few seconds of 100 Hz poses, so a busy test loses none.
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.address = f"127.0.0.1:{self.sock.getsockname()[1]}"

    def drain(self) -> list[tuple[float, bytes]]:
        """Everything received so far, each with its arrival time (monotonic)."""
        out: list[tuple[float, bytes]] = []
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return out
            out.append((time.monotonic(), data))

    async def recv(self, timeout: float) -> bytes:
        loop = asyncio.get_running_loop()
        return await asyncio.wait_for(loop.sock_recv(self.sock, 65536), timeout)

    def close(self) -> None:
        self.sock.close()


class Bench:
    """A folder with fake devices, a config for the daemon and a pose receiver."""

    def __init__(self, root: Path, config: dict[str, dict[str, Any]] | None = None) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.gps = FakePty(self.root / "gps")
        self.odo = FakePty(self.root / "odo")
        self.socket_path = self.root / "control.sock"
        self.poses = PoseReceiver()
        sections: dict[str, dict[str, Any]] = {
            "gps": {"device": str(self.gps.link), "baud": 115200},
            "odometry": {"device": str(self.odo.link), "baud": 115200},
            "output": {"udp": [self.poses.address]},
            "control": {"socket": str(self.socket_path)},
            "log": {"format": "json"},
        }
        for name, keys in (config or {}).items():
            sections.setdefault(name, {}).update(keys)
        self.config = sections
        self.config_path = self.root / "msd700d.toml"
        write_config(self.config_path, sections)

    def device(self, stream: str) -> FakePty:
        return self.gps if stream == "gps" else self.odo

    def close(self) -> None:
        self.gps.close()
        self.odo.close()
        self.poses.close()


class DaemonProcess:
    """``msd700d run`` as a subprocess, with systemd's notify protocol on our side."""

    def __init__(
        self,
        config_path: Path,
        *,
        watchdog_s: float | None = None,
        log_path: Path | None = None,
        env: dict[str, str] | None = None,
        clock_speed: float = 1.0,
    ) -> None:
        """``clock_speed``: the daemon's stamps advance this many times faster than the
        monotonic clock (``$MSD700D_CLOCK_SPEED``, transport/clock.py). Pass the speed
        :func:`play` is given, so that a run played faster than real time is stamped in
        the frames' own time, as on the robot: the time-valued settings (``gps.delay_s``,
        windows in seconds) then mean what they say. A stamp T is then monotonic time
        T / clock_speed."""
        self.config_path = config_path
        self.clock_speed = clock_speed
        self.notify_path = config_path.parent / "notify.sock"
        with contextlib.suppress(FileNotFoundError):
            self.notify_path.unlink()
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(self.notify_path))
        self.notify.setblocking(False)
        self.messages: list[tuple[float, str]] = []
        env = dict(
            os.environ, **(env or {}), NOTIFY_SOCKET=str(self.notify_path), PYTHONUNBUFFERED="1"
        )
        if clock_speed != 1.0:
            env[SPEED_ENV] = repr(float(clock_speed))
        if watchdog_s:
            env["WATCHDOG_USEC"] = str(int(watchdog_s * 1e6))
        self.log_path = log_path or config_path.parent / "daemon.log"
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in close()
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "msd700d", "run", "--config", str(config_path)],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=env,
        )

    def poll_notify(self) -> list[str]:
        got = []
        while True:
            try:
                data = self.notify.recv(4096)
            except BlockingIOError:
                break
            for field in data.decode(errors="replace").split("\n"):
                self.messages.append((time.monotonic(), field))
                got.append(field)
        return got

    async def wait_notify(self, prefix: str, timeout: float = 10.0) -> float:
        """Wait for a notify field starting with ``prefix``; returns its arrival time."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        seen = len(self.messages)
        while True:
            self.poll_notify()
            for t, field in self.messages[seen:]:
                if field.startswith(prefix):
                    return t
            seen = len(self.messages)
            if self.proc.poll() is not None:
                raise RuntimeError(f"daemon exited with {self.proc.returncode}: {self.log_text()}")
            left = deadline - loop.time()
            if left <= 0:
                raise TimeoutError(f"no {prefix!r} from the daemon in {timeout} s")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(loop.sock_recv(self.notify, 0), min(left, 0.5))

    async def serving(self, socket_path: Path | str, timeout: float = 15.0) -> ControlClient:
        """Wait for READY=1, then until both input ports are open (bytes written before
        the daemon opens a port are flushed by the open); returns a control client."""
        self.poll_notify()
        if not any(f == "READY=1" for _, f in self.messages):
            await self.wait_notify("READY=1", timeout=timeout)
        ctl = await ControlClient.connect(socket_path)
        await ctl.wait_ports_open()
        return ctl

    def log_text(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")[-4000:]

    def terminate(self, timeout: float = 5.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._log.close()
        self.notify.close()
        with contextlib.suppress(FileNotFoundError):
            self.notify_path.unlink()


class ControlClient:
    """An asyncio client of the control socket (JSON lines)."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    @classmethod
    async def connect(cls, path: Path | str, timeout: float = 10.0) -> ControlClient:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            try:
                r, w = await asyncio.open_unix_connection(str(path))
                return cls(r, w)
            except (FileNotFoundError, ConnectionRefusedError):
                if loop.time() > deadline:
                    raise
                await asyncio.sleep(0.05)

    async def request(self, obj: dict[str, Any] | bytes, timeout: float = 5.0) -> dict[str, Any]:
        data = obj if isinstance(obj, bytes) else json.dumps(obj).encode() + b"\n"
        self.writer.write(data)
        await self.writer.drain()
        line = await asyncio.wait_for(self.reader.readline(), timeout)
        if not line:
            raise ConnectionError("control socket closed")
        reply: dict[str, Any] = json.loads(line)
        return reply

    async def wait_status(
        self,
        pred: Callable[[dict[str, Any]], bool],
        timeout: float = 10.0,
        interval: float = 0.02,
        on_poll: Callable[[], object] | None = None,
    ) -> dict[str, Any]:
        """Poll the daemon's status until ``pred`` holds; TimeoutError (with the last
        status) after ``timeout``. ``on_poll`` runs after each poll."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            st = await self.request({"cmd": "status"})
            if on_poll is not None:
                on_poll()
            if pred(st):
                return st
            if loop.time() > deadline:
                raise TimeoutError(json.dumps(st)[:3000])
            await asyncio.sleep(interval)

    async def wait_ports_open(self, timeout: float = 10.0) -> dict[str, Any]:
        """Wait until both input ports are open: bytes written before the daemon opens a
        port are flushed by the open, as on real hardware."""
        return await self.wait_status(
            lambda st: all(p["state"] == "open" for p in st["ports"].values()), timeout
        )

    async def close(self) -> None:
        self.writer.close()
        with contextlib.suppress(Exception):
            await self.writer.wait_closed()


class Devices(Protocol):
    def device(self, stream: str) -> FakePty: ...


async def play(
    frames: Iterable[Frame],
    bench: Devices,
    *,
    speed: float = 1.0,
    control: ControlClient | None = None,
    on_reply: Callable[[dict[str, Any], dict[str, Any]], None] | None = None,
    on_tick: Callable[[float], None] | None = None,
    line_end: bytes = b"\r\n",
    raw: Collection[str] = (),
    lossless: bool = False,
    stall_timeout: float = 5.0,
    dropped: Counter[str] | None = None,
) -> tuple[int, float, float]:
    """Write frames to the fake devices at their times (÷ speed); ctl frames go to the
    control socket. A frame is written with ``line_end`` after it, but on the streams in
    ``raw`` (a rosserial ``odo``: binary frames, recorded as received) as it is.
    ``bench`` is anything with ``device(stream) -> FakePty``. A fake device drops what its
    reader has no room for, as a UART does; with ``lossless`` the play waits instead (as
    if the line had flow control) — up to ``stall_timeout`` per frame, then the rest of
    that frame is dropped; bytes not written are counted in ``dropped`` by stream.
    Returns (frames played, first frame's log time, its monotonic time): a stamp T of a
    daemon whose clock runs at ``clock_speed`` (:class:`DaemonProcess`) then corresponds
    to log time t0_log + (T / clock_speed − t0_wall)·speed."""
    loop = asyncio.get_running_loop()
    if dropped is None:
        dropped = Counter()
    t0_wall = loop.time()  # the same clock as the daemon's time.monotonic()
    t0_log: float | None = None
    n = 0
    for frame in frames:
        if t0_log is None:
            t0_log = frame.t
        due = t0_wall + (frame.t - t0_log) / speed
        delay = due - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        if on_tick is not None:
            on_tick(frame.t)
        if frame.stream == "ctl":
            if control is not None:
                request = json.loads(frame.payload)
                reply = await control.request(request)
                if on_reply is not None:
                    on_reply(request, reply)
        else:
            end = b"" if frame.stream in raw else line_end
            data = frame.payload + end
            dev = bench.device(frame.stream)
            sent = dev.write(data)
            if lossless and sent < len(data):
                give_up = loop.time() + stall_timeout
                while sent < len(data) and loop.time() < give_up:
                    await asyncio.sleep(0.001)  # the reader drains the line meanwhile
                    sent += dev.write(data[sent:])
            if sent < len(data):
                dropped[frame.stream] += len(data) - sent
        n += 1
    return n, t0_log if t0_log is not None else 0.0, t0_wall


class Harness:
    """A running daemon and its bench, with the waits end-to-end tests need: poses
    collected from UDP, status through the control socket, predicates with a timeout."""

    def __init__(self, bench: Bench, daemon: DaemonProcess) -> None:
        self.bench = bench
        self.daemon = daemon
        self.poses: list[bytes] = []

    def collect(self) -> list[bytes]:
        self.poses.extend(d for _, d in self.bench.poses.drain())
        return self.poses

    async def wait_poses(self, n: int, timeout: float = 10.0) -> list[bytes]:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while len(self.collect()) < n:
            if loop.time() > deadline:
                raise TimeoutError(f"{len(self.poses)} poses, wanted {n}")
            with contextlib.suppress(TimeoutError):
                self.poses.append(await self.bench.poses.recv(deadline - loop.time()))
        return self.poses

    async def status(self) -> dict[str, Any]:
        c = await ControlClient.connect(self.bench.socket_path)
        try:
            return await c.request({"cmd": "status"})
        finally:
            await c.close()

    async def wait_status(
        self, pred: Callable[[dict[str, Any]], bool], timeout: float = 10.0
    ) -> dict[str, Any]:
        """Poll the status until ``pred`` holds, collecting poses meanwhile."""
        c = await ControlClient.connect(self.bench.socket_path)
        try:
            return await c.wait_status(pred, timeout, interval=0.05, on_poll=self.collect)
        finally:
            await c.close()

    async def drive(self, frames: list[Frame], *, speed: float = 5.0) -> dict[str, Any]:
        """Play ``frames`` (``ctl`` ones to the control socket), losslessly, and wait
        until the daemon has handled every odometry frame: its status then."""
        ctl = await self.daemon.serving(self.bench.socket_path)
        try:
            await play(frames, self.bench, speed=speed, control=ctl, lossless=True)
        finally:
            await ctl.close()
        n_odo = sum(1 for f in frames if f.stream == "odo")
        return await self.wait_status(
            lambda s: s["ports"]["odo"]["frames"] >= n_odo and s["queue_depth"] == 0
        )

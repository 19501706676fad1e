#!/usr/bin/env python3
"""Fault injection against the real daemon on ptys: it must survive everything, lose nothing.

    python tools/faults.py [--short] [--seed N] [--json FILE]

Plays a simulated drive in real time into ``msd700d run`` (a subprocess, fake serial
ports on ptys, GPS at ``baud = "auto"``, systemd watchdog 1 s, recording on a 2 MB tmpfs
when this runs as root) and injects, on a seeded schedule: unplug/replug of each port
and of both at once (gaps 0.2-5 s); bursts of random bytes and of NUL bytes; 2 % of lines
corrupted (bit flips, truncation, two lines glued); 1 MB lines without a newline; the GPS
at the wrong baud (bytes re-encoded as a UART receiver at another rate would see them,
since a pty ignores termios rates), then back, so the daemon must re-probe; GPS time
going backwards and a repeated epoch; the motor controller restarting (counter back to
0) after a 3 s pause; duplicated odometry lines; SIGSTOP past the watchdog, SIGCONT; the
recording directory filling up and getting space back; SIGKILL in the middle of
recording. ``--short`` (CI, about a minute) does each fault at least once; the full run
does 10 unplugs per port and 10 MB of random bytes per port.

Accounting: every byte the runner writes while a port is open (the daemon has opened
the device) goes through a mirror :class:`LineFramer`, so "frames in" is exact. Before a
fault that breaks the link the runner stops writing to that port and waits until the
daemon's framer has counted everything it wrote (a checkpoint); bytes written while a
port is unplugged, or before the daemon has reopened it, are not "in". The daemon's
status must then show, per port, framing tally == mirror tally and decoded used +
ignored + rejected == frames: nothing vanishes silently. Exit status 0 only if every
check passed (0 crashes, 0 unaccounted frames, every surviving raw log replays).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from msd700d import config as config_mod  # noqa: E402
from msd700d.commands.replay import replay_file  # noqa: E402
from msd700d.protocol.checksum import xor_checksum  # noqa: E402
from msd700d.protocol.framing import LineFramer  # noqa: E402
from msd700d.protocol.odom import encode_odom  # noqa: E402
from msd700d.recording.rawlog import LogStats, read_log  # noqa: E402
from msd700d.sim import presets, simulate  # noqa: E402
from msd700d.sim.hil import Bench, ControlClient, DaemonProcess  # noqa: E402
from msd700d.transport.pty import FakePty  # noqa: E402

MAX_LINE = 4096  # the daemon's PortSource framer limit
WATCHDOG_S = 1.0
PROBE_WINDOW_S = 2.5  # SerialPort's per-rate probe timeout
_ODOM = re.compile(rb"\$ODOM,(\d+),([^,]+),([^*]+)\*")


# --- the wrong-baud channel ------------------------------------------------------------


def wrong_baud(data: bytes, tx_baud: int, rx_baud: int) -> bytes:
    """What a UART receiving at ``rx_baud`` reads from ``data`` sent at ``tx_baud`` (8N1).

    The line idles high; a byte is a low start bit, 8 data bits LSB first, a high stop
    bit. The receiver waits for a falling edge, samples each bit in its middle at its own
    rate, and on a framing error (low stop bit) delivers NUL, as Linux does without
    PARMRK. Back-to-back bytes, as a receiver streaming NMEA sends them.
    """
    bits: list[int] = []
    for b in data:
        bits.append(0)
        bits.extend((b >> i) & 1 for i in range(8))
        bits.append(1)
    n = len(bits)

    def level(t: float) -> int:
        i = int(t * tx_baud)
        return bits[i] if i < n else 1

    out = bytearray()
    t = 0.0
    end = n / tx_baud
    while t < end:
        # Next falling edge: the first low TX bit at or after t.
        i = int(t * tx_baud)
        while i < n and bits[i] == 1:
            i += 1
        if i >= n:
            break
        edge = max(t, i / tx_baud)
        value = 0
        for k in range(8):
            value |= level(edge + (1.5 + k) / rx_baud) << k
        stop = level(edge + 9.5 / rx_baud)
        out.append(value if stop else 0)
        t = edge + 9.5 / rx_baud + 1e-12
    return bytes(out)


def _nmea_with_time(line: bytes, shift_s: float) -> bytes:
    """The sentence with its hhmmss.ss time field moved by ``shift_s`` (new checksum)."""
    star = line.rfind(b"*")
    body = line[1:star] if star > 0 else line[1:]
    fields = body.split(b",")
    if len(fields) < 2 or len(fields[1]) < 6:
        return line
    f = fields[1]
    tod = int(f[0:2]) * 3600 + int(f[2:4]) * 60 + float(f[4:])
    tod = (tod + shift_s) % 86400
    h, rem = divmod(tod, 3600)
    m, s = divmod(rem, 60)
    fields[1] = b"%02d%02d%05.2f" % (h, m, s)
    body = b",".join(fields)
    return b"$%s*%02X" % (body, xor_checksum(body))


# --- ports with exact accounting ----------------------------------------------------------


@dataclass
class Port:
    name: str
    dev: FakePty
    mirror: LineFramer = field(default_factory=lambda: LineFramer(MAX_LINE))
    live: bool = True  # the daemon has the device open: what we write is "in"
    busy: bool = False  # a fault owns the port: the player skips its frames
    written_not_in: int = 0  # bytes written while not live
    # Frames the daemon framed from bytes written while it had the port open but that the
    # mirror cannot know (the wrong-baud garbage before the daemon re-probes: where the
    # probe starts eating bytes is the daemon's decision), taken from its count.
    excluded: Counter[str] = field(default_factory=Counter)
    skipped_frames: int = 0  # drive frames not written (port busy/unplugged)

    def send(self, data: bytes) -> int:
        n = self.dev.write(data)
        if self.live:
            self.mirror.feed(data[:n])
        else:
            self.written_not_in += n
        return n

    async def send_all(self, data: bytes, timeout: float = 30.0) -> int:
        """Write all of ``data`` as the daemon drains the pty; returns bytes accepted."""
        view = memoryview(data)
        done = 0
        deadline = time.monotonic() + timeout
        while done < len(data) and time.monotonic() < deadline:
            n = self.send(bytes(view[done : done + 65536]))
            done += n
            if n == 0:
                await asyncio.sleep(0.002)
            else:
                await asyncio.sleep(0)
        return done

    def expected(self) -> dict[str, int]:
        return dict(+(self.mirror.tally + self.excluded))


# --- the run -------------------------------------------------------------------------------


@dataclass
class Fault:
    injected: int = 0
    recovery: list[float] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


class Runner:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.short = args.short
        self.rng = random.Random(args.seed)
        self.faults: dict[str, Fault] = defaultdict(Fault)
        self.problems: list[str] = []
        self.checkpoints = 0
        self.unaccounted = 0
        self.notify: list[tuple[float, str]] = []
        self.poses: list[float] = []
        self.flags: Counter[str] = Counter()
        self.stop_play = False
        self.stopped = False  # SIGSTOP in effect
        self.tmpfs: Path | None = None
        self._ctl_tasks: set[asyncio.Task[None]] = set()

    # -- helpers ----------------------------------------------------------------------

    def note(self, fault: str, recovery: float | None = None, text: str = "") -> None:
        f = self.faults[fault]
        f.injected += 1
        if recovery is not None:
            f.recovery.append(recovery)
        if text:
            f.notes.append(text)

    async def status(self, timeout: float = 10.0) -> dict[str, Any]:
        return await self.ctl.request({"cmd": "status"}, timeout=timeout)

    async def wait_status(self, pred: Any, timeout: float = 20.0, what: str = "") -> float:
        """Poll status until ``pred(status)``; returns when (monotonic)."""
        deadline = time.monotonic() + timeout
        while True:
            st = await self.status()
            if pred(st):
                return time.monotonic()
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what}: {json.dumps(st['ports'])[:600]}")
            await asyncio.sleep(0.02)

    def state(self, st: dict[str, Any], port: str) -> str:
        return str(st["ports"][port]["state"])

    async def checkpoint(self, ports: list[Port], where: str) -> None:
        """Every byte written so far has been framed: the daemon's tally == the mirror's."""
        for p in ports:
            if p.mirror.pending:
                p.send(b"\n")  # end the line (a partial write left it open)
        deadline = time.monotonic() + 15
        while True:
            st = await self.status()
            diffs = {}
            for p in ports:
                got = st["ports"][p.name]["framing"]
                if got != p.expected():
                    diffs[p.name] = (got, p.expected())
            if not diffs:
                self.checkpoints += 1
                self.check_decoded(st)
                return
            if time.monotonic() > deadline:
                self.problems.append(f"checkpoint {where}: framing differs {diffs}")
                return
            await asyncio.sleep(0.02)

    def check_decoded(self, st: dict[str, Any]) -> None:
        for name, p in st["ports"].items():
            d = p["decoded"]
            total = d["used"] + sum(d["ignored"].values()) + sum(d["rejected"].values())
            if total != p["frames"]:
                self.problems.append(f"{name}: decoded {total} != frames {p['frames']}: {d}")
        if st.get("internal_errors"):
            self.problems.append(f"internal errors: {st['internal_errors']}")

    async def next_used(self, port: str, timeout: float = 20.0) -> float:
        st = await self.status()
        used = st["ports"][port]["decoded"]["used"]
        t = await self.wait_status(
            lambda s: s["ports"][port]["decoded"]["used"] > used, timeout, f"{port} used"
        )
        return t

    # -- background tasks ---------------------------------------------------------------

    # The background loops end on ``stop_play`` as well as on their cancel: on Python
    # 3.11 ``asyncio.wait_for`` can lose a cancel that lands as its inner receive
    # completes or times out (a known race of wait_for before 3.12), and a loop that only
    # waited for the cancel then ran for ever (one CI run hung at the end of the short
    # run, its event loop idle in select).

    async def watch_notify(self) -> None:
        while not self.stop_play:
            self.daemon.poll_notify()
            await asyncio.sleep(0.02)

    async def receive_poses(self) -> None:
        while not self.stop_play:
            with contextlib.suppress(TimeoutError):
                await self.bench.poses.recv(0.5)
                self.poses.append(time.monotonic())

    async def play(self, frames: list[Any]) -> None:
        """The drive in real time, with the line-level faults of the schedule."""
        loop = asyncio.get_running_loop()
        t0_log = frames[0].t
        t0 = loop.time()
        rng = random.Random(self.args.seed + 1)
        ports = {"gps": self.gps, "odo": self.odo}
        odo_base: int | None = None  # controller restart: counter offset
        odo_pause_until = -1.0
        last_epoch: list[bytes] = []
        epoch_time = b""
        back_left = 0
        glue: dict[str, bytes] = {}
        i = 0
        lap = 0.0
        while not self.stop_play:
            f = frames[i]
            due = t0 + (f.t - t0_log) + lap
            delay = due - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            i += 1
            if i == len(frames):  # loop the drive (a long full run)
                i, lap = 0, lap + frames[-1].t - t0_log + 0.02
            if f.stream == "ctl":
                task = asyncio.create_task(self.send_ctl(f.payload))
                self._ctl_tasks.add(task)
                task.add_done_callback(self._ctl_tasks.discard)
                continue
            port = ports[f.stream]
            payload = f.payload
            if f.stream == "odo":
                if self.flags.pop("odo_restart", 0):
                    odo_pause_until = loop.time() + 3.0
                    odo_base = None
                    self.faults["motor controller restart + 3 s pause"].injected += 1
                if loop.time() < odo_pause_until:
                    continue
                m = _ODOM.match(payload)
                if m is not None and odo_pause_until > 0:
                    t_ms = int(m[1])
                    if odo_base is None:
                        odo_base = t_ms
                        self.flags["odo_resumed_at"] = int(loop.time() * 1e6)
                    payload = encode_odom(t_ms - odo_base, float(m[2]), float(m[3]))
            else:
                fields = payload.split(b",")
                t_field = fields[1] if len(fields) > 1 else b""
                if t_field != epoch_time:  # a new epoch starts with this sentence
                    live = not port.busy and port.live and port.dev.plugged
                    if self.flags["gps_repeat"] and last_epoch and live:
                        del self.flags["gps_repeat"]
                        for ln in last_epoch:
                            port.send(ln + b"\r\n")
                        self.note("GPS repeated epoch")
                    back_left = max(back_left - 1, 0)
                    if self.flags["gps_back"] and live:
                        del self.flags["gps_back"]
                        back_left = 1  # this epoch goes out 30 s in the past
                        self.note("GPS time backwards (-30 s)")
                    epoch_time = t_field
                    last_epoch = []
                if back_left:
                    payload = _nmea_with_time(payload, -30.0)
                last_epoch.append(payload)
            if port.busy or not port.dev.plugged or not port.live:
                port.skipped_frames += 1
                continue
            line = glue.pop(f.stream, b"") + payload
            r = rng.random()
            if r < 0.02:
                kind = rng.choice(("flip", "truncate", "glue"))
                self.faults[f"corrupted line ({kind})"].injected += 1
                if kind == "flip":
                    b = bytearray(line)
                    b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                    line = bytes(b)
                elif kind == "truncate":
                    line = line[: rng.randrange(1, len(line))]
                else:
                    glue[f.stream] = line
                    continue
            port.send(line + b"\r\n")
            if f.stream == "odo" and rng.random() < 0.01:
                port.send(line + b"\r\n")
                self.faults["duplicated odometry line"].injected += 1

    async def send_ctl(self, payload: bytes) -> None:
        with contextlib.suppress(Exception):
            c = await ControlClient.connect(self.bench.socket_path, timeout=5)
            try:
                await c.request(json.loads(payload), timeout=15)
            finally:
                await c.close()

    # -- faults ----------------------------------------------------------------------------

    async def unplug(self, ports: list[Port], label: str, gap: float) -> None:
        for p in ports:
            p.busy = True
        await self.checkpoint(ports, f"before {label}")
        for p in ports:
            p.live = False
            p.dev.unplug()
        await self.wait_status(
            lambda s: all(self.state(s, p.name) != "open" for p in ports), 10, f"{label} down"
        )
        await asyncio.sleep(gap)
        t_plug = time.monotonic()
        for p in ports:
            p.dev.replug()
        # GPS (auto baud) is opened, then probed: go live once the daemon has it open (its
        # open flushed anything earlier), so the probe sees exactly what we write.
        await self.wait_status(
            lambda s: all(self.state(s, p.name) in ("open", "probing") for p in ports),
            20,
            f"{label} reopen",
        )
        for p in ports:
            p.live = True
            p.busy = False
        t_open = await self.wait_status(
            lambda s: all(self.state(s, p.name) == "open" for p in ports), 20, f"{label} open"
        )
        t_used = max([await self.next_used(p.name) for p in ports])
        self.note(label, max(t_open, t_used) - t_plug, f"gap {gap:.1f} s")

    async def burst(self, p: Port, kind: str, size: int) -> None:
        p.busy = True
        data = b"\x00" * size if kind == "NUL" else self.rng.randbytes(size)
        if kind == "overlong":
            data = b"A" * size
        await p.send_all(data)
        await p.send_all(b"\n")
        t_end = time.monotonic()
        p.busy = False
        t = await self.next_used(p.name)
        label = {"NUL": "NUL burst", "random": "random-byte burst", "overlong": "1 MB line"}[kind]
        self.note(f"{label} ({p.name})", t - t_end, f"{size // 1024} KiB each")

    async def wrong_baud_fault(self, seconds: float) -> None:
        p = self.gps
        p.busy = True
        await self.checkpoint([p], "before wrong baud")
        p.live = False
        p.dev.unplug()  # the receiver resets and comes back at another rate
        await self.wait_status(lambda s: self.state(s, "gps") != "open", 10, "gps down")
        p.dev.replug()
        await self.wait_status(lambda s: self.state(s, "gps") == "probing", 20, "gps probing")
        garbage = self.garbage()
        t_end = time.monotonic() + seconds
        sent = 0
        while time.monotonic() < t_end:
            sent += p.send(garbage[sent % len(garbage) :][:512] or garbage[:512])
            await asyncio.sleep(0.01)
        # Silence longer than a probe window: the next window starts with nothing seen.
        await asyncio.sleep(PROBE_WINDOW_S + 0.3)
        t_back = time.monotonic()
        p.live = True
        p.busy = False
        t_open = await self.wait_status(
            lambda s: self.state(s, "gps") == "open", 30, "gps re-probed"
        )
        t_used = await self.next_used("gps")
        self.note(
            "GPS at the wrong baud (auto re-probe)",
            max(t_open, t_used) - t_back,
            f"{sent} garbage bytes",
        )

    def garbage(self) -> bytes:
        """What the daemon reads at its rate from the receiver talking at another."""
        if not hasattr(self, "_garbage"):
            sample = b"".join(f.payload + b"\r\n" for f in self.frames if f.stream == "gps")
            sample = sample[:4000] * 4
            self._garbage = wrong_baud(sample, 9600, 115200) + wrong_baud(sample, 115200, 9600)
        return self._garbage

    async def wrong_baud_open(self) -> None:
        """The receiver changes rate while the port stays open (a fixed UART): the daemon
        frames garbage until it notices (no valid NMEA for a while) and probes again."""
        p = self.gps
        p.busy = True
        await self.checkpoint([p], "before wrong baud (open)")
        p.live = False
        garbage = self.garbage()
        t0 = time.monotonic()
        sent = 0
        next_poll = t0
        st: dict[str, Any] | None = None
        while time.monotonic() < t0 + 40:
            sent += p.send(garbage[sent % len(garbage) :][:512] or garbage[:512])
            await asyncio.sleep(0.01)
            if time.monotonic() >= next_poll:
                next_poll += 0.2
                st = await self.status()
                if self.state(st, "gps") == "probing":
                    break
        if st is None or self.state(st, "gps") != "probing":
            self.problems.append("GPS never re-probed while open on garbage")
            p.live = True
            p.busy = False
            return
        detected = time.monotonic() - t0
        # Final now: while probing nothing is framed. The garbage framed before is "in".
        got = st["ports"]["gps"]["framing"]
        mirrored = dict(p.mirror.tally + p.excluded)
        for k in set(got) | set(mirrored):
            p.excluded[k] += got.get(k, 0) - mirrored.get(k, 0)
        await asyncio.sleep(1.0)  # more garbage would be eaten by the probe: not "in"
        await asyncio.sleep(PROBE_WINDOW_S + 0.3)
        t_back = time.monotonic()
        p.live = True
        p.busy = False
        t_open = await self.wait_status(lambda s: self.state(s, "gps") == "open", 30, "gps")
        t_used = await self.next_used("gps")
        self.note(
            "GPS at the wrong baud while open (re-probe)",
            max(t_open, t_used) - t_back,
            f"noticed after {detected:.1f} s",
        )

    async def sigstop(self) -> None:
        pid = self.daemon.proc.pid
        hold = WATCHDOG_S * 2.5
        t_stop = time.monotonic()
        os.kill(pid, signal.SIGSTOP)
        self.stopped = True
        await asyncio.sleep(hold)
        os.kill(pid, signal.SIGCONT)
        self.stopped = False
        t_cont = time.monotonic()
        deadline = t_cont + 10
        while not any(t > t_cont and f == "WATCHDOG=1" for t, f in self.notify_list()):
            if time.monotonic() > deadline:
                self.problems.append("no WATCHDOG=1 after SIGCONT")
                break
            await asyncio.sleep(0.01)
        pings = [t for t, f in self.notify_list() if f == "WATCHDOG=1"]
        gap = max((b - a for a, b in itertools.pairwise(pings) if a >= t_stop - 1), default=0.0)
        first = min((t for t in pings if t > t_cont), default=t_cont)
        self.note(
            "SIGSTOP past the watchdog, SIGCONT",
            first - t_cont,
            f"ping gap {gap:.1f} s > watchdog {WATCHDOG_S:.1f} s",
        )
        await self.status()

    def notify_list(self) -> list[tuple[float, str]]:
        return self.daemon.messages

    async def odo_restart(self) -> None:
        self.flags["odo_restart"] = 1
        await asyncio.sleep(3.2)
        deadline = time.monotonic() + 10
        while "odo_resumed_at" not in self.flags and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        resumed = self.flags.pop("odo_resumed_at", 0) / 1e6
        deadline = time.monotonic() + 10
        while not any(t > resumed for t in self.poses[-50:]) and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        first = min((t for t in self.poses[-200:] if t > resumed), default=None)
        if first is None:
            self.problems.append("no pose after the motor controller restart")
        else:
            self.faults["motor controller restart + 3 s pause"].recovery.append(first - resumed)

    async def disk_full(self) -> None:
        """Fill the recording filesystem, then free it: warn, keep running, resume."""
        if self.tmpfs is None:
            # Filling a real filesystem is not something to do to a machine: skipped.
            self.faults["recording dir full, then space back"].notes.append(
                "SKIPPED: needs root to mount a tmpfs"
            )
            self.disk_ok = True
            return
        ctl = await ControlClient.connect(self.bench.socket_path)
        try:
            filler = self.record_dir / "filler"  # not msd700d-*.log: the size cap keeps it
            with contextlib.suppress(OSError), open(filler, "wb", buffering=0) as f:
                while True:
                    f.write(b"\0" * 4096)  # until ENOSPC
            t_full = time.monotonic()
            stopped = await self._wait_rec(ctl, lambda r: not r["active"], 30)
            t_warned = time.monotonic()
            await asyncio.sleep(2.0)
            filler.unlink()
            t_free = time.monotonic()
            await self._wait_rec(ctl, lambda r: r["active"], 60)
            self.note(
                "recording dir full, then space back",
                time.monotonic() - t_free,
                f"stopped {t_warned - t_full:.1f} s after full; {stopped['error']}",
            )
            self.disk_ok = True
        except TimeoutError as e:
            self.problems.append(f"disk full: {e}")
        finally:
            await ctl.close()

    async def _wait_rec(self, ctl: ControlClient, pred: Any, timeout: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            with contextlib.suppress(TimeoutError):
                st = await ctl.request({"cmd": "status"}, timeout=10)
                rec = st["recording"]
                if rec is not None and pred(rec):
                    return rec
            if time.monotonic() > deadline:
                raise TimeoutError("recording state did not change")
            await asyncio.sleep(0.1)

    # -- the schedule -------------------------------------------------------------------------

    def schedule(self) -> list[tuple[str, Any]]:
        rng = self.rng
        reps = 1 if self.short else 10
        burst_n = 2 if self.short else 20
        burst_size = 64 * 1024 if self.short else 512 * 1024  # 10 MB per port in full
        ev: list[tuple[str, Any]] = []
        for _ in range(reps):
            ev.append(("unplug", ("gps",)))
            ev.append(("unplug", ("odo",)))
            ev.append(("unplug", ("gps", "odo")))
        for name in ("gps", "odo"):
            ev += [("burst", (name, "random", burst_size))] * burst_n
            ev += [("burst", (name, "NUL", burst_size // 4))] * max(1, burst_n // 4)
            ev += [("burst", (name, "overlong", 1 << 20))] * (1 if self.short else 3)
        ev += [("wrong_baud", 3.0 if self.short else 8.0)] * (1 if self.short else 3)
        ev += [("wrong_baud_open", None)] * (1 if self.short else 2)
        ev += [("flag", "gps_back"), ("flag", "gps_repeat")] * (1 if self.short else 3)
        ev += [("odo_restart", None)] * (1 if self.short else 3)
        ev += [("sigstop", None)] * (1 if self.short else 3)
        rng.shuffle(ev)
        return ev

    async def run_event(self, kind: str, arg: Any) -> None:
        if kind == "unplug":
            ports = [self.gps if n == "gps" else self.odo for n in arg]
            label = "unplug/replug " + ("both" if len(ports) == 2 else ports[0].name)
            await self.unplug(ports, label, self.rng.uniform(0.2, 1.5 if self.short else 5.0))
        elif kind == "burst":
            name, what, size = arg
            await self.burst(self.gps if name == "gps" else self.odo, what, size)
        elif kind == "wrong_baud":
            await self.wrong_baud_fault(arg)
        elif kind == "flag":
            self.flags[arg] = 1
            await asyncio.sleep(2.5)
        elif kind == "wrong_baud_open":
            await self.wrong_baud_open()
        elif kind == "odo_restart":
            await self.odo_restart()
        elif kind == "sigstop":
            await self.sigstop()

    # -- main -------------------------------------------------------------------------------

    async def run(self) -> int:
        _clean_stale_mounts()
        tmp = Path(tempfile.mkdtemp(prefix="msd700d-faults-"))
        (tmp / "pid").write_text(str(os.getpid()))
        self.record_dir = tmp / "rec" / "logs"
        self.record_dir.parent.mkdir()
        self.disk_ok = False
        if os.geteuid() == 0 and shutil.which("mount"):
            r = subprocess.run(
                ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(self.record_dir.parent)],
                capture_output=True,
            )
            if r.returncode == 0:
                self.tmpfs = self.record_dir.parent
        try:
            return await self._run(tmp)
        finally:
            # Whatever happened, leave no mount and no work directory behind.
            if self.tmpfs is not None:
                subprocess.run(["umount", str(self.tmpfs)], capture_output=True)
                self.tmpfs = None
            if not self.args.keep:
                shutil.rmtree(tmp, ignore_errors=True)

    async def _run(self, tmp: Path) -> int:
        t_start = time.monotonic()
        duration = 60.0 if self.short else 300.0
        run = simulate(presets.nominal(seed=self.args.seed, duration_s=duration))
        self.frames = run.frames
        record = {
            "dir": str(self.record_dir),
            "max_bytes": 256 * 1024,
            "max_total_bytes": 1024 * 1024,
        }
        self.bench = Bench(
            tmp / "bench",
            {
                "datum": run.datum_section(),
                "gps": {"baud": "auto"},
                "record": record,
            },
        )
        config_mod.load(self.bench.config_path)  # the config is valid
        self.gps = Port("gps", self.bench.gps)
        self.odo = Port("odo", self.bench.odo)
        self.daemon = DaemonProcess(self.bench.config_path, watchdog_s=WATCHDOG_S)
        crashes = 0
        tasks: list[asyncio.Task[Any]] = []
        killed_rc = None
        try:
            await self.daemon.wait_notify("READY=1", timeout=15)
            self.ctl = await ControlClient.connect(self.bench.socket_path)
            # GPS is probed: it needs NMEA to open. Start writing once both are opened.
            self.gps.live = self.odo.live = False
            await self.wait_status(
                lambda s: (
                    self.state(s, "gps") in ("probing", "open") and self.state(s, "odo") == "open"
                ),
                20,
                "start",
            )
            self.gps.live = self.odo.live = True
            tasks = [
                asyncio.create_task(self.watch_notify()),
                asyncio.create_task(self.receive_poses()),
                asyncio.create_task(self.play(run.frames)),
            ]
            await self.wait_status(lambda s: self.state(s, "gps") == "open", 20, "gps open")
            disk = asyncio.create_task(self.disk_full())
            for kind, arg in self.schedule():
                if self.daemon.proc.poll() is not None:
                    break
                for t in tasks:
                    if t.done() and not t.cancelled() and t.exception() is not None:
                        raise RuntimeError(f"runner task {t} failed") from t.exception()
                await self.run_event(kind, arg)
                await asyncio.sleep(self.rng.uniform(0.1, 0.5 if self.short else 2.0))
            await disk
            # The last checkpoint: everything written has been counted.
            self.gps.busy = self.odo.busy = True
            await self.checkpoint([self.gps, self.odo], "end")
            final = await self.status()
            self.check_decoded(final)
            self.final = final
            self.final_expected = {p.name: p.expected() for p in (self.gps, self.odo)}
            # SIGKILL in the middle of recording: the drive goes on, then the kill.
            self.gps.busy = self.odo.busy = False
            await asyncio.sleep(1.0)
            if self.daemon.proc.poll() is not None:
                crashes += 1
                self.problems.append(f"daemon died: rc {self.daemon.proc.returncode}")
            self.t_kill = time.monotonic()
            os.kill(self.daemon.proc.pid, signal.SIGKILL)
            killed_rc = self.daemon.proc.wait(10)
            self.faults["SIGKILL while recording"].injected += 1
        except Exception as e:  # any failure of the run is reported, with where it was
            where = traceback.format_exception(e)[-3:]
            self.problems.append(f"run aborted: {type(e).__name__}: {e}; {''.join(where)}")
            if self.daemon.proc.poll() is not None:
                crashes += 1
        finally:
            self.stop_play = True
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            self.daemon.close()
            log_text = self.daemon.log_path.read_text(errors="replace")
        if killed_rc is not None and killed_rc != -signal.SIGKILL:
            crashes += 1
        for bad in ("Traceback", '"task failed"', '"error handling message"'):
            if bad in log_text:
                crashes += 1
                self.problems.append(f"daemon log has {bad}")
        if self.tmpfs is not None:
            # The disk-full fault must have been said out loud, and its end too.
            for said in ('"recording stopped; the filter keeps running"', '"recording resumed"'):
                if said not in log_text:
                    self.problems.append(f"daemon log lacks {said}")
        replay_ok, replay_note = self.replay_logs()
        self.bench.close()
        self.report(crashes, replay_ok, replay_note, time.monotonic() - t_start)
        if self.args.keep:
            print(f"kept {tmp}")
        ok = (
            crashes == 0
            and replay_ok
            and not self.problems
            and self.disk_ok
            and self.unaccounted == 0
            and getattr(self, "final", None) is not None
        )
        return 0 if ok else 1

    def replay_logs(self) -> tuple[bool, str]:
        cfg = config_mod.load(self.bench.config_path)
        files = sorted(self.record_dir.glob("msd700d-*.log"))
        if not files:
            return False, "no raw log survived"
        frames = torn = 0
        last_t = 0.0
        for p in files:
            res = replay_file(str(p), cfg)
            st: LogStats = res.log
            frames += res.frames
            torn += st.torn
            if st.bad or st.torn > 1:
                return False, f"{p.name}: bad lines {dict(st.bad)}, torn {st.torn}"
            for f in read_log(p):
                last_t = max(last_t, f.t)
        note = f"{len(files)} files, {frames} frames, torn last lines {torn}"
        t_kill = getattr(self, "t_kill", None)
        if t_kill is not None:
            # Same clock as the daemon's stamps: how much recording the SIGKILL cost.
            lost = t_kill - last_t
            note += f"; last frame logged {lost * 1e3:.0f} ms before SIGKILL"
            if lost > 1.0:
                self.problems.append(f"SIGKILL lost {lost:.1f} s of recording (> 1 s flush)")
        return True, note

    def report(self, crashes: int, replay_ok: bool, replay_note: str, wall: float) -> None:
        out = sys.stdout
        out.write(
            f"\nfault injection ({'short' if self.short else 'full'}, seed "
            f"{self.args.seed}, {wall:.0f} s wall, recording on "
            f"{'a 2 MB tmpfs' if self.tmpfs else 'a plain directory (not root)'})\n\n"
        )
        rows = [("fault", "injected", "recovery max (s)", "notes")]
        for name in sorted(self.faults):
            f = self.faults[name]
            rec = f"{max(f.recovery):.2f}" if f.recovery else "-"
            note = "; ".join(sorted(set(f.notes)))[:60]
            rows.append((name, str(f.injected), rec, note))
        self._table(rows)
        final = getattr(self, "final", None)
        out.write("\nframes per port (in = framed by the mirror from bytes written while open)\n")
        rows = [
            (
                "port",
                "in",
                "overlong in",
                "framed",
                "used",
                "ignored",
                "rejected",
                "counted",
                "unaccounted",
            )
        ]
        for p in (self.gps, self.odo):
            if final is None:
                continue
            exp = self.final_expected[p.name]
            fp = final["ports"][p.name]
            d = fp["decoded"]
            ign, rej = sum(d["ignored"].values()), sum(d["rejected"].values())
            counted = d["used"] + ign + rej
            framing = fp["framing"]
            unacc = (
                abs(exp.get("used", 0) - fp["frames"])
                + abs(counted - fp["frames"])
                + sum(abs(exp.get(k, 0) - framing.get(k, 0)) for k in set(exp) | set(framing))
            )
            rows.append(
                (
                    p.name,
                    str(exp.get("used", 0)),
                    str(exp.get("rejected:overlong", 0)),
                    str(fp["frames"]),
                    str(d["used"]),
                    str(ign),
                    str(rej),
                    str(counted),
                    str(unacc),
                )
            )
        self._table(rows)
        if final is not None:
            for p in (self.gps, self.odo):
                d = final["ports"][p.name]["decoded"]
                out.write(
                    f"  {p.name} rejected by reason: {d['rejected']}; ignored: {d['ignored']}\n"
                )
                if p.excluded:
                    out.write(
                        f"  {p.name} in includes {dict(+p.excluded)} framed from wrong-baud "
                        "garbage before the re-probe (the daemon's count)\n"
                    )
                out.write(
                    f"  {p.name} not in: {p.written_not_in} bytes written while "
                    f"unplugged/reopening, {p.skipped_frames} drive frames skipped\n"
                )
        if final is not None:
            c = final["estimator"].get("counters", {})
            out.write(f"  estimator counters: {json.dumps(c, sort_keys=True)[:400]}\n")
        out.write(
            f"\ncheckpoints passed: {self.checkpoints}; crashes: {crashes}; "
            f"surviving raw logs replay: {'yes' if replay_ok else 'NO'} ({replay_note})\n"
        )
        for prob in self.problems:
            out.write(f"PROBLEM: {prob}\n")
        if self.args.json:
            Path(self.args.json).write_text(
                json.dumps(
                    {
                        "faults": {
                            k: {
                                "injected": v.injected,
                                "recovery_max_s": max(v.recovery, default=None),
                                "recovery_s": [round(x, 3) for x in v.recovery],
                                "notes": v.notes,
                            }
                            for k, v in self.faults.items()
                        },
                        "crashes": crashes,
                        "replay_ok": replay_ok,
                        "problems": self.problems,
                        "checkpoints": self.checkpoints,
                        "final_ports": final["ports"] if final else None,
                        "expected": getattr(self, "final_expected", None),
                        "unaccounted": self.unaccounted,
                    },
                    indent=1,
                )
            )

    @staticmethod
    def _table(rows: list[tuple[str, ...]]) -> None:
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        for j, r in enumerate(rows):
            sys.stdout.write(
                "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |\n"
            )
            if j == 0:
                sys.stdout.write("|" + "|".join("-" * (w + 2) for w in widths) + "|\n")


def _clean_stale_mounts() -> None:
    """Unmount recording tmpfs left by a runner that was killed (its pid is gone)."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/mounts").read_text().splitlines():
            point = line.split()[1]
            work = Path(point).parent
            if not (work.name.startswith("msd700d-faults-") and Path(point).name == "rec"):
                continue
            try:
                pid = int((work / "pid").read_text())
                os.kill(pid, 0)
                continue  # still running
            except (OSError, ValueError):
                pass
            if subprocess.run(["umount", point], capture_output=True).returncode == 0:
                shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", action="store_true", help="CI form: each fault once (~1 min)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", help="also write the results as JSON to this file")
    ap.add_argument(
        "--keep",
        action="store_true",
        help="keep the work directory (the recording tmpfs is unmounted)",
    )
    args = ap.parse_args(argv)
    return asyncio.run(Runner(args).run())


if __name__ == "__main__":
    raise SystemExit(main())

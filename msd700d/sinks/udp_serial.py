"""Poses out: pose JSON datagrams and fused NMEA, over UDP and a serial port.

Nothing here may block the EKF loop: UDP sockets are non-blocking and a datagram that
cannot be sent now is dropped and counted; the serial NMEA port is fed through a small
bounded queue drained by its own task.
"""

from __future__ import annotations

import asyncio
import math
import socket
from collections import Counter
from datetime import UTC, datetime

from ..config import Config
from ..fusion.height import FixHeight
from ..messages import GpsFix, Pose
from ..protocol.nmea_fused import fused_sentences, fused_time
from ..protocol.pose_json import encode_pose


def _now() -> datetime:
    return datetime.now(UTC)


def resolve(dests: list[str]) -> list[tuple[int, tuple[str, int]]]:
    """ "host:port" strings → (family, sockaddr), resolved once at start."""
    out = []
    for d in dests:
        host, _, port = d.rpartition(":")
        host = host.strip("[]")
        info = socket.getaddrinfo(host, int(port), type=socket.SOCK_DGRAM)
        family, _, _, _, addr = info[0]
        out.append((int(family), (str(addr[0]), int(addr[1]))))
    return out


def nmea_clock(t: float, last_fix: GpsFix | None) -> tuple[float, tuple[int, int, int]]:
    """UTC seconds of day and date for a sentence about time ``t``: the receiver's clock
    advanced by its last fix's age (consistent with its epochs), with its date carried
    over midnight (the system's day where it sent none); else the system's clock."""
    now = _now()
    if last_fix is not None and last_fix.utc is not None:
        return fused_time(last_fix.utc, last_fix.date, t - last_fix.t, now)
    return (
        now.hour * 3600 + now.minute * 60 + now.second + now.microsecond / 1e6,
        (now.year, now.month, now.day),
    )


class UdpSender:
    """Sends each datagram to every destination; never blocks, counts what it drops."""

    def __init__(self, dests: list[str]) -> None:
        self.dests = resolve(dests)
        self.counts: Counter[str] = Counter()
        self._socks: dict[int, socket.socket] = {}
        for family, _ in self.dests:
            if family not in self._socks:
                s = socket.socket(family, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                s.setblocking(False)
                # Send-only: nobody reads this socket, so give stray datagrams (any host
                # may answer an ephemeral port) the smallest buffer the kernel allows.
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1)
                self._socks[family] = s
        # Each destination's bound sendto, looked up once: send runs at every pose.
        self._sends = [(self._socks[family].sendto, addr) for family, addr in self.dests]

    def send(self, data: bytes) -> None:
        for sendto, addr in self._sends:
            try:
                sendto(data, addr)
                self.counts["sent"] += 1
            except BlockingIOError:
                self.counts["dropped:busy"] += 1
            except OSError:
                # ECONNREFUSED from an earlier datagram to a closed port, no route …
                self.counts["dropped:error"] += 1

    def close(self) -> None:
        for s in self._socks.values():
            s.close()
        self._socks.clear()
        self._sends.clear()


class PoseOutput:
    """Decimates and fans out poses: JSON to ``output.udp``, NMEA to ``nmea_udp``/serial."""

    def __init__(self, cfg: Config, serial_queue: asyncio.Queue[bytes] | None = None) -> None:
        o = cfg.output
        self.json = UdpSender(o.udp) if o.udp else None
        self.nmea = UdpSender(o.nmea_udp) if o.nmea_udp else None
        self.serial_queue = serial_queue
        self._json_period = 1.0 / o.rate_hz if o.rate_hz > 0 else 0.0
        self._nmea_period = 1.0 / o.nmea_rate_hz
        self._fix_timeout = cfg.gps.timeout_s
        self._next_json = -math.inf
        self._next_nmea = -math.inf
        #: Whether fused NMEA goes anywhere (an attribute: it is read at every pose).
        self.wants_nmea = self.nmea is not None or serial_queue is not None
        self.height = FixHeight(cfg)
        self.counts: Counter[str] = Counter()

    def publish(self, pose: Pose, last_fix: GpsFix | None, speed: float = 0.0) -> None:
        """``speed``: the odometry's forward speed (m/s, negative reversing) for RMC."""
        if self.json is not None and pose.t >= self._next_json:
            self._next_json = pose.t + self._json_period if self._json_period else -math.inf
            self.json.send(encode_pose(pose))
        if self.wants_nmea and pose.t >= self._next_nmea:
            self._next_nmea = pose.t + self._nmea_period
            self._send_nmea(pose, last_fix, speed)

    def _send_nmea(self, pose: Pose, last_fix: GpsFix | None, v: float) -> None:
        # Speed and course over ground from the odometry: differencing fused positions
        # would spike at every GPS correction. Once calibrated the course is the fused
        # heading (reversed when reversing), also at a standstill and spinning in place:
        # the heading is known, and a consumer should not see the track come and go.
        speed = abs(v)
        course = None
        if pose.calibrated:
            course = pose.heading if v > -0.05 else (pose.heading + 180.0) % 360.0
        height = self.height.at(pose.t, last_fix)
        try:
            utc, date = nmea_clock(pose.t, last_fix)
            sentences = fused_sentences(
                pose, utc, date, speed, course, last_fix, self._fix_timeout, height=height
            )
        except ValueError:
            self.counts["nmea:unencodable"] += 1
            return
        data = b"".join(s + b"\r\n" for s in sentences)
        if self.nmea is not None:
            self.nmea.send(data)
        if self.serial_queue is not None:
            try:
                self.serial_queue.put_nowait(data)
            except asyncio.QueueFull:
                self.counts["nmea_serial:dropped"] += 1

    def stats(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {}
        if self.json is not None:
            out["udp"] = dict(self.json.counts)
        if self.nmea is not None:
            out["nmea_udp"] = dict(self.nmea.counts)
        if self.height.filter.rejected:
            self.counts["height:rejected"] = self.height.filter.rejected
        if self.counts:
            out["other"] = dict(self.counts)
        return out

    def close(self) -> None:
        for s in (self.json, self.nmea):
            if s is not None:
                s.close()

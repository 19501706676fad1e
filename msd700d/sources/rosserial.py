"""The odometry port as a rosserial link: the daemon hosts the MSD700 firmware.

    SerialPort ─chunks─▶ RosserialHost (split, time replies, topic requests) ─units─▶
        record (odo stream) ─▶ RosserialDecoder ─WheelSpeeds─▶ EKF queue
                         └─replies─▶ write queue ─▶ SerialPort.write (never recorded)

Like :class:`~msd700d.sources.port.PortSource`, everything between two reads happens
synchronously, so units are recorded in the order their messages reach the EKF task and
the raw log replays to the same poses. What the host sends is not input and is not
logged. The host's timers (re-requesting topics) run from a small tick task.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import Counter
from collections.abc import Callable
from typing import Any

from ..messages import Frame
from ..protocol.rosserial import RosserialDecoder
from ..protocol.rosserial_host import HostOutput, RosserialHost
from ..service import logs
from ..transport.clock import stamp
from .base import MessageSink, source_status

__all__ = ["RosserialSource"]

_SEND_QUEUE = 64
_HINT_AFTER_S = 5.0  # open this long without one good frame: say what is likely wrong


class RosserialSource:
    """The ``odo`` input when ``[odometry] protocol = "rosserial"``.

    ``port`` is a :class:`~msd700d.transport.serial.SerialPort` (feed(), write());
    ``wall`` returns UNIX time for the time replies (the daemon passes ``time.time``).
    """

    stream = "odo"

    def __init__(
        self,
        port: Any,
        decoder: RosserialDecoder,
        record: Callable[[Frame], Any],
        queue: MessageSink,
        *,
        wall: Callable[[], float],
        host: RosserialHost | None = None,
        tick_s: float = 0.1,
    ) -> None:
        self.port = port
        self.decoder = decoder
        self.decode = decoder.decode
        self.record = record
        self.queue = queue
        self.wall = wall
        self.host = host or RosserialHost(topic=decoder.topic)
        self.tick_s = tick_s
        self.counts: Counter[str] = Counter()
        self.last_frame_t: float | None = None  # last HardwareState sample
        self.state = "starting"
        self.log = logs.get("msd700d.rosserial")
        self._send: asyncio.Queue[bytes] = asyncio.Queue(maxsize=_SEND_QUEUE)
        self._host_state = self.host.state
        self._opened: tuple[float, int, int] | None = None  # (t, bytes, good frames) at open

    # -- events from the port -------------------------------------------------------------

    def on_state(self, old: str, new: str) -> None:
        """Port state changes (called by the daemon's SerialPort callback)."""
        self.state = new
        t = stamp()
        if new == "open":
            self._opened = (t, self.counts["bytes"], self.host.splitter.tally["used"])
            self._handle(t, self.host.on_open(t))
        elif old == "open":
            self._opened = None
            self._handle(t, self.host.on_close(t))

    async def run(self) -> None:
        tasks = [
            asyncio.create_task(self._write_loop(), name="rosserial-write"),
            asyncio.create_task(self._tick_loop(), name="rosserial-tick"),
        ]
        on_bytes = self.host.on_bytes
        wall = self.wall
        counts = self.counts
        handle = self._handle

        def on_chunk(chunk: bytes) -> None:
            # In the port's read callback (no task wake-up per chunk), as PortSource.
            t = stamp()
            counts["bytes"] += len(chunk)
            handle(t, on_bytes(t, chunk, wall()))

        try:
            await self.port.feed(on_chunk)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    # -- internals ------------------------------------------------------------------------

    def _handle(self, t: float, out: HostOutput) -> None:
        record = self.record
        decode = self.decode
        put = self.queue.put_nowait
        counts = self.counts
        for unit in out.units:
            record(Frame(t, "odo", unit))
            counts["frames"] += 1
            msgs = decode(t, unit)
            if msgs:
                self.last_frame_t = t
            for msg in msgs:
                try:
                    put(msg)
                except asyncio.QueueFull:
                    counts["dropped:queue_full"] += 1
        for data in out.send:
            try:
                self._send.put_nowait(data)
            except asyncio.QueueFull:
                counts["dropped:send_queue_full"] += 1
        self._log_changes()

    def _log_changes(self) -> None:
        dec = self.decoder
        if dec.notes or dec.problems:
            for note in dec.notes:
                self.log.info("rosserial", note=note)
            for problem in dec.problems:
                self.log.warning("rosserial", problem=problem)
            dec.notes.clear()
            dec.problems.clear()
        state = self.host.state
        if state != self._host_state:
            # Lost sync on an open port is news; a close is the port's own log line.
            level = "warning" if self._host_state == "synced" and state != "closed" else "info"
            getattr(self.log, level)(
                "rosserial link",
                state=state,
                previous=self._host_state,
                hardware_state_id=self.host.hardware_id,
            )
            self._host_state = state

    async def _tick_loop(self) -> None:
        while True:
            await asyncio.sleep(self.tick_s)
            t = stamp()
            self._handle(t, self.host.tick(t))
            self._hint(t)

    def _hint(self, t: float) -> None:
        """Once per open: no good frame after a while → the likely cause, in the log."""
        opened = self._opened
        if opened is None or t - opened[0] < _HINT_AFTER_S:
            return
        self._opened = None
        if self.host.splitter.tally["used"] > opened[2]:
            return
        baud = getattr(self.port, "baud", None)
        if self.counts["bytes"] > opened[1]:
            self.log.warning(
                "bytes arrive but no valid rosserial frame: wrong baud rate? "
                "(the Arduino Mega firmware uses 57600; set [odometry] baud)",
                baud=baud,
            )
        else:
            self.log.warning(
                "no bytes from the motor controller since the port opened: powered, the "
                "right device, firmware running?",
                baud=baud,
            )

    async def _write_loop(self) -> None:
        while True:
            data = await self._send.get()
            if await self.port.write(data):
                self.counts["sent_frames"] += 1
            else:
                self.counts["dropped:send"] += 1

    def status(self, now: float) -> dict[str, Any]:
        dec = self.decoder
        state = dec.last_state
        info = self.host.status(now)
        info["layout"] = None if dec.layout is None else dec.layout.name
        info["sent_frames"] = self.counts["sent_frames"]
        if state is not None and math.isfinite(state.heading_deg):  # v0 has no compass
            info["compass_heading_deg"] = round(state.heading_deg, 2)
        with contextlib.suppress(AttributeError):
            info["writes_dropped"] = self.port.counters.writes_dropped
        return source_status(self, now, self.host.splitter.tally, rosserial=info)

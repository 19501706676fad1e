"""Input ports: read → stamp (the one clock read) → frame → record → decode → queue.

All of it happens synchronously between two reads (inside the serial port's read
callback), so the order frames are recorded in is the order their messages reach the
EKF task: the raw log replays to the same poses.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

from ..messages import Frame, Message, Stream
from ..protocol.framing import LineFramer
from ..transport.clock import stamp
from .base import MessageSink, source_status


class PortSource:
    """One serial input (gps or odo) feeding the EKF queue (or what stands in front of it
    with the same ``put_nowait``: the daemon's inbox)."""

    def __init__(
        self,
        stream: Stream,
        port: Any,
        decode: Callable[[float, bytes], Sequence[Message]],
        record: Callable[[Frame], Any],
        queue: MessageSink,
        max_line: int = 4096,
    ) -> None:
        self.stream = stream
        self.port = port
        self.decode = decode
        self.record = record
        self.queue = queue
        self.framer = LineFramer(max_line=max_line)
        self.counts: Counter[str] = Counter()
        self.last_frame_t: float | None = None
        self.state = "starting"

    def on_state(self, old: str, new: str) -> None:
        self.state = new
        if new != "open":
            # The link went away mid-line: that half line could only glue onto the first
            # line after the reconnect and fail its checksum. Drop it (counted as torn).
            self.framer.discard()

    async def run(self) -> None:
        # Each chunk is handled inside the port's read callback: no task wakes per line.
        await self.port.feed(self.on_chunk)

    def on_chunk(self, chunk: bytes) -> None:
        """One chunk: stamped on arrival, framed, each line recorded, then decoded and
        queued — all before the next read, so the log's order is the estimator's."""
        t = stamp()
        counts = self.counts
        counts["bytes"] += len(chunk)
        lines = self.framer.feed(chunk)
        if not lines:
            return
        stream = self.stream
        record = self.record
        decode = self.decode
        put = self.queue.put_nowait
        counts["frames"] += len(lines)
        self.last_frame_t = t
        for line in lines:
            record(Frame(t, stream, line))
            for msg in decode(t, line):
                try:
                    put(msg)
                except asyncio.QueueFull:
                    # The EKF loop is far behind (it never should be): count the loss.
                    counts["dropped:queue_full"] += 1

    def status(self, now: float) -> dict[str, Any]:
        return source_status(self, now, self.framer.tally)

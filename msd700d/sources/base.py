"""What every input port is to the daemon: a :class:`Source`, and its one status shape.

Both kinds — a line-based serial port (:class:`~msd700d.sources.port.PortSource`) and
the rosserial link (:class:`~msd700d.sources.rosserial.RosserialSource`) — read,
stamp, frame, record and decode in one synchronous step per chunk, and report the same
fields; a link-specific part goes under a key of its own (``rosserial``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any, Protocol


class MessageSink(Protocol):
    """Where a source puts its messages: the EKF queue, or the daemon's inbox in front of
    it. Raises ``asyncio.QueueFull`` when full (the source counts the loss)."""

    def put_nowait(self, item: Any) -> None: ...


class Source(Protocol):
    """An input port feeding the EKF queue."""

    port: Any
    state: str
    counts: Counter[str]
    last_frame_t: float | None

    def on_state(self, old: str, new: str) -> None: ...

    async def run(self) -> None: ...

    def status(self, now: float) -> dict[str, Any]: ...


def source_status(
    src: Source, now: float, framing: Mapping[str, int], **extra: Any
) -> dict[str, Any]:
    """The status every source reports: port state, age of the last frame (s), bytes and
    frames read, the framer's tally, what was dropped; then ``extra``."""
    age = None if src.last_frame_t is None else round(now - src.last_frame_t, 3)
    counts = src.counts
    return {
        "state": src.state,
        "last_frame_age_s": age,
        "bytes": counts["bytes"],
        "frames": counts["frames"],
        "framing": dict(framing),
        "dropped": {k: v for k, v in counts.items() if k.startswith("dropped")},
        **extra,
    }

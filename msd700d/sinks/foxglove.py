"""The live view: the daemon serves its channels over the Foxglove WebSocket protocol.

The Foxglove app and Lichtblick connect to ``ws://HOST:PORT`` (``[output] foxglove``)
and see the channels of ``messages.py``. The server is the official Foxglove SDK (its
Rust core runs its own threads). The EKF loop only appends to a bounded queue
(``feed``); a task drains it into the SDK when the loop is idle, serialising only for
channels somebody subscribed to. When the queue is full the oldest messages go and
are counted (``dropped``); past that, the SDK keeps ``BACKLOG`` messages per client
and drops a stalled client's oldest (it exposes no count of those).
"""

from __future__ import annotations

import asyncio
import json
from collections import Counter, deque
from typing import TYPE_CHECKING, Any, cast

from ..config import Config
from ..fusion.height import FixHeight
from ..messages import Message, Pose
from . import foxglove_messages as fm

if TYPE_CHECKING:
    from foxglove.websocket import ServerListener

QUEUE = 4096  # messages (~20 s of one 100 Hz pose's channels)
BACKLOG = 1024  # per client, in the SDK
BATCH = 256  # messages handed over before yielding to the loop


class _Subscriptions:
    """Which clients watch which channel (SDK callbacks, from its threads)."""

    def __init__(self) -> None:
        self.pairs: set[tuple[int, int]] = set()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.pairs.add((client.id, channel.id))

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.pairs.discard((client.id, channel.id))


class LiveView:
    def __init__(self, cfg: Config, clock_offset: float) -> None:
        """``clock_offset``: UTC minus the daemon's monotonic clock, s (the app shows
        and aligns messages by their timestamps)."""
        import foxglove  # checked by the config: [output] foxglove needs the extra

        host, _, port = cfg.output.foxglove.rpartition(":")
        self._fg = foxglove
        self.context = foxglove.Context()
        self.subscriptions = _Subscriptions()
        self.server = foxglove.start_server(
            name="msd700d",
            host=host.strip("[]"),
            port=int(port),
            context=self.context,
            message_backlog_size=BACKLOG,
            server_listener=cast("ServerListener", self.subscriptions),
        )
        self.channels = {
            ch.topic: foxglove.Channel(
                ch.topic,
                schema=foxglove.Schema(
                    name=ch.schema, encoding="jsonschema", data=fm.schema_json(ch.schema)
                ),
                message_encoding="json",
                context=self.context,
                metadata={"description": ch.description},
            )
            for ch in fm.CHANNELS
            if not ch.topic.startswith("/raw/")
        }
        self.run = fm.RunMessages(offset=clock_offset)
        self.offset = clock_offset
        self.height = FixHeight(cfg)
        self.pending: deque[fm.Out] = deque()
        self.counts: Counter[str] = Counter()
        self._wake = asyncio.Event()

    @property
    def port(self) -> int:
        return int(self.server.port)

    def feed(self, msg: Message | None, pose: Pose | None, est: Any) -> None:
        """From the EKF loop: what one message (and its pose) shows. Never waits."""
        out = self.run.on_messages(
            [msg] if msg is not None else [],
            [pose] if pose is not None else [],
            est.status,
            lambda t: self.height.at(t, est.last_fix),
            lambda: {"viewer": self.stats()},
        )
        if not out:
            return
        pending = self.pending
        for item in out:
            if len(pending) >= QUEUE:
                pending.popleft()
                self.counts["dropped"] += 1
            pending.append(item)
        self._wake.set()

    async def drain(self) -> None:
        """Hand queued messages to the SDK, a batch at a time."""
        pending = self.pending
        channels = self.channels
        while True:
            await self._wake.wait()
            self._wake.clear()
            n = 0
            while pending:
                topic, t, msg = pending.popleft()
                ch = channels[topic]
                if ch.has_sinks():
                    data = json.dumps(msg, separators=(",", ":")).encode()
                    ch.log(data, log_time=round((t + self.offset) * 1e9))
                    self.counts["sent"] += 1
                else:
                    self.counts["unsubscribed"] += 1
                n += 1
                if n % BATCH == 0:
                    await asyncio.sleep(0)

    def stats(self) -> dict[str, Any]:
        pairs = set(self.subscriptions.pairs)
        return {
            "port": self.port,
            "clients": len({c for c, _ in pairs}),
            "subscriptions": len(pairs),
            "queued": len(self.pending),
            **self.counts,
        }

    def close(self) -> None:
        self.server.stop()

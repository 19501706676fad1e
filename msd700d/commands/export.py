"""``msd700d export LOG --config F --mcap OUT.mcap``: a raw log as an MCAP recording.

The log runs through exactly ``msd700d replay`` (the same pipeline, so the fused
messages are replay's poses one for one); the channels are those of the live Foxglove
view (``msd700d/sinks/foxglove_messages.py``) plus the raw frames as text. Messages are
JSON-encoded with the ``foxglove.*`` JSON schemas, log times from the log, in order.
Needs the optional ``mcap`` package (``pip install 'msd700d[mcap]'``).
"""

from __future__ import annotations

import json
import sys
from typing import IO, Any

from ..config import Config
from ..messages import Frame, Message, Pose
from ..pipeline import Pipeline
from ..sinks import foxglove_messages as fm
from .replay import ReplayResult, replay_file

PROFILE = ""  # no ROS: plain JSON messages


class MissingExtra(RuntimeError):
    pass


def require_writer() -> Any:
    """The mcap package's Writer, or MissingExtra saying how to install it."""
    try:
        from mcap.writer import Writer
    except ImportError as e:
        raise MissingExtra(
            "export --mcap needs the mcap package: pip install 'msd700d[mcap]'"
        ) from e
    return Writer


class McapSink:
    """Channels registered up front; messages written with their log times in ns."""

    def __init__(self, stream: IO[bytes]) -> None:
        writer = require_writer()(stream)
        writer.start(profile=PROFILE, library="msd700d")
        self.writer = writer
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        schemas: dict[str, int] = {}
        for ch in fm.CHANNELS:
            if ch.schema not in schemas:
                schemas[ch.schema] = writer.register_schema(
                    name=ch.schema, encoding="jsonschema", data=fm.schema_json(ch.schema)
                )
            self.channels[ch.topic] = writer.register_channel(
                topic=ch.topic,
                message_encoding="json",
                schema_id=schemas[ch.schema],
                metadata={"description": ch.description},
            )
            self.counts[ch.topic] = 0
        self._seq = 0

    def write(self, topic: str, t: float, msg: dict[str, Any]) -> None:
        ns = round(t * 1e9)
        self._seq += 1
        self.writer.add_message(
            channel_id=self.channels[topic],
            log_time=ns,
            publish_time=ns,
            data=json.dumps(msg, separators=(",", ":")).encode(),
            sequence=self._seq,
        )
        self.counts[topic] += 1

    def finish(self) -> None:
        self.writer.finish()


def export_mcap(
    log_path: str,
    cfg: Config,
    out: IO[bytes],
    *,
    progress: bool = False,
    err: IO[str] = sys.stderr,
) -> tuple[ReplayResult, dict[str, int]]:
    """Write the MCAP of ``log_path`` to ``out``; (replay's result, messages per topic)."""
    from ..fusion.height import FixHeight

    sink = McapSink(out)
    run = fm.RunMessages()
    height = FixHeight(cfg)
    last_t = -float("inf")

    def observe(pipe: Pipeline, frame: Frame, seen: list[Message], poses: list[Pose]) -> None:
        nonlocal last_t
        est = pipe.estimator
        for topic, t, msg in run.on_frame(
            frame, seen, poses, est.status, lambda t: height.at(t, est.last_fix)
        ):
            # Log times never go back (a frame's messages carry its time or older ones'
            # epochs, e.g. a fix stamped at its epoch): MCAP readers expect order.
            last_t = max(last_t, t)
            sink.write(topic, last_t, msg)

    res = replay_file(
        log_path, cfg, None, progress=progress, err=err, observer=observe, label="export"
    )
    sink.finish()
    return res, sink.counts

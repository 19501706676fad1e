"""The rosserial host's duties as a pure state machine: bytes and times in, bytes to send out.

A rosserial device publishes only while it considers itself configured: after the host
asked for its topics (``ff fe 00 00 ff 00 00 ff``) and as long as its time requests get
answers (it gives up after SYNC_SECONDS·2200 ms ≈ 11 s without one). So the host

- requests the topics when the port opens, and again every ``request_interval_s`` until
  the ``hardware_state`` publisher has announced itself;
- answers every time request (topic 10) at once with the wall-clock time;
- after ``silence_s`` without a good frame (the device was reset, or gave up on us),
  requests the topics again — that is the re-negotiation.

:class:`RosserialHost` holds the :class:`~msd700d.protocol.rosserial.FrameSplitter`; its
units go to the raw log and the decoder, its ``send`` bytes to the port (never to the
log: they are not input). No I/O and no clock here: the edge passes ``t`` (monotonic) and
``wall`` (UNIX time, for the time replies) with every call.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from msd700d.protocol.rosserial import (
    FIRST_USER_ID,
    ID_PUBLISHER,
    ID_TIME,
    MAX_PAYLOAD,
    REQUEST_TOPICS,
    FrameSplitter,
    RawFrame,
    classify,
    encode_frame,
    encode_time,
    parse_topic_info,
)

__all__ = ["HostOutput", "RosserialHost", "time_reply"]


def time_reply(wall: float) -> bytes:
    """The frame answering a time request: ``wall`` (UNIX seconds) as std_msgs/Time."""
    if not math.isfinite(wall) or wall < 0:
        wall = 0.0
    sec = int(wall)
    nsec = min(round((wall - sec) * 1e9), 999_999_999)
    return encode_frame(ID_TIME, encode_time(sec, nsec))


@dataclass(slots=True)
class HostOutput:
    """What one call produced: units received (to record and decode), frames to send."""

    units: list[bytes] = field(default_factory=list)
    send: list[bytes] = field(default_factory=list)


class RosserialHost:
    """States: ``closed`` (port not open), ``negotiating`` (topics requested, the
    hardware_state publisher not announced yet), ``synced`` (announced; frames flowing)."""

    def __init__(
        self,
        *,
        topic: str = "hardware_state",
        request_interval_s: float = 1.0,
        silence_s: float = 2.0,
        max_payload: int = MAX_PAYLOAD,
    ) -> None:
        if not request_interval_s > 0 or not silence_s > 0:
            raise ValueError("request_interval_s and silence_s must be > 0")
        self.topic = topic.lstrip("/")
        self.request_interval_s = request_interval_s
        self.silence_s = silence_s
        self.splitter = FrameSplitter(max_payload)
        self.state = "closed"
        self.hardware_id: int | None = None
        self.counts: Counter[str] = Counter()
        self.last_frame_t: float | None = None
        self.last_request_t: float | None = None
        self.last_time_request_t: float | None = None
        self.synced_t: float | None = None  # when the current sync was reached

    # -- events ---------------------------------------------------------------------------

    def on_open(self, t: float) -> HostOutput:
        """The port (re)opened: whatever was half-received is handed out; ask for topics."""
        out = HostOutput(units=self.splitter.flush())
        self.hardware_id = None
        self.last_frame_t = None
        self._request(t, out, "open")
        return out

    def on_close(self, t: float) -> HostOutput:
        """The port closed: hand out what was held back."""
        self.state = "closed"
        self.synced_t = None
        return HostOutput(units=self.splitter.flush())

    def on_bytes(self, t: float, data: bytes, wall: float) -> HostOutput:
        """Bytes received at ``t``: the units they complete and the replies they call for."""
        out = HostOutput(units=self.splitter.feed(data))
        for unit in out.units:
            frame = classify(unit, self.splitter.max_payload)
            if not isinstance(frame, RawFrame):
                continue
            self.last_frame_t = t
            if frame.topic == ID_TIME:
                self.last_time_request_t = t
                self.counts["time_requests"] += 1
                out.send.append(time_reply(wall))
            elif frame.topic == ID_PUBLISHER:
                info = parse_topic_info(frame.payload)
                if (
                    info is not None
                    and info.topic_name.lstrip("/") == self.topic
                    and info.topic_id >= FIRST_USER_ID
                ):
                    self.hardware_id = info.topic_id
                    if self.state != "synced":
                        self.state = "synced"
                        self.synced_t = t
                        self.counts["syncs"] += 1
            if self.state == "closed":
                self.state = "negotiating"  # bytes without an open event (tests, replay)
        return out

    def tick(self, t: float) -> HostOutput:
        """Call periodically (a few times a second): re-requests topics when due."""
        out = HostOutput()
        if self.state == "negotiating":
            last = self.last_request_t
            if last is None or t - last >= self.request_interval_s:
                self._request(t, out, "retry")
        elif self.state == "synced":
            last = self.last_frame_t if self.last_frame_t is not None else self.synced_t
            if last is not None and t - last >= self.silence_s:
                self.hardware_id = None
                self._request(t, out, "silence")
        return out

    def _request(self, t: float, out: HostOutput, why: str) -> None:
        if self.state == "synced":
            self.counts["renegotiations"] += 1
        self.state = "negotiating"
        self.synced_t = None
        self.last_request_t = t
        self.counts["topic_requests"] += 1
        self.counts[f"topic_requests:{why}"] += 1
        out.send.append(REQUEST_TOPICS)

    def status(self, now: float) -> dict[str, Any]:
        def age(x: float | None) -> float | None:
            return None if x is None else round(now - x, 3)

        return {
            "state": self.state,
            "hardware_state_id": self.hardware_id,
            "last_time_request_age_s": age(self.last_time_request_t),
            "pending_bytes": self.splitter.pending,
            **dict(sorted(self.counts.items())),
        }

"""A fake MSD700 firmware: a rosserial node on a :class:`FakePty`, built on the real codec.

It behaves like rosserial's ``NodeHandle`` on the Arduino (ros_lib ``node_handle.h``):

- silent until the host requests topics; then it sends a time request and the TopicInfo
  of its publisher (``hardware_state``, id 125 as on a Mega) and subscriber
  (``hardware_command``) and is *configured*;
- while configured, publishes HardwareState (v0, v1 or v2) at ``rate_hz`` with the encoder
  pulses counted since the previous publish, and requests the time every
  ``time_request_interval_s`` (SYNC_SECONDS·500 ms = 2.5 s);
- without a time reply for ``sync_timeout_s`` (SYNC_SECONDS·2200 ms = 11 s) it considers
  itself unconfigured and stops publishing until topics are requested again;
- a replug of the pty is a reboot (an Arduino resets when its USB port is opened).

Optionally it prints the firmware's debug text between frames, as the real sketch does
on the same serial port. Used by the tests and the HIL bench; not by the daemon.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import Counter
from collections.abc import Callable

from ...protocol.rosserial import (
    HARDWARE_STATE_V0,
    HARDWARE_STATE_V1,
    HARDWARE_STATE_V2,
    ID_PUBLISHER,
    ID_SUBSCRIBER,
    ID_TIME,
    ID_TX_STOP,
    FrameSplitter,
    HardwareState,
    RawFrame,
    TopicInfo,
    classify,
    decode_time,
    encode_frame,
    encode_hardware_state,
    encode_time,
    encode_topic_info,
)
from ...transport.pty import FakePty

__all__ = ["FakeFirmware"]

_COMMAND = TopicInfo(100, "hardware_command", "msd700_msgs/HardwareCommand", "0" * 32, 512)


class FakeFirmware:
    """Run with ``await fw.run()`` (cancel to stop); steer with :meth:`set_speeds`."""

    def __init__(
        self,
        pty: FakePty,
        *,
        rate_hz: float = 50.0,
        version: str = "v1",
        topic_id: int = 125,
        sync_timeout_s: float = 11.0,
        time_request_interval_s: float = 2.5,
        wheel_radius_m: float = 0.0275,
        counts_per_rev: float = 1980.0,
        debug_text: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        layouts = {"v0": HARDWARE_STATE_V0, "v1": HARDWARE_STATE_V1, "v2": HARDWARE_STATE_V2}
        if version not in layouts:
            raise ValueError(f"version must be one of {sorted(layouts)}, got {version!r}")
        self.pty = pty
        self.period = 1.0 / rate_hz
        self.layout = layouts[version]
        ns = {"v0": "ros_msd700_msgs", "v1": "msd700_msg", "v2": "msd700_msgs"}[version]
        self.info = TopicInfo(
            topic_id, "hardware_state", f"{ns}/HardwareState", self.layout.md5sum, 512
        )
        self.sync_timeout_s = sync_timeout_s
        self.time_request_interval_s = time_request_interval_s
        self.counts_per_metre = counts_per_rev / (2.0 * math.pi * wheel_radius_m)
        self.debug_text = debug_text
        self.clock = clock
        self.v_left = 0.0
        self.v_right = 0.0
        self.heading_deg = 90.0
        self.configured = False
        self.counts: Counter[str] = Counter()
        self.pulses_sent = [0, 0]  # total (left, right) pulses published
        self.last_time: tuple[int, int] | None = None  # the last time reply received
        self.configured_event = asyncio.Event()
        self._splitter = FrameSplitter()
        self._frac = [0.0, 0.0]
        self._last_sync_rx = 0.0
        self._last_time_request = 0.0
        self._replugs = pty.replugs

    def set_speeds(self, v_left: float, v_right: float) -> None:
        """Wheel surface speeds (m/s) the encoders will count from now on."""
        self.v_left, self.v_right = v_left, v_right

    def reboot(self) -> None:
        """Forget the configuration (a reset without unplugging): silent until asked."""
        self.configured = False
        self.configured_event.clear()
        self._splitter = FrameSplitter()
        self._frac = [0.0, 0.0]
        self.counts["reboots"] += 1

    def inject(self, data: bytes) -> None:
        """Write raw bytes (noise) to the host."""
        self.pty.write(data)

    async def run(self) -> None:
        next_t = self.clock()
        while True:
            now = self.clock()
            if self.pty.replugs != self._replugs:
                self._replugs = self.pty.replugs
                self.reboot()
            self._receive(now)
            if self.configured and now - self._last_sync_rx > self.sync_timeout_s:
                self.configured = False  # no time reply for too long: stop publishing
                self.configured_event.clear()
                self.counts["sync_lost"] += 1
            if self.configured:
                self._publish()
                if now - self._last_time_request >= self.time_request_interval_s:
                    self._request_time(now)
            next_t += self.period
            delay = next_t - self.clock()
            if delay < -1.0:  # far behind (a stalled test loop): do not burst to catch up
                next_t = self.clock()
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))

    # -- internals ------------------------------------------------------------------------

    def _receive(self, now: float) -> None:
        if not self.pty.plugged:
            return
        while data := self.pty.read(timeout=0):
            for unit in self._splitter.feed(data):
                frame = classify(unit)
                if isinstance(frame, RawFrame):
                    self._on_frame(now, frame)

    def _on_frame(self, now: float, frame: RawFrame) -> None:
        if frame.topic == ID_PUBLISHER:  # the host requests topics
            self.counts["topic_requests"] += 1
            self._request_time(now)
            self._send(ID_PUBLISHER, encode_topic_info(self.info))
            self._send(ID_SUBSCRIBER, encode_topic_info(_COMMAND))
            self.configured = True
            self.configured_event.set()
            self._last_sync_rx = now
        elif frame.topic == ID_TIME:
            t = decode_time(frame.payload)
            if t is not None:
                self.last_time = t
                self._last_sync_rx = now
                self.counts["time_replies"] += 1
        elif frame.topic == ID_TX_STOP:
            self.configured = False
            self.configured_event.clear()

    def _request_time(self, now: float) -> None:
        self._last_time_request = now
        self.counts["time_requests"] += 1
        self._send(ID_TIME, encode_time(0, 0))

    def _publish(self) -> None:
        pulses = []
        for i, v in enumerate((self.v_left, self.v_right)):
            exact = v * self.period * self.counts_per_metre + self._frac[i]
            whole = int(exact)  # towards zero; the remainder carries to the next publish
            self._frac[i] = exact - whole
            pulses.append(whole)
        state = HardwareState(
            right_pulses=pulses[1],
            left_pulses=pulses[0],
            heading_deg=self.heading_deg,
            pitch_deg=0.0,
            roll_deg=0.0,
            acc=(0.0, 0.0, 9.81),
            gyr=(0.0, 0.0, 0.0),
            mag=(0.0, 0.0, 0.0),
        )
        if self._send(self.info.topic_id, encode_hardware_state(state, self.layout)):
            self.pulses_sent[0] += pulses[0]
            self.pulses_sent[1] += pulses[1]
            self.counts["published"] += 1
        if self.debug_text:
            self.pty.write(b"%.2f\t%.2f\t\r\n" % (self.v_right * 100, self.v_left * 100))

    def _send(self, topic: int, payload: bytes) -> bool:
        frame = encode_frame(topic, payload)
        return self.pty.write(frame) == len(frame)

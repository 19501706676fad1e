"""RosserialSource in process: a real SerialPort on a real pty, the fake firmware on the other
side. What the host sends goes to the device and never into the recording."""

from __future__ import annotations

import asyncio
import contextlib
import time

from conftest import eventually

from msd700d.messages import WheelSpeeds
from msd700d.protocol import rosserial as rs
from msd700d.sim.devices.rosserial import FakeFirmware
from msd700d.sources import rosserial as rosserial_source
from msd700d.sources.rosserial import RosserialSource
from msd700d.transport.pty import FakePty
from msd700d.transport.serial import SerialPort


class _Log:
    def __init__(self) -> None:
        self.warnings: list[str] = []
        self.infos: list[tuple[str, dict]] = []

    def warning(self, msg: str, **kw: object) -> None:
        self.warnings.append(msg)

    def info(self, msg: str, **kw: object) -> None:
        self.infos.append((msg, kw))


async def test_host_talks_to_the_device_and_records_only_input(tmp_path, monkeypatch):
    monkeypatch.setattr(rosserial_source, "_HINT_AFTER_S", 0.5)
    pty = FakePty(tmp_path / "odo")
    port = SerialPort(str(pty.link), 57600)
    recorded = []
    queue: asyncio.Queue = asyncio.Queue()
    src = RosserialSource(port, rs.RosserialDecoder(), recorded.append, queue, wall=time.time)
    port.on_state = src.on_state
    log = _Log()
    src.log = log
    tasks = [asyncio.create_task(src.run())]
    try:
        got = await asyncio.to_thread(pty.read_until, rs.REQUEST_TOPICS, 5.0)
        assert rs.REQUEST_TOPICS in got  # asked on open
        pty.write(b"\x13\x88\x95 noise as at a wrong baud rate " * 3)
        await eventually(lambda: log.warnings, 5, "hint")
        assert "wrong baud" in log.warnings[0]

        fw = FakeFirmware(pty, rate_hz=50, time_request_interval_s=0.2)
        fw.set_speeds(0.1, 0.1)
        tasks.append(asyncio.create_task(fw.run()))
        samples = []
        while len(samples) < 20:
            msg = await asyncio.wait_for(queue.get(), 5)
            if isinstance(msg, WheelSpeeds) and msg.dt is not None:
                samples.append(msg)
        await eventually(lambda: fw.counts["time_replies"] >= 2, 5, "time replies")
        assert all(s.v_left > 0 for s in samples)
        st = src.status(time.monotonic())
        assert st["rosserial"]["state"] == "synced" and st["rosserial"]["sent_frames"] >= 3
        assert any("hardware_state is topic 125" in kw.get("note", "") for _, kw in log.infos)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        port.close()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(port.wait_closed(), 2)
        pty.close()

    frames = [rs.classify(f.payload) for f in recorded]
    good = [f for f in frames if isinstance(f, rs.RawFrame)]
    assert any(f.topic == 125 for f in good)
    # Only input is recorded: no topic request (empty topic 0), no time reply (non-zero).
    assert not any(f.topic == rs.ID_PUBLISHER and not f.payload for f in good)
    assert all(f.payload == bytes(8) for f in good if f.topic == rs.ID_TIME)
    assert b"".join(f.payload for f in recorded).startswith(b"\x13\x88\x95")

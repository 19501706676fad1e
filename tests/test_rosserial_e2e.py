"""End to end: the real daemon hosting a fake MSD700 firmware (rosserial) on a pty.

The fake (msd700d/sim/devices/rosserial.py) stops publishing when its time requests go
unanswered, so poses that keep coming prove the daemon does the host's duties.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import math
import time

import pytest
from conftest import eventually

from msd700d import config
from msd700d.commands.replay import replay_file
from msd700d.protocol.nmea_encode import gga
from msd700d.protocol.pose_json import decode_pose
from msd700d.protocol.rosserial import encode_frame
from msd700d.sim.devices.rosserial import FakeFirmware
from msd700d.sim.hil import Bench, DaemonProcess, Harness

pytestmark = pytest.mark.e2e

LAT, LON = -6.8915, 107.6107
RADIUS, CPR = 0.0275, 1980.0
SYNC_TIMEOUT = 1.5  # the fake gives up this long after the last time reply (real: 11 s)


class Rig(Harness):
    def __init__(self, bench: Bench, daemon: DaemonProcess) -> None:
        super().__init__(bench, daemon)
        self.tasks: list[asyncio.Task[None]] = []

    def start(self, fw: FakeFirmware) -> None:
        self.tasks.append(asyncio.create_task(fw.run()))

    async def stop_tasks(self) -> None:
        for t in self.tasks:
            t.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)


def _send_fixes(bench: Bench, n: int = 3) -> None:
    for i in range(n):
        bench.gps.write(gga(3600.0 + i, LAT, LON, 4, 12, 0.6, 700.0) + b"\r\n")


@pytest.fixture
async def rig(tmp_path):
    bench = Bench(
        tmp_path,
        {
            "datum": {"lat": LAT, "lon": LON},
            "odometry": {
                "protocol": "rosserial",
                "baud": 57600,
                "wheel_radius_m": RADIUS,
                "counts_per_rev": CPR,
            },
            "record": {"dir": str(tmp_path / "logs")},
        },
    )
    daemon = DaemonProcess(bench.config_path)
    await daemon.wait_notify("READY=1", timeout=15)
    r = Rig(bench, daemon)
    yield r
    await r.stop_tasks()
    daemon.close()
    bench.close()


@pytest.mark.parametrize(("version", "rate"), [("v1", 50.0), ("v2", 20.0)])
async def test_drive_through_the_daemon_to_poses_and_replay(rig, tmp_path, version, rate):
    bench = rig.bench
    fw = FakeFirmware(
        bench.odo,
        rate_hz=rate,
        version=version,
        sync_timeout_s=SYNC_TIMEOUT,
        time_request_interval_s=0.3,
        wheel_radius_m=RADIUS,
        counts_per_rev=CPR,
    )
    rig.start(fw)
    await asyncio.wait_for(fw.configured_event.wait(), 10)  # the daemon requested topics
    _send_fixes(bench)
    await rig.wait_status(lambda s: s["fix"] is not None and s["pose"] is not None)
    # Drive straight for longer than the fake's sync timeout: only time replies keep it on.
    n0 = fw.counts["published"]
    fw.set_speeds(0.3, 0.3)
    await eventually(
        lambda: fw.counts["published"] >= n0 + rate * 2 * SYNC_TIMEOUT, 20, "publishing"
    )
    fw.set_speeds(0.0, 0.0)
    await eventually(lambda: fw.counts["published"] >= n0 + rate * 2 * SYNC_TIMEOUT + 5, 5, "stop")
    assert fw.counts["sync_lost"] == 0
    assert fw.counts["time_replies"] >= fw.counts["time_requests"] - 1 >= 5
    assert fw.last_time is not None and abs(fw.last_time[0] - time.time()) < 5
    link = (await rig.status())["ports"]["odo"]
    assert link["silent"] is False
    assert link["rosserial"]["state"] == "synced"
    assert link["rosserial"]["hardware_state_id"] == 125
    assert link["rosserial"]["layout"] == version
    await rig.stop_tasks()  # the firmware stops: what it sent is all there is to decode

    published = fw.counts["published"]
    st = await rig.wait_status(
        lambda s: (
            s["ports"]["odo"]["decoded"]["used"]
            + s["ports"]["odo"]["decoded"]["ignored"].get("coalesced", 0)
            >= published
            and s["queue_depth"] == 0
        )
    )
    odo = st["ports"]["odo"]
    assert odo["decoded"]["rejected"] == {}

    samples = odo["decoded"]["used"]
    before = st["estimator"]["counters"].get("odometry_before_first_fix", 0)
    await eventually(lambda: len(rig.collect()) >= samples - before, 5, "poses")
    assert len(rig.poses) == samples - before  # one pose per sample, none lost

    # Every pulse the firmware counted became distance (heading: straight on).
    last = decode_pose(rig.poses[-1])
    metres = fw.pulses_sent[0] * 2 * math.pi * RADIUS / CPR
    assert metres > 0.8
    assert math.hypot(last["x"], last["y"]) == pytest.approx(metres, rel=0.03)

    # The recording (units of the link, not the host's replies) replays to the same bytes.
    poses = list(rig.poses)
    t0 = time.monotonic()
    assert rig.daemon.terminate() == 0
    assert time.monotonic() - t0 < 2.0  # SIGTERM: clean and quick with the link's tasks too
    (log,) = sorted((tmp_path / "logs").glob("msd700d-*.log"))
    out = io.BytesIO()
    res = replay_file(str(log), config.load(bench.config_path), out)
    assert out.getvalue().splitlines() == poses
    assert res.tallies["odo"]["used"] == samples
    text = log.read_bytes()
    assert b"\\xff\\xfe\\x00\\x00\\xff\\x00\\x00\\xff" not in text  # no outgoing request


async def test_renegotiates_after_silence_and_replug_and_survives_garbage(rig):
    bench = rig.bench
    fw = FakeFirmware(bench.odo, rate_hz=50, sync_timeout_s=SYNC_TIMEOUT, debug_text=True)
    rig.start(fw)
    await asyncio.wait_for(fw.configured_event.wait(), 10)
    _send_fixes(bench)
    fw.set_speeds(0.2, 0.25)
    await rig.wait_status(lambda s: s["ports"]["odo"]["decoded"]["used"] > 20)

    # Noise and a frame with a bad checksum between good frames: counted, survived.
    bad = bytearray(encode_frame(125, b"\x00" * 88))
    bad[30] ^= 1
    fw.inject(b"\x00\xff\x13noise" + bytes(bad))
    st = await rig.wait_status(
        lambda s: s["ports"]["odo"]["decoded"]["rejected"].get("checksum", 0) >= 1
    )
    used = st["ports"]["odo"]["decoded"]["used"]
    assert st["ports"]["odo"]["decoded"]["ignored"].get("text", 0) > 10  # debug prints
    await rig.wait_status(lambda s: s["ports"]["odo"]["decoded"]["used"] > used + 20)

    # The firmware resets (no unplug): silent until the daemon asks again.
    t0 = time.monotonic()
    fw.reboot()
    # Silent past [odometry] timeout_s (1 s) before the 2 s rule asks again: status says so.
    await rig.wait_status(lambda s: s["ports"]["odo"]["silent"], timeout=5)
    await asyncio.wait_for(fw.configured_event.wait(), 10)
    resync_s = time.monotonic() - t0
    assert resync_s < 5.0
    st = await rig.wait_status(lambda s: s["ports"]["odo"]["rosserial"]["state"] == "synced")
    assert st["ports"]["odo"]["rosserial"]["renegotiations"] >= 1

    # Unplug and replug: the port reopens, topics are requested at once.
    used = st["ports"]["odo"]["decoded"]["used"]
    bench.odo.unplug()
    await rig.wait_status(lambda s: s["ports"]["odo"]["state"] != "open")
    bench.odo.replug()
    await rig.wait_status(
        lambda s: (
            s["ports"]["odo"]["state"] == "open"
            and s["ports"]["odo"]["decoded"]["used"] > used + 20
        ),
        timeout=15,
    )
    assert fw.counts["reboots"] >= 2
    assert rig.daemon.proc.poll() is None
    with contextlib.suppress(Exception):
        print(f"re-sync after a firmware reset: {resync_s:.2f} s")

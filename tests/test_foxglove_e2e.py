"""The live view as the Foxglove app sees it: the real daemon, a WebSocket client.

The client speaks the SDK's subprotocol (``foxglove.sdk.v1``, the same protocol as the
older ``foxglove.websocket.v1``), receives serverInfo and advertise, subscribes to
every channel and counts messages per channel against the odometry. A second client
that subscribes and then never reads must not cost the robot a single pose.
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
from collections import Counter

import pytest

from msd700d.sim import presets, simulate
from msd700d.sim.hil import Bench, DaemonProcess, Harness

pytest.importorskip("foxglove._foxglove_py", reason="the foxglove extra is not installed")
websockets = pytest.importorskip("websockets")

pytestmark = pytest.mark.e2e
SUBPROTOCOL = "foxglove.sdk.v1"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _connect(port: int, timeout: float = 10.0):
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while True:
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL])
        except OSError:
            if loop.time() > deadline:
                raise
            await asyncio.sleep(0.05)


async def _handshake(ws) -> dict[int, str]:
    info = json.loads(await asyncio.wait_for(ws.recv(), 5))
    assert info["op"] == "serverInfo" and info["name"] == "msd700d"
    adv = json.loads(await asyncio.wait_for(ws.recv(), 5))
    assert adv["op"] == "advertise"
    channels = {c["id"]: c for c in adv["channels"]}
    assert {c["schemaName"] for c in channels.values()} >= {
        "foxglove.LocationFix",
        "foxglove.PoseInFrame",
        "foxglove.FrameTransform",
        "foxglove.Log",
    }
    assert {c["encoding"] for c in channels.values()} == {"json"}
    subs = [{"id": cid, "channelId": cid} for cid in channels]
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    return {cid: c["topic"] for cid, c in channels.items()}


async def test_live_view_streams_every_channel_at_odometry_rate(tmp_path):
    run = simulate(presets.nominal(seed=5, duration_s=30))
    port = _free_port()
    bench = Bench(
        tmp_path, {"datum": run.datum_section(), "output": {"foxglove": f"127.0.0.1:{port}"}}
    )
    daemon = DaemonProcess(bench.config_path)
    counts: Counter[str] = Counter()
    last: dict[str, dict] = {}
    try:
        await daemon.wait_notify("READY=1", timeout=15)
        harness = Harness(bench, daemon)
        ws = await _connect(port)
        topics = await _handshake(ws)
        stalled = await _connect(port)  # subscribes, then never reads again
        await _handshake(stalled)
        # Both viewers' subscriptions, not only their connections: the server counts a
        # client at its handshake and each subscribe message as it reads it.
        watched = await harness.wait_status(
            lambda s: (
                s["outputs"]["foxglove"]["clients"] == 2
                and s["outputs"]["foxglove"]["subscriptions"] == 2 * len(topics)
            )
        )

        async def receive():
            async for m in ws:
                if isinstance(m, bytes) and m[0] == 1:  # messageData
                    (sub_id,) = struct.unpack_from("<I", m, 1)
                    topic = topics[sub_id]
                    counts[topic] += 1
                    last[topic] = json.loads(m[13:])

        rx = asyncio.create_task(receive())
        st = await harness.drive(run.frames)
        n_odo = len(run.stream("odo"))
        before = st["estimator"]["counters"].get("odometry_before_first_fix", 0)
        n_poses = n_odo - before
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 10
        while counts["/pose"] < n_poses and loop.time() < deadline:
            await asyncio.sleep(0.05)
        poses = await harness.wait_poses(n_poses)
        rx.cancel()
        await ws.close()
        await stalled.close()
    finally:
        daemon.close()
        bench.close()

    # The stalled viewer cost no pose; the reading one saw every one of them.
    assert len(poses) == n_poses
    view = st["outputs"]["foxglove"]
    assert watched["outputs"]["foxglove"]["subscriptions"] == 2 * len(topics)
    assert view.get("dropped", 0) == 0 and view["sent"] >= 3 * n_poses
    assert counts["/fix/fused"] == counts["/pose"] == counts["/tf"] == n_poses
    assert counts["/odom/wheels"] == n_odo
    assert 25 <= counts["/fix/raw"] <= len(run.stream("gps"))
    assert abs(counts["/status"] - 30 / 5) <= 2  # once a second of the daemon's clock
    assert counts["/log"] >= 1
    fix = last["/fix/fused"]
    assert fix["position_covariance_type"] == 3 and fix["position_covariance"][0] > 0
    # UTC stamps (the app aligns the channels by them), not the monotonic clock.
    assert fix["timestamp"]["sec"] > 1_600_000_000


async def test_a_viewer_that_cannot_bind_costs_no_position(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        bench = Bench(tmp_path, {"output": {"foxglove": f"127.0.0.1:{port}"}})
        daemon = DaemonProcess(bench.config_path)
        try:
            await daemon.wait_notify("READY=1", timeout=15)
            st = await Harness(bench, daemon).status()
            assert "error" in st["outputs"]["foxglove"]
            assert daemon.proc.poll() is None
            assert "live view not started" in daemon.log_text()
        finally:
            daemon.close()
            bench.close()

"""End to end: the real daemon as a subprocess, fake devices on real ptys, real sockets."""

from __future__ import annotations

import asyncio
import io
import json
import os
import stat
import subprocess
import sys
import time

import pytest

from msd700d import config
from msd700d.commands.replay import replay_file
from msd700d.fusion import augmented
from msd700d.protocol.odom import encode_odom
from msd700d.protocol.pose_json import decode_pose
from msd700d.sim import presets, simulate
from msd700d.sim.hil import Bench, ControlClient, DaemonProcess, Harness, play

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def sim_run():
    return simulate(presets.nominal(seed=5, duration_s=75))


def _datum(run):
    return {"datum": run.datum_section()}


@pytest.fixture
async def running(tmp_path, sim_run):
    bench = Bench(tmp_path, {**_datum(sim_run), "record": {"dir": str(tmp_path / "logs")}})
    daemon = DaemonProcess(bench.config_path, watchdog_s=1.0)
    await daemon.wait_notify("READY=1", timeout=15)
    yield Harness(bench, daemon)
    daemon.close()
    bench.close()


def _odo_lines(n: int, t0_ms: int = 1000, v: float = 0.5) -> list[bytes]:
    return [encode_odom(t0_ms + 20 * i, v, v) + b"\r\n" for i in range(n)]


async def test_ready_fast_and_watchdog_pings(running):
    d = running.daemon
    ready = next(t for t, f in d.messages if f == "READY=1")
    assert ready - d.started < 5.0  # generous for loaded CI; tools/bench_live.py measures it
    await d.wait_notify("WATCHDOG=1", timeout=5)
    await d.wait_notify("STATUS=", timeout=5)


async def test_full_drive_poses_calibration_and_replay_identical(running, sim_run, tmp_path):
    bench = running.bench
    ctl = await running.daemon.serving(bench.socket_path)
    replies = []
    rx_stop = False

    async def receive():
        while not rx_stop:
            running.collect()
            await asyncio.sleep(0.02)

    rx = asyncio.create_task(receive())
    await play(
        sim_run.frames,
        bench,
        speed=5.0,
        control=ctl,
        on_reply=lambda q, r: replies.append((q, r)),
        lossless=True,  # the pty never drops: whatever is lost, the daemon lost
    )
    n_odo = len(sim_run.stream("odo"))
    st = await running.wait_status(
        lambda s: s["ports"]["odo"]["frames"] >= n_odo and s["queue_depth"] == 0
    )
    rx_stop = True
    await rx  # before the daemon fixture closes the receiver
    await ctl.close()
    assert [r["ok"] for _, r in replies] == [True] * 4, replies
    assert st["estimator"]["calibrated"] is True
    before = st["estimator"]["counters"].get("odometry_before_first_fix", 0)
    poses = await running.wait_poses(n_odo - before)
    assert len(poses) == n_odo - before  # one pose per odometry sample, none lost
    last = decode_pose(poses[-1])
    assert last["calibrated"] is True and last["fix_age"] is not None
    assert st["ports"]["gps"]["decoded"]["rejected"] == {}

    # SIGTERM: clean exit, the log closed; its replay gives the very same bytes.
    t0 = time.monotonic()
    assert running.daemon.terminate() == 0
    assert time.monotonic() - t0 < 2.0
    logs = sorted((tmp_path / "logs").glob("msd700d-*.log"))
    assert len(logs) == 1
    assert stat.S_IMODE(logs[0].stat().st_mode) == 0o600
    cfg = config.load(bench.config_path)
    out = io.BytesIO()
    replay_file(str(logs[0]), cfg, out)
    replayed = out.getvalue().splitlines()
    assert len(replayed) == len(poses)
    assert replayed == poses


async def test_unplug_replug_each_port_recovers(running):
    bench = running.bench
    for dev in (bench.odo, bench.gps):
        await running.wait_status(
            lambda s: s["ports"]["odo"]["state"] == "open" and s["ports"]["gps"]["state"] == "open"
        )
        dev.unplug()
        name = "odo" if dev is bench.odo else "gps"
        await running.wait_status(lambda s, n=name: s["ports"][n]["state"] != "open")
        dev.replug()
        await running.wait_status(lambda s, n=name: s["ports"][n]["state"] == "open")
    # Data flows again after both replugs.
    for line in _odo_lines(5):
        bench.odo.write(line)
    await running.wait_status(lambda s: s["ports"]["odo"]["frames"] >= 5)


async def test_garbage_and_overlong_lines_are_counted_and_survived(running, sim_run):
    bench = running.bench
    await running.wait_status(lambda s: all(p["state"] == "open" for p in s["ports"].values()))
    bench.odo.write(b"\x00\x00\xff\xfegarbage\r\n$ODOM,1,2*00\r\n" + b"x" * 10000 + b"\n")
    bench.gps.write(b"$GPGGA,not,a,sentence*00\r\n\x00\x00\x00")
    for line in _odo_lines(3):
        bench.odo.write(line)
    st = await running.wait_status(lambda s: s["ports"]["odo"]["decoded"]["used"] >= 3)
    odo = st["ports"]["odo"]
    assert odo["framing"].get("rejected:overlong", 0) == 1
    assert sum(odo["decoded"]["rejected"].values()) >= 2
    st = await running.wait_status(
        lambda s: sum(s["ports"]["gps"]["decoded"]["rejected"].values()) >= 1
    )
    # Every frame is accounted for: framed = used + ignored + rejected.
    for name in ("odo", "gps"):
        p = st["ports"][name]
        accounted = (
            p["decoded"]["used"]
            + sum(p["decoded"]["ignored"].values())
            + sum(p["decoded"]["rejected"].values())
        )
        assert accounted == p["frames"], p
    assert running.daemon.proc.poll() is None


async def test_control_protocol_errors_and_many_clients(running):
    path = running.bench.socket_path
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o660
    c = await ControlClient.connect(path)
    bad = [
        (b"not json\n", "not valid JSON"),
        (b"[1, 2]\n", "must be a JSON object"),
        (b'{"cmd": "fly"}\n', "unknown cmd"),
        (b'{"cmd": "set_heading", "deg": "north"}\n', '"deg" must be a number'),
        (b'{"cmd": "calibrate", "step": "z"}\n', '"step" must be one of'),
        (b'{"cmd": "calibrate", "step": "finish"}\n', "'finish' needs state at_b"),
        (b'{"cmd": "status", "x": 1}\n', "unexpected field"),
        (b"[" * 100000 + b"\n", "over"),
    ]
    for req, msg in bad[:-1]:
        reply = await c.request(req)
        assert reply["ok"] is False and msg in reply["error"], (req, reply)
    # An overlong line gets an error and the connection closed.
    reply = await c.request(bad[-1][0])
    assert reply["ok"] is False and "over" in reply["error"]
    await c.close()
    clients = [await ControlClient.connect(path) for _ in range(40)]
    replies = await asyncio.gather(*(cl.request({"cmd": "status"}) for cl in clients))
    assert all(r["ok"] for r in replies)
    for cl in clients:
        await cl.close()
    st = await running.status()
    assert st["ok"] and "uptime_s" in st and "queue_depth" in st
    # The daemon runs the compiled filter core the install built (the status says so).
    assert st["filter_core"] == augmented.IMPLEMENTATION
    assert st["event_loop"] == "asyncio"  # the default [daemon] event_loop


async def test_msd700ctl_status_and_set_heading(running, sim_run):
    bench = running.bench
    # Give it a fix so that set_heading has a position to attach to.
    await running.wait_status(lambda s: all(p["state"] == "open" for p in s["ports"].values()))
    gps = sim_run.stream("gps")[:2]
    for f in gps:
        bench.gps.write(f.payload + b"\r\n")
    await running.wait_status(lambda s: s["fix"] is not None)
    base = [sys.executable, "-m", "msd700d.commands.ctl", "--socket", str(bench.socket_path)]

    async def ctl(*args: str) -> subprocess.CompletedProcess[str]:
        return await asyncio.to_thread(
            subprocess.run, [*base, *args], capture_output=True, text=True, timeout=20
        )

    r = await ctl("status")
    assert r.returncode == 0, r.stderr
    assert "port gps" in r.stdout and "NOT calibrated" in r.stdout
    r = await ctl("set-heading", "90")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["heading"] == pytest.approx(90.0)
    r = await ctl("status", "--json")
    st = json.loads(r.stdout)
    assert st["estimator"]["calibrated"] is True


def test_missing_device_at_start_is_waited_for(tmp_path):
    async def main():
        bench = Bench(tmp_path)
        bench.odo.unplug()
        bench.gps.unplug()
        daemon = DaemonProcess(bench.config_path)
        try:
            await daemon.wait_notify("READY=1", timeout=15)
            r = Harness(bench, daemon)
            st = await r.wait_status(lambda s: s["ports"]["odo"]["state"] == "waiting")
            assert st["ports"]["odo"]["silent"] is True
            bench.odo.replug()
            await r.wait_status(lambda s: s["ports"]["odo"]["state"] == "open")
            for line in _odo_lines(3):
                bench.odo.write(line)
            await r.wait_status(lambda s: s["ports"]["odo"]["frames"] >= 1)
            assert daemon.terminate() == 0
        finally:
            daemon.close()
            bench.close()

    asyncio.run(main())


def test_config_error_exits_with_a_clear_message(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[gps]\nbaud = 'fast'\n")
    r = subprocess.run(
        [sys.executable, "-m", "msd700d", "run", "--config", str(p)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 2
    assert 'gps.baud = "fast": expected an integer or "auto"' in r.stderr


def test_fused_nmea_over_udp(tmp_path, sim_run):
    from msd700d.sim.hil import PoseReceiver

    async def main():
        nmea = PoseReceiver()
        bench = Bench(
            tmp_path,
            {**_datum(sim_run), "output": {"nmea_udp": [nmea.address], "nmea_rate_hz": 10.0}},
        )
        daemon = DaemonProcess(bench.config_path)
        try:
            await (await daemon.serving(bench.socket_path)).close()
            frames = [f for f in sim_run.frames if f.stream != "ctl"][:600]
            await play(frames, bench, speed=5.0)
            data = await nmea.recv(10.0)
        finally:
            daemon.close()
            bench.close()
            nmea.close()
        return data

    data = asyncio.run(main())
    lines = data.split(b"\r\n")
    kinds = [ln[3:6] for ln in lines if ln]
    assert kinds == [b"GGA", b"GBS", b"RFE", b"RMC", b"GST"]  # no HDT: heading not calibrated
    pynmea2 = pytest.importorskip("pynmea2")
    gga = pynmea2.parse(lines[0].decode(), check=True)
    assert abs(gga.latitude - sim_run.datum[0]) < 0.001


def test_gps_auto_baud_finds_nmea(tmp_path, sim_run):
    async def main():
        bench = Bench(tmp_path, {**_datum(sim_run), "gps": {"baud": "auto"}})
        daemon = DaemonProcess(bench.config_path)
        try:
            await daemon.wait_notify("READY=1", timeout=15)
            r = Harness(bench, daemon)
            gps = sim_run.stream("gps")
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 20
            i = 0
            while True:  # a receiver talks continuously; the probe listens until it parses
                bench.gps.write(gps[i % len(gps)].payload + b"\r\n")
                i += 1
                st = await r.status()
                if st["ports"]["gps"]["decoded"]["used"] > 0:
                    break
                assert loop.time() < deadline, st["ports"]["gps"]
                await asyncio.sleep(0.05)
            assert st["ports"]["gps"]["state"] == "open"
            assert st["ports"]["gps"]["baud"] in (4800, 9600, 19200, 38400, 57600, 115200)
            assert daemon.terminate() == 0
        finally:
            daemon.close()
            bench.close()

    asyncio.run(main())

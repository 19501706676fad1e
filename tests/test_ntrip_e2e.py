"""RTK corrections end to end: a fake caster on loopback, the real daemon as a subprocess
on ptys, and what arrives on the GPS pty's device side read back byte for byte."""

from __future__ import annotations

import asyncio
import io
import os
import random

import pytest

from msd700d.commands import ctl
from msd700d.protocol.nmea_encode import gga
from msd700d.protocol.odom import encode_odom
from msd700d.protocol.rtcm3 import Rtcm3Framer, encode_frame
from msd700d.sim.devices.caster import FakeCaster
from msd700d.sim.hil import Bench, DaemonProcess, Harness
from msd700d.transport.pty import FakePty

pytestmark = pytest.mark.e2e

LAT, LON = -6.891523, 107.610712


def _frames(n: int, seed: int) -> list[bytes]:
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        number = rng.choice([1005, 1074, 1084, 1094, 1124, 1230])
        body = bytes([number >> 4, (number & 0xF) << 4]) + rng.randbytes(rng.randrange(4, 400))
        out.append(encode_frame(body))
    return out


async def _read_port(dev: FakePty, n: int, timeout: float = 10.0) -> bytes:
    """``n`` bytes the daemon wrote to the device, waiting on the pty master."""
    loop = asyncio.get_running_loop()
    buf = bytearray()
    async with asyncio.timeout(timeout):
        while len(buf) < n:
            ready = loop.create_future()
            loop.add_reader(dev.fileno(), lambda f=ready: f.done() or f.set_result(None))
            try:
                await ready
            finally:
                loop.remove_reader(dev.fileno())
            buf += dev.read(n - len(buf), timeout=0)
    return bytes(buf)


def _password(path, text: str) -> str:
    tmp = path.with_name(path.name + ".new")
    tmp.write_text(text + "\n")
    tmp.chmod(0o600)
    os.replace(tmp, path)  # a whole file at every read
    return str(path)


def _feed_robot(bench: Bench, n_odo: int, t0_ms: int) -> None:
    """One fix and a few odometry samples: enough for the daemon to have a pose."""
    bench.gps.write(gga(43200.0, LAT, LON, 1, 9, 0.9, 12.0, 0.0) + b"\r\n")
    for i in range(n_odo):
        bench.odo.write(encode_odom(t0_ms + 20 * i, 0.0, 0.0) + b"\r\n")


async def _start(tmp_path, caster: FakeCaster, password: str, **ntrip: object) -> Harness:
    keys = {
        "caster": caster.address,
        "mountpoint": "RTCM3",
        "user": "rover",
        "password_file": _password(tmp_path / "ntrip.password", password),
        "backoff_max_s": 0.2,
        **ntrip,
    }
    bench = Bench(tmp_path, {"ntrip": keys})
    daemon = DaemonProcess(bench.config_path)
    h = Harness(bench, daemon)
    ctl_client = await daemon.serving(bench.socket_path)
    await ctl_client.close()
    return h


def _close(h: Harness) -> None:
    h.daemon.close()
    h.bench.close()


async def test_v2_chunked_garbage_half_frame_drop_and_reconnect(tmp_path):
    caster = await FakeCaster(version=2, chunked=True).start()
    h = await _start(tmp_path, caster, "secret", gga_interval_s=0.2)
    try:
        await asyncio.wait_for(caster.connected.wait(), 10)
        first, second = _frames(20, 1), _frames(10, 2)
        html = b"<html><body><h1>\xd3 Caster busy</h1></body></html>\r\n"
        bad = bytearray(first[5])
        bad[10] ^= 0x01
        stream = html + b"".join(first[:10]) + bytes(bad) + b"\x00\xff" + b"".join(first[10:])
        for i in range(0, len(stream), 300):  # chunks that cut frames anywhere
            caster.send(stream[i : i + 300])
        want = b"".join(first)
        assert await _read_port(h.bench.gps, len(want)) == want

        # Half a frame, then the caster hangs up: the half never reaches the receiver.
        before = (await h.status())["ntrip"]["bytes"]
        caster.send(second[0][:40])
        await h.wait_status(lambda s: s["ntrip"]["bytes"] == before + 40)
        caster.drop()
        await h.wait_status(lambda s: s["ntrip"]["connects"] >= 2)
        await asyncio.wait_for(caster.connected.wait(), 10)
        caster.send(b"".join(second[1:]))
        want = b"".join(second[1:])
        assert await _read_port(h.bench.gps, len(want)) == want

        st = await h.wait_status(lambda s: s["ntrip"]["frames"] == 29)
        n = st["ntrip"]
        assert n["state"] == "streaming" and n["protocol"] == "v2" and n["http_status"] == 200
        assert n["forwarded_frames"] == 29 and n["dropped_frames"] == 0
        assert n["crc_errors"] >= 1 and n["torn_bytes"] == 40
        assert n["garbage_bytes"] == len(html) + len(bad) + 2
        assert n["last_error"] == "the caster closed the connection"
        assert n["last_correction_age_s"] is not None and n["last_correction_age_s"] < 10
        assert st["ports"]["gps"]["state"] == "open"

        # The fused position goes up as GGA once the daemon has one.
        _feed_robot(h.bench, 10, 1000)
        await caster.wait_for(lambda: any(b"GGA" in g and b",0653." in g for g in caster.gga))

        out = io.StringIO()
        rc = await asyncio.to_thread(ctl.main, ["-s", str(h.bench.socket_path), "status"], out)
        assert rc == 0
        text = out.getvalue()
        assert f"ntrip     streaming from {caster.address}/RTCM3 (v2)" in text
        assert "29 frames" in text and "last error: the caster closed the connection" in text
    finally:
        _close(h)
        await caster.close()


async def test_v1_wrong_password_then_fixed_and_a_flood_is_bounded(tmp_path):
    caster = await FakeCaster(version=1).start()
    h = await _start(tmp_path, caster, "wrong", gga_interval_s=0.0)
    try:
        await caster.wait_for(lambda: sum(r.answer == "401" for r in caster.requests) >= 3)
        st = await h.wait_status(lambda s: s["ntrip"]["state"] == "error")
        assert st["ntrip"]["http_status"] == 401
        assert "HTTP 401" in st["ntrip"]["last_error"] and "password" in st["ntrip"]["last_error"]
        assert h.daemon.log_text().count("ntrip: no corrections") == 1  # not one per retry
        # The daemon keeps fusing meanwhile.
        _feed_robot(h.bench, 10, 1000)
        await h.wait_poses(5)

        _password(tmp_path / "ntrip.password", "secret")  # read again at the next connect
        await asyncio.wait_for(caster.connected.wait(), 10)
        frames = _frames(15, 3)
        caster.send(b"".join(frames))
        want = b"".join(frames)
        assert await _read_port(h.bench.gps, len(want)) == want
        st = await h.wait_status(lambda s: s["ntrip"]["frames"] == 15)
        assert st["ntrip"]["protocol"] == "v1" and st["ntrip"]["state"] == "streaming"
        assert st["ntrip"]["garbage_bytes"] == 0

        # Flood: nobody reads the receiver side, the caster sends far more than the line
        # carries. Frames are dropped whole and counted; the filter keeps publishing.
        pool = _frames(100, 4)  # ~20 kB a round, until the port's buffers are full
        flood: list[bytes] = []
        n_poses = len(h.collect())
        t_ms = 2000
        async with asyncio.timeout(30):
            while True:
                flood += pool
                caster.send(b"".join(pool))
                for _ in range(5):
                    h.bench.odo.write(encode_odom(t_ms, 0.0, 0.0) + b"\r\n")
                    t_ms += 20
                sent = 15 + len(flood)
                st = await h.wait_status(
                    lambda s, n=sent: s["ntrip"]["frames"] == n or s["ntrip"]["dropped_frames"] > 0
                )
                if st["ntrip"]["dropped_frames"] > 0:
                    break
        await h.wait_poses(n_poses + 5)
        assert st["queue_depth"] < 100
        # What did reach the port is whole frames of the flood, in order, nothing else.
        rest = b""
        while chunk := h.bench.gps.read(timeout=0.5):
            rest += chunk
        framer = Rtcm3Framer()
        got = framer.feed(rest)
        assert framer.counts["garbage_bytes"] == 0 and framer.pending == 0
        assert 0 < len(got) < len(flood)
        it = iter(flood)
        assert all(any(f == g for f in it) for g in got)  # a subsequence, frames whole
    finally:
        _close(h)
        await caster.close()

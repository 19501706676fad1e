"""The fused NMEA through a real gpsd, as every gpsd client sees it.

The real daemon drives a simulated run (calibration included) with ``nmea_udp`` aimed
at our own gpsd instance (Debian's gpsd reads NMEA from UDP); its JSON socket gives the
reports. Skipped, with the reason, only where gpsd is not installed.
"""

from __future__ import annotations

import asyncio
import json
import math
import shutil
import socket
import subprocess
from collections import Counter

import pytest

from msd700d.protocol.pose_json import decode_pose
from msd700d.sim import presets, simulate
from msd700d.sim.hil import Bench, DaemonProcess, Harness

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.skipif(shutil.which("gpsd") is None, reason="gpsd not installed"),
]


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Gpsd:
    """Our own gpsd on free ports: NMEA in on UDP, JSON reports out on TCP."""

    def __init__(self, root) -> None:
        self.udp_port = _free_port(socket.SOCK_DGRAM)
        self.json_port = _free_port(socket.SOCK_STREAM)
        self.proc = subprocess.Popen(
            [
                "gpsd",
                "-N",
                "-n",
                "-S",
                str(self.json_port),
                "-F",
                str(root / "gpsd.sock"),
                f"udp://127.0.0.1:{self.udp_port}",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        self.reports: list[dict] = []

    async def watch(self, timeout: float = 10.0) -> asyncio.StreamReader:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            try:
                reader, writer = await asyncio.open_connection("127.0.0.1", self.json_port)
                break
            except OSError:
                if loop.time() > deadline or self.proc.poll() is not None:
                    raise
                await asyncio.sleep(0.05)
        writer.write(b'?WATCH={"enable":true,"json":true};\n')
        await writer.drain()
        self._writer = writer
        return reader

    async def collect(self, reader: asyncio.StreamReader, stop: asyncio.Event) -> None:
        while not stop.is_set():
            try:
                line = await asyncio.wait_for(reader.readline(), 0.2)
            except TimeoutError:
                continue
            if not line:
                return
            self.reports.append(json.loads(line))

    def of(self, cls: str) -> list[dict]:
        return [r for r in self.reports if r["class"] == cls]

    def close(self) -> None:
        if getattr(self, "_writer", None) is not None:
            self._writer.close()
        self.proc.terminate()
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
async def gpsd(tmp_path):
    g = Gpsd(tmp_path)
    yield g
    g.close()


async def test_gpsd_sees_one_fused_report_per_epoch(tmp_path, gpsd):
    run = simulate(presets.nominal(seed=5, duration_s=75))
    bench = Bench(
        tmp_path / "bench",
        {"datum": run.datum_section(), "output": {"nmea_udp": [f"127.0.0.1:{gpsd.udp_port}"]}},
    )
    daemon = DaemonProcess(bench.config_path)
    stop = asyncio.Event()
    try:
        reader = await gpsd.watch()
        rx = asyncio.create_task(gpsd.collect(reader, stop))
        await daemon.wait_notify("READY=1", timeout=15)
        harness = Harness(bench, daemon)
        st = await harness.drive(run.frames)
        sent = st["outputs"]["nmea_udp"]["sent"]
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 10.0
        while len(gpsd.of("TPV")) < sent and loop.time() < deadline:
            await asyncio.sleep(0.05)
        poses = [decode_pose(p) for p in harness.collect()]
    finally:
        stop.set()
        daemon.close()
        bench.close()
    await rx

    tpv = [r for r in gpsd.of("TPV") if "time" in r]
    assert st["estimator"]["calibrated"] is True and sent > 100
    # One report per fused epoch: every datagram a TPV, no time twice.
    # (gpsd's first report has no time: it dates GGA's time only after an RMC.)
    assert len({r["time"] for r in tpv}) == len(tpv) >= len(gpsd.of("TPV")) - 1
    assert sent - 2 <= len(tpv) <= sent
    # The receiver's date from its first RMC on (the first epoch has the system's).
    assert len({r["time"][:10] for r in tpv[3:]}) == 1
    # Flat ground: the smoothed height barely moves (the raw fixes' made 8.7 m/s).
    climbs = [abs(r["climb"]) for r in tpv if "climb" in r]
    assert len(climbs) > 0.9 * len(tpv) and max(climbs[20:]) < 0.3
    # gpsd's error estimates are the fused covariance's, matched to the pose by position.
    # (Only positions no other pose shares: standing still, many poses have the same.)
    keys = Counter((round(p["lat"], 7), round(p["lon"], 7)) for p in poses)
    by_pos = {(round(p["lat"], 7), round(p["lon"], 7)): p for p in poses}
    by_pos = {k: p for k, p in by_pos.items() if keys[k] == 1}
    matched = 0
    for r in tpv:
        p = by_pos.get((round(r["lat"], 7), round(r["lon"], 7)))
        if p is None:
            continue
        matched += 1
        sig_e, sig_n = math.sqrt(p["cov"][0]), math.sqrt(p["cov"][4])
        assert r["epx"] == pytest.approx(sig_e, abs=2e-3)
        assert r["epy"] == pytest.approx(sig_n, abs=2e-3)
        assert r["eph"] == pytest.approx(math.hypot(sig_e, sig_n), abs=2e-3)
    assert matched > 0.5 * len(tpv)
    # After calibration every report carries the fused track and speed (track appears
    # with the calibration and never goes again), and ATT the HDT.
    first = next(i for i, r in enumerate(tpv) if "track" in r)
    after = tpv[first:]
    cal_t = next(p["t"] for p in poses if p["calibrated"])
    n_cal = sum(1 for p in poses if p["t"] >= cal_t)
    assert len(after) > 30 and abs(len(after) / len(tpv) - n_cal / len(poses)) < 0.05
    missing = [r for r in after if "track" not in r or "speed" not in r]
    assert not missing, missing[:3]
    att = gpsd.of("ATT")
    assert len(att) >= len(after) - 1 and all(0 <= a["heading"] < 360 for a in att)

"""tools/playlog.py: a raw log played onto fake serial ports (real ptys, a real process)."""

import asyncio
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import eventually_blocking

from msd700d.messages import Frame
from msd700d.protocol.rosserial import encode_frame
from msd700d.recording.rawlog import HEADER, format_line
from msd700d.sim import presets, simulate, write_log
from msd700d.sim.hil import Bench, DaemonProcess, Harness

TOOL = Path(__file__).resolve().parents[1] / "tools" / "playlog.py"


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 10.0) -> None:
    def appeared() -> bool:
        assert proc.poll() is None, proc.stderr.read()
        return path.exists()

    eventually_blocking(appeared, timeout, f"{path} to appear")


def _read(fd: int, n: int, timeout: float = 10.0) -> bytes:
    buf = b""
    deadline = time.monotonic() + timeout
    while len(buf) < n and time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], max(deadline - time.monotonic(), 0))
        if ready:
            buf += os.read(fd, 65536)
    return buf


def test_plays_nmea_lines_and_raw_rosserial_frames(tmp_path):
    gga = b"$GPGGA,120000.00,0654.0000,S,10736.0000,E,1,09,1.0,700.0,M,0.0,M,,*62"
    frames = [encode_frame(125, bytes([i]) * 88) for i in range(5)]
    log = tmp_path / "run.log"
    lines = [Frame(1.0, "gps", gga), Frame(1.1, "ctl", b'{"cmd": "calibrate", "step": "a"}')]
    lines += [Frame(1.2 + 0.05 * i, "odo", f) for i, f in enumerate(frames)]
    log.write_bytes(HEADER + b"".join(format_line(f) for f in lines))
    gps, odo = tmp_path / "gps0", tmp_path / "odo0"
    proc = subprocess.Popen(
        [
            sys.executable,
            str(TOOL),
            str(log),
            "--gps",
            str(gps),
            "--odo",
            str(odo),
            "--rosserial",
            "--speed",
            "20",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for(odo, proc)
        fds = [os.open(p, os.O_RDONLY | os.O_NOCTTY) for p in (gps, odo)]
        got_gps = _read(fds[0], len(gga) + 2)
        want_odo = b"".join(frames)
        got_odo = _read(fds[1], len(want_odo))
        assert got_gps == gga + b"\r\n"
        assert got_odo == want_odo  # binary frames exactly, no line ends added
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        err = proc.stderr.read()
        assert "'gps': 1" in err and "'odo': 5" in err and "'ctl': 1" in err, err
        for fd in fds:
            os.close(fd)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not gps.exists() and not odo.exists()  # the ports went away with it


def test_a_missing_log_is_a_clear_error(tmp_path):
    r = subprocess.run(
        [sys.executable, str(TOOL), str(tmp_path / "none.log"), "--gps", str(tmp_path / "g")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 2 and "none.log" in r.stderr


@pytest.mark.e2e
async def test_a_daemon_on_the_played_ports_fuses_and_calibrates(tmp_path):
    """Hardware in the loop without hardware: the real daemon reads the ports the tool
    plays a simulated drive onto, and the log's calibration commands reach it."""
    run = simulate(presets.nominal(seed=5, duration_s=75))
    log = tmp_path / "run.log"
    write_log(run, log)
    bench = Bench(tmp_path / "bench", {"datum": run.datum_section()})
    bench.gps.unplug()  # the tool publishes the ports at these paths
    bench.odo.unplug()
    daemon = DaemonProcess(bench.config_path)
    proc = None
    try:
        await daemon.wait_notify("READY=1", timeout=15)
        cmd = [sys.executable, str(TOOL), str(log), "--gps", str(bench.gps.link)]
        cmd += ["--odo", str(bench.odo.link), "--control", str(bench.socket_path)]
        proc = subprocess.Popen([*cmd, "--speed", "10", "--exit"], stderr=subprocess.PIPE)
        n_odo = len(run.stream("odo"))
        h = Harness(bench, daemon)
        st = await h.wait_status(lambda s: s["ports"]["odo"]["frames"] >= n_odo, timeout=60)
        assert st["ports"]["gps"]["frames"] == len(run.stream("gps"))
        assert st["estimator"]["calibrated"] is True
        assert await asyncio.to_thread(proc.wait, 30) == 0
        err = proc.stderr.read()
        assert b"control commands accepted: 4 of 4" in err and b"bytes dropped" in err
        assert daemon.terminate() == 0
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        daemon.close()
        bench.close()

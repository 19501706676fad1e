"""`msd700ctl calibrate guided` walks an operator through A → B against the real daemon,
and fused NMEA reaches a serial port (a pty) as well as UDP."""

import asyncio
import os
import subprocess
import sys
import threading

import pytest

from msd700d.sim import presets, simulate
from msd700d.sim.hil import Bench, DaemonProcess, play

pytestmark = pytest.mark.e2e


def test_guided_calibration(tmp_path):
    run = simulate(presets.nominal(seed=8, duration_s=70))
    # The operator's part: the sim's own ctl frames are dropped, guided sends them instead.
    frames = [f for f in run.frames if f.stream != "ctl"]
    cal = run.calibration

    async def main():
        bench = Bench(tmp_path, {"datum": run.datum_section()})
        daemon = DaemonProcess(bench.config_path)
        try:
            ctl = await daemon.serving(bench.socket_path)
            rfd, wfd = os.pipe()
            proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "msd700d.commands.ctl",
                    "--socket",
                    str(bench.socket_path),
                    "calibrate",
                    "guided",
                ],
                stdin=rfd,
                stdout=subprocess.PIPE,
                text=True,
            )
            os.close(rfd)
            lines: list[str] = []
            reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
            reader.start()
            # Press Enter at the moments an operator would: at A, leaving A, at B, finish.
            presses = iter([cal["a"], cal["move"], cal["b"], cal["finish"]])
            next_press = next(presses)

            def on_tick(t):
                nonlocal next_press
                while next_press is not None and t >= next_press:
                    try:
                        os.write(wfd, b"\n")
                    except BrokenPipeError:
                        raise AssertionError("".join(lines)) from None
                    next_press = next(presses, None)

            speed = 6.0
            await play(frames, bench, speed=speed, on_tick=on_tick)
            rc = await asyncio.to_thread(proc.wait, 20)
            os.close(wfd)
            reader.join(5)
            st = await ctl.request({"cmd": "status"})
            await ctl.close()
            return rc, lines, st
        finally:
            daemon.close()
            bench.close()

    rc, lines, st = asyncio.run(main())
    text = "".join(lines)
    assert rc == 0, text
    assert "Park the robot at A" in text and "fixes at A:" in text and "driven" in text
    assert "Calibrated: heading" in text
    assert st["estimator"]["calibrated"] is True
    result = st["estimator"]["calibration"]["result"]
    assert result["n_a"] >= 5 and result["n_b"] >= 5 and result["baseline_m"] > 10


def test_fused_nmea_on_a_serial_port(tmp_path):
    from msd700d.transport.pty import FakePty

    run = simulate(presets.nominal(seed=9, duration_s=30))
    out_pty = FakePty(tmp_path / "nmea_out")

    async def main():
        bench = Bench(
            tmp_path,
            {
                "datum": run.datum_section(),
                "output": {"nmea_serial": str(out_pty.link), "nmea_rate_hz": 5.0},
            },
        )
        daemon = DaemonProcess(bench.config_path)
        try:
            await (await daemon.serving(bench.socket_path)).close()
            frames = [f for f in run.frames if f.stream != "ctl"]
            await play(frames[:400], bench, speed=4.0)
            return await asyncio.to_thread(out_pty.read_until, b"GST", 10.0)
        finally:
            daemon.close()
            bench.close()

    data = asyncio.run(main())
    out_pty.close()
    assert b"$GPGGA," in data and b"$GPRMC," in data and b"$GPGST," in data, data[:300]

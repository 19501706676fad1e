"""tools/faults.py in its short form (CI): every fault once against the real daemon.

The run itself checks and reports; this asserts its verdict from the JSON it writes:
0 crashes, 0 unaccounted frames (the daemon's per-port tallies equal the runner's mirror
of what it wrote while the port was open, and used + ignored + rejected == frames), the
surviving raw logs replay, and every checkpoint passed. About 35 s here; bounded at 3 min.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]


def test_fault_injection_short(tmp_path: Path) -> None:
    out = tmp_path / "faults.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "faults.py"), "--short", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert out.exists(), r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads(out.read_text())
    report = r.stdout[-4000:]
    assert res["crashes"] == 0, report
    assert res["unaccounted"] == 0, report
    assert res["replay_ok"] is True, report
    assert res["problems"] == [], report
    assert res["checkpoints"] >= 5, report
    faults = res["faults"]
    for name in (
        "unplug/replug gps",
        "unplug/replug odo",
        "unplug/replug both",
        "GPS at the wrong baud (auto re-probe)",
        "SIGSTOP past the watchdog, SIGCONT",
        "motor controller restart + 3 s pause",
        "SIGKILL while recording",
        "1 MB line (odo)",
        "random-byte burst (gps)",
    ):
        assert faults[name]["injected"] >= 1, (name, report)
    for name, f in faults.items():
        if f["recovery_max_s"] is not None:
            assert f["recovery_max_s"] < 30.0, (name, report)
    assert r.returncode == 0, report


# --- regression: auto baud re-probes when valid data stops (found by the fault design) ----


@pytest.mark.parametrize("fed", [False, True], ids=["chunks", "feed"])
async def test_auto_baud_reprobes_when_the_device_changes_rate_without_an_unplug(
    tmp_path: Path, fed: bool
) -> None:
    """A receiver on a fixed UART (never unplugged) that resets to another rate: the
    port must notice (data keeps coming, none valid) and probe again. Silence must not.
    The same whether the port's chunks are iterated or fed to a callback."""
    import asyncio
    import contextlib

    from msd700d.protocol.nmea import looks_like_nmea
    from msd700d.transport.pty import FakePty
    from msd700d.transport.serial import SerialPort

    good = b"$GPTXT,01,01,02,hello*2F\r\n"
    assert looks_like_nmea(good)
    states: list[str] = []
    got = bytearray()
    with FakePty(tmp_path / "gps") as fake:
        port = SerialPort(
            str(tmp_path / "gps"),
            "auto",
            on_state=lambda _o, n: states.append(n),
            probe=looks_like_nmea,
            bauds=(9600, 115200),
            probe_timeout=0.2,
            reprobe_after=0.5,
            backoff_initial=0.005,
            backoff_max=0.05,
        )
        mode = {"data": good}

        async def feed() -> None:
            while True:
                if mode["data"]:
                    fake.write(mode["data"])
                await asyncio.sleep(0.01)

        async def consume() -> None:
            if fed:
                await port.feed(got.extend)
                return
            async for chunk in port.chunks():
                got.extend(chunk)

        async def until(pred, timeout: float = 10.0) -> None:
            async with asyncio.timeout(timeout):
                while not pred():
                    await asyncio.sleep(0.01)

        feeder = asyncio.create_task(feed())
        reader = asyncio.create_task(consume())
        try:
            await until(lambda: states[-1:] == ["open"])
            # Silence for longer than reprobe_after: still open, no re-probe.
            mode["data"] = b""
            await asyncio.sleep(1.6)
            assert states[-1] == "open" and port.counters.reprobes == 0
            # Garbage keeps arriving: after reprobe_after it probes again...
            mode["data"] = b"\xf0\x00\x8e\xfe\x13" * 20
            await until(lambda: "probing" in states[2:])
            assert port.counters.reprobes == 1
            # ...and opens again once valid NMEA is back.
            mode["data"] = good
            n = len(states)
            await until(lambda: states[n:].count("open") >= 1)
            mark = len(got)
            await until(lambda: good in got[mark:])
        finally:
            feeder.cancel()
            port.close()
            with contextlib.suppress(asyncio.CancelledError):
                await feeder
            await asyncio.wait_for(reader, 5)

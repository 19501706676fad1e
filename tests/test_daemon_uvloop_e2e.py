"""The daemon on uvloop (``[daemon] event_loop = "uvloop"``): the same poses, the same
recording, the same recovery from an unplugged port as on asyncio's own loop."""

from __future__ import annotations

import io
import time

import pytest

from msd700d import config
from msd700d.commands.replay import replay_file
from msd700d.sim import presets, simulate
from msd700d.sim.hil import Bench, DaemonProcess, Harness

pytest.importorskip("uvloop")
pytestmark = pytest.mark.e2e


async def test_uvloop_daemon_poses_replay_and_unplug(tmp_path):
    run = simulate(presets.nominal(seed=7, duration_s=20))
    bench = Bench(
        tmp_path,
        {
            "datum": run.datum_section(),
            "record": {"dir": str(tmp_path / "logs")},
            "daemon": {"event_loop": "uvloop"},
        },
    )
    daemon = DaemonProcess(bench.config_path, watchdog_s=1.0)
    h = Harness(bench, daemon)
    try:
        await daemon.wait_notify("READY=1", timeout=15)
        st = await h.drive(run.frames)
        assert st["event_loop"] == "uvloop"
        n_odo = len(run.stream("odo"))
        before = st["estimator"]["counters"].get("odometry_before_first_fix", 0)
        poses = await h.wait_poses(n_odo - before)
        assert len(poses) == n_odo - before  # one pose per odometry sample

        # A hung-up pty is seen as such and the port comes back.
        bench.odo.unplug()
        await h.wait_status(lambda s: s["ports"]["odo"]["state"] != "open")
        bench.odo.replug()
        st = await h.wait_status(lambda s: s["ports"]["odo"]["state"] == "open")
        assert st["ports"]["odo"]["link"]["reconnects"] >= 1

        t0 = time.monotonic()
        assert daemon.terminate() == 0
        assert time.monotonic() - t0 < 2.0
        (log,) = sorted((tmp_path / "logs").glob("msd700d-*.log"))
        out = io.BytesIO()
        replay_file(str(log), config.load(bench.config_path), out)
        assert out.getvalue().splitlines() == poses  # the recording replays byte for byte
    finally:
        daemon.close()
        bench.close()

"""The daemon (in this process, on real ptys and sockets) survives what its ports
survive: a decoder that raises on a line inside the read callback, and an unexpected
error that ends a port's link. Each is counted and said in the log and the status; the
daemon keeps reading, estimating and running (the faults e2e run would fail on either
as a "Traceback"/"task failed", so this pins the behaviour down where it is cheap)."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
from conftest import break_next_link, eventually

from msd700d import config
from msd700d.protocol.odom import encode_odom
from msd700d.service.daemon import Daemon
from msd700d.sim.hil import Bench

TIMEOUT = 10.0


async def test_a_decoder_bug_and_a_port_fault_leave_the_daemon_running(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bench = Bench(tmp_path)
    daemon = Daemon(config.load(bench.config_path))
    odo: Any = daemon.sources["odo"]
    decode = odo.decode

    def buggy_decode(t: float, line: bytes) -> Any:
        if line == b"BUG":
            raise ZeroDivisionError("a decoder bug")
        return decode(t, line)

    odo.decode = buggy_decode
    tally = daemon.pipeline.decoders.odo.tally
    run = asyncio.create_task(daemon.run())
    try:
        await eventually(lambda: odo.state == "open", TIMEOUT, "odo open")
        bench.odo.write(encode_odom(1000, 0.5, 0.5) + b"\r\n")
        await eventually(lambda: tally["used"] == 1, TIMEOUT, "first line decoded")

        # 1. The decoder raises inside the read callback: that line is lost, counted.
        bench.odo.write(b"BUG\r\n")
        key = "internal_error:input:odo"
        await eventually(lambda: daemon.counts[key] == 1, TIMEOUT, "handler error counted")
        bench.odo.write(encode_odom(1020, 0.5, 0.5) + b"\r\n")
        await eventually(lambda: tally["used"] == 2, TIMEOUT, "reading goes on")
        assert daemon.status()["internal_errors"] == {key: 1}

        # 2. An error no device raises ends the link (next open): the port reopens.
        calls = break_next_link(monkeypatch, KeyError("a bug in the port"))
        bench.odo.unplug(remove_link=False)
        bench.odo.replug()
        counters = odo.port.counters
        await eventually(lambda: counters.faults == 1, TIMEOUT, "fault counted")
        await eventually(lambda: odo.state == "open" and calls.n >= 2, TIMEOUT, "reopened")
        bench.odo.write(encode_odom(1040, 0.5, 0.5) + b"\r\n")
        await eventually(lambda: tally["used"] == 3, TIMEOUT, "reading after the fault")
        link = daemon.status()["ports"]["odo"]["link"]
        assert link["faults"] == 1 and link["handler_errors"] == 1
        assert "KeyError" in daemon.status()["ports"]["odo"]["last_error"]
        assert not run.done()
    finally:
        daemon.request_stop()
        rc = await asyncio.wait_for(run, TIMEOUT)
        bench.close()
    assert rc == 0  # no task failed


async def test_heading_events_are_logged_and_a_tick_bug_is_counted(tmp_path: Path) -> None:
    """The once-a-second bookkeeping on the EKF task logs each heading event (a reset in
    the field once ended the EKF task: the log call itself raised), and a bug in that
    bookkeeping is counted like a message's, never the end of the task."""
    import io
    import json

    from msd700d.service import logs

    stream = io.StringIO()
    logs.configure("info", "json", stream)
    bench = Bench(tmp_path)
    daemon = Daemon(config.load(bench.config_path))
    est = daemon.pipeline.estimator
    run = asyncio.create_task(daemon.run())
    try:
        odo: Any = daemon.sources["odo"]
        await eventually(lambda: odo.state == "open", TIMEOUT, "odo open")
        est._heading_event("heading reset from the course: 40.0° → 2.0°")
        await eventually(lambda: daemon._heading_logged == 1, TIMEOUT, "event logged")
        lines = [json.loads(x) for x in stream.getvalue().splitlines() if x.startswith("{")]
        said = [x for x in lines if x.get("event") == "heading"]
        assert said and said[0]["what"].startswith("heading reset from the course")

        def broken() -> Any:
            raise RuntimeError("a bug in the warnings")

        est.take_warnings = broken  # type: ignore[method-assign]
        key = "internal_error:_Tick"
        await eventually(lambda: daemon.counts[key] >= 1, TIMEOUT, "tick bug counted")
        tally = daemon.pipeline.decoders.odo.tally
        bench.odo.write(encode_odom(1000, 0.5, 0.5) + b"\r\n")
        await eventually(lambda: tally["used"] == 1, TIMEOUT, "the EKF task goes on")
        assert not run.done()
    finally:
        daemon.request_stop()
        rc = await asyncio.wait_for(run, TIMEOUT)
        bench.close()
        logs.configure()
    assert rc == 0

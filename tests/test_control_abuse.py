"""Control-socket abuse against the real daemon: it keeps serving, its memory stays bounded.

While a well-behaved client asks for ``status`` every 20 ms and times each reply, other
clients send 1000 malformed requests (random bytes, broken JSON, wrong types, huge
numbers, deep nesting), hold 50 connections open, pipeline requests without ever reading
the replies, and send a 1 MB line. Asserted: every malformed request gets an error reply
(or, for the overlong line and the non-reader, a closed connection), the daemon is
unaffected (alive, no internal errors, odometry still turned into poses), the
well-behaved client's p99 stays under a generous bound for loaded CI, and VmRSS grows by
less than 30 MB. The real figures are printed (``pytest -s``) and kept in
docs/reliability.md.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import random
import socket
import time
from pathlib import Path

import pytest

from msd700d.protocol.nmea_encode import gga
from msd700d.protocol.odom import encode_odom
from msd700d.sim.hil import Bench, ControlClient, DaemonProcess

pytestmark = pytest.mark.e2e

P99_BOUND_S = 0.5  # what the test asserts; the target (50 ms) is reported, not asserted
RSS_GROWTH_BOUND_MB = 30.0


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def malformed(rng: random.Random, n: int) -> list[bytes]:
    """``n`` bad request lines (each ends with a newline, none over 64 KiB)."""
    makers = [
        lambda: bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 200))).replace(b"\n", b""),
        lambda: b'{"cmd": "status"'[: rng.randint(1, 15)],
        lambda: (
            b'{"cmd": ' + rng.choice([b"1", b"null", b"[]", b"{}", b"true", b'"STATUS"']) + b"}"
        ),
        lambda: (
            b'{"cmd": "set_heading", "deg": '
            + rng.choice(
                [
                    b'"90"',
                    b"1e999",
                    b"-1e999",
                    b"NaN",
                    b"Infinity",
                    b"null",
                    b"[1]",
                    b"true",
                    b"9" * 5000,
                    b"1" + b"0" * 400,
                ]
            )
            + b"}"
        ),
        lambda: (
            b'{"cmd": "calibrate", "step": ' + rng.choice([b"1", b'"c"', b"{}", b"null"]) + b"}"
        ),
        lambda: b"[" * rng.randint(1000, 60000),
        lambda: b'{"a":' * rng.randint(1000, 10000),
        lambda: json.dumps({"cmd": "status", "extra": list(range(rng.randint(1, 50)))}).encode(),
        lambda: rng.choice([b"[]", b"1", b'"status"', b"null", b"{}", b"\xef\xbb\xbf{}"]),
        lambda: b'{"cmd": "reset", "cmd": 5}',
        lambda: b'{"cmd": "' + b"x" * rng.randint(100, 30000) + b'"}',
    ]
    return [rng.choice(makers)().replace(b"\n", b" ") + b"\n" for _ in range(n)]


def _control_fds(pid: int) -> int:
    """Unix stream sockets the daemon holds (control clients and its listener)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        with contextlib.suppress(OSError):
            t = os.readlink(f"/proc/{pid}/fd/{fd}")
            if t.startswith("socket:["):
                inodes.add(t[8:-1])
    n = 0
    for line in Path(f"/proc/{pid}/net/unix").read_text().splitlines()[1:]:
        f = line.split()
        if f[6] in inodes and f[4] == "0001":  # SOCK_STREAM
            n += 1
    return n


def _overlong(path: Path) -> tuple[bytes, bytes]:
    """Send a 1 MB line; the daemon replies with an error and closes mid-send."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(10)
        s.connect(str(path))
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            s.sendall(b"x" * (1 << 20) + b"\n")
        # The error reply, then EOF; or a reset, when the close finds the rest of our line
        # unread (AF_UNIX reports that as ECONNRESET, which can beat the reply).
        try:
            f = s.makefile("rb")
            return f.readline(), f.read()
        except ConnectionResetError:
            return b"", b""


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q / 100 * (len(s) - 1)))]


async def test_control_socket_abuse(tmp_path) -> None:
    async with asyncio.timeout(90):  # never hang the suite, whatever the daemon does
        await _abuse(tmp_path)


async def _abuse(tmp_path: Path) -> None:
    bench = Bench(tmp_path, {"datum": {"lat": 52.0, "lon": 5.0, "alt": 0.0}})
    daemon = DaemonProcess(bench.config_path)
    latencies: dict[str, list[float]] = {}
    phase = "baseline"
    probing = True
    try:
        await daemon.wait_notify("READY=1", timeout=15)
        pid = daemon.proc.pid
        probe = await ControlClient.connect(bench.socket_path)
        await probe.wait_ports_open()
        bench.gps.write(gga(43200.0, 52.0, 5.0, 1, 9, 0.8, 0.0) + b"\r\n")
        rss0 = _rss_mb(pid)
        fds0 = _control_fds(pid)

        async def probe_loop() -> None:
            while probing:
                t0 = time.perf_counter()
                reply = await probe.request({"cmd": "status"}, timeout=10)
                latencies.setdefault(phase, []).append(time.perf_counter() - t0)
                assert reply["ok"] is True
                await asyncio.sleep(0.02)

        odo_sent = 0

        async def odometry() -> None:
            # The EKF keeps working through all of it: odometry in, poses out.
            nonlocal odo_sent
            while probing:
                bench.odo.write(encode_odom(1000 + 20 * odo_sent, 0.2, 0.2) + b"\r\n")
                odo_sent += 1
                await asyncio.sleep(0.02)

        tasks = [asyncio.create_task(probe_loop()), asyncio.create_task(odometry())]
        await asyncio.sleep(1.0)

        # 1000 malformed requests over 10 connections, each one answered with an error.
        phase = "malformed"
        rng = random.Random(7)
        bad = malformed(rng, 1000)
        errors = 0

        async def send_bad(lines: list[bytes]) -> int:
            c = await ControlClient.connect(bench.socket_path)
            n = 0
            try:
                for line in lines:
                    reply = await c.request(line, timeout=10)
                    assert reply["ok"] is False and reply["error"], (line[:80], reply)
                    n += 1
            finally:
                await c.close()
            return n

        errors = sum(await asyncio.gather(*(send_bad(bad[i::10]) for i in range(10))))
        assert errors == 1000

        # 50 clients holding their connections open, each served once.
        phase = "50 clients open"
        holders = [await ControlClient.connect(bench.socket_path) for _ in range(50)]
        replies = await asyncio.gather(*(h.request({"cmd": "status"}) for h in holders))
        assert all(r["ok"] for r in replies)

        # A client pipelining requests and never reading a reply.
        phase = "non-reader"
        _r, w = await asyncio.open_unix_connection(str(bench.socket_path))
        with contextlib.suppress(ConnectionError):
            for _ in range(400):
                w.write(b'{"cmd": "status"}\n' * 50)
                await w.drain()
        # Dropped at once (aborted), not kept open waiting to flush replies nobody reads:
        # the daemon holds exactly the probe's and the 50 holders' sockets.
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 10
        while _control_fds(pid) != fds0 + 50:
            assert loop.time() < deadline, (_control_fds(pid), fds0)
            await asyncio.sleep(0.05)

        # A 1 MB line without a newline, then one with.
        phase = "1 MB line"
        reply_line, rest = await asyncio.to_thread(_overlong, bench.socket_path)
        assert reply_line == b"" or json.loads(reply_line)["ok"] is False
        assert rest == b""  # then closed
        await asyncio.sleep(1.0)

        phase = "after"
        for h in holders:
            await h.close()
        w.close()
        await asyncio.sleep(1.0)
        probing = False
        await asyncio.gather(*tasks)
        st = await probe.request({"cmd": "status"})
        rss1 = _rss_mb(pid)
        await probe.close()
        assert daemon.proc.poll() is None
        assert st["internal_errors"] == {}
        ctl = st["control"]
        assert ctl.get("errors", 0) >= 1000
        assert ctl.get("closed:overlong", 0) >= 1
        assert ctl.get("closed:not_reading", 0) + ctl.get("closed:error", 0) >= 1
        assert st["ports"]["odo"]["decoded"]["used"] >= odo_sent - 5
        assert daemon.terminate() == 0
    finally:
        probing = False
        daemon.close()
        bench.close()
    report = {
        name: (len(v), _pct(v, 50) * 1e3, _pct(v, 99) * 1e3, max(v) * 1e3)
        for name, v in latencies.items()
    }
    print(f"\ncontrol abuse: VmRSS {rss0:.1f} -> {rss1:.1f} MB; status latency (ms):")
    for name, (n, p50, p99, mx) in report.items():
        print(f"  {name:16s} n={n:4d} p50 {p50:6.2f} p99 {p99:6.2f} max {mx:6.2f}")
    every = [x for v in latencies.values() for x in v]
    assert _pct(every, 99) < P99_BOUND_S, report
    assert rss1 - rss0 < RSS_GROWTH_BOUND_MB
    assert os.environ.get("MSD700D_ABUSE_STRICT") is None or _pct(every, 99) < 0.05, report


async def test_sigterm_with_clients_connected_is_clean(tmp_path) -> None:
    """Regression: stopping with clients connected used to cancel their handler tasks,
    and asyncio logged a CancelledError traceback per client into the journal."""
    bench = Bench(tmp_path)
    daemon = DaemonProcess(bench.config_path)
    clients: list[ControlClient] = []
    try:
        async with asyncio.timeout(60):
            await daemon.wait_notify("READY=1", timeout=15)
            for _ in range(5):
                c = await ControlClient.connect(bench.socket_path)
                assert (await c.request({"cmd": "status"}))["ok"]
                clients.append(c)
            t0 = time.monotonic()
            assert daemon.terminate() == 0
            assert time.monotonic() - t0 < 2.0
            for c in clients:  # the daemon closed them: EOF, not a hang
                assert await asyncio.wait_for(c.reader.read(), 5) == b""
    finally:
        for c in clients:
            await c.close()
        daemon.close()
        bench.close()
    log = daemon.log_path.read_text()
    assert "Traceback" not in log and "Exception in callback" not in log, log[-2000:]

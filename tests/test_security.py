"""Security of the running daemon: what it listens on, who may talk to it, what it writes.

- The control socket is its only listener: no TCP socket at all, and every UDP socket is a
  send socket. "Listening" vs "sending" for UDP: a send socket is never bound by the
  daemon, so its local port is 0 until the first ``sendto`` and then one the kernel picks
  from the ephemeral range (``ip_local_port_range``) on the wildcard address; a listener
  would be bound to a configured (fixed) port or address. So: local port 0 or in the
  ephemeral range, on 0.0.0.0/::, and never connected-from-outside (no TCP) - anything
  else fails. Unix sockets: only the configured control socket is in the listening state.
- The control socket is 0660 with the configured group: a client running as a user
  outside the group is refused (by the kernel, EACCES), one inside is served.
- ``calibrate`` / ``set_heading`` / ``reset`` are logged with the peer's uid/pid and
  recorded in the raw log's ``ctl`` stream; raw-log files are 0600.
- The recorder never writes through a symlink planted in the log directory.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import json
import os
import pwd
import shutil
import socket
import stat
import subprocess
import tempfile
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from msd700d.protocol.nmea_encode import gga
from msd700d.protocol.odom import encode_odom
from msd700d.recording.rawlog import read_log
from msd700d.sim.hil import Bench, ControlClient, DaemonProcess

pytestmark = pytest.mark.e2e

GROUP = "msd700dsec"
USER_IN = "msd700dsec-in"
USER_OUT = "msd700dsec-out"
DATUM = {"lat": 52.0, "lon": 5.0, "alt": 10.0}


@pytest.fixture
def base() -> Iterator[Path]:
    """A folder other users can traverse (pytest's tmp_path is 0700 root)."""
    d = Path(tempfile.mkdtemp(prefix="msd700d-sec-"))
    d.chmod(0o711)
    yield d
    shutil.rmtree(d, ignore_errors=True)


class Daemon:
    def __init__(self, root: Path, config: dict) -> None:
        self.bench = Bench(root, {"datum": DATUM, **config})
        self.proc = DaemonProcess(self.bench.config_path)

    async def start(self) -> ControlClient:
        return await self.proc.serving(self.bench.socket_path)

    def close(self) -> None:
        self.proc.close()
        self.bench.close()


def _feed_until_pose(d: Daemon) -> None:
    d.bench.gps.write(gga(43200.0, 52.0, 5.0, 1, 9, 0.8, 10.0) + b"\r\n")


# --- listeners ----------------------------------------------------------------------------


def _socket_inodes(pid: int) -> set[int]:
    out = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        with contextlib.suppress(OSError):
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
            if target.startswith("socket:["):
                out.add(int(target[8:-1]))
    return out


def _inet_sockets(pid: int, proto: str) -> list[dict]:
    """Rows of /proc/<pid>/net/<proto>{,6}: local address/port, state, inode."""
    rows = []
    for name in (proto, proto + "6"):
        path = Path(f"/proc/{pid}/net/{name}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            f = line.split()
            addr, port = f[1].rsplit(":", 1)
            raddr, rport = f[2].rsplit(":", 1)
            rows.append(
                {
                    "proto": name,
                    "local_addr": addr,
                    "local_port": int(port, 16),
                    "remote_port": int(rport, 16),
                    "remote_addr": raddr,
                    "state": int(f[3], 16),
                    "inode": int(f[9]),
                }
            )
    return rows


def _unix_listeners(pid: int, inodes: set[int]) -> list[str]:
    out = []
    for line in Path(f"/proc/{pid}/net/unix").read_text().splitlines()[1:]:
        f = line.split()
        flags, inode = int(f[3], 16), int(f[6])
        if inode in inodes and flags & 0x10000:  # __SO_ACCEPTCON: a listening socket
            out.append(f[7] if len(f) > 7 else "")
    return out


async def test_the_control_socket_is_the_only_listener(base: Path) -> None:
    nmea_rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    nmea_rx.bind(("127.0.0.1", 0))
    nmea_rx.settimeout(10)
    d = Daemon(
        base / "d",
        {"output": {"nmea_udp": [f"127.0.0.1:{nmea_rx.getsockname()[1]}"], "nmea_rate_hz": 5.0}},
    )
    try:
        ctl = await d.start()
        _feed_until_pose(d)
        for i in range(30):
            d.bench.odo.write(encode_odom(1000 + 20 * i, 0.3, 0.3) + b"\r\n")
        # A pose and fused NMEA went out: the send sockets are bound (ephemeral) by now.
        await d.bench.poses.recv(10.0)
        await asyncio.to_thread(nmea_rx.recv, 4096)
        pid = d.proc.proc.pid
        inodes = _socket_inodes(pid)
        tcp = [r for r in _inet_sockets(pid, "tcp") if r["inode"] in inodes]
        assert tcp == [], f"the daemon has TCP sockets: {tcp}"
        udp = [r for r in _inet_sockets(pid, "udp") if r["inode"] in inodes]
        lo, hi = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        assert udp, "expected the pose/NMEA send sockets"
        bound = [r for r in udp if r["local_port"] != 0]
        assert bound, "a send socket that sent must have an ephemeral local port"
        for r in udp:
            wildcard = set(r["local_addr"]) == {"0"}
            ephemeral = r["local_port"] == 0 or lo <= r["local_port"] <= hi
            assert wildcard and ephemeral, f"UDP socket bound like a listener: {r}"
            assert r["remote_port"] == 0, f"connected UDP socket: {r}"  # sendto() only
        listeners = _unix_listeners(pid, inodes)
        assert listeners == [str(d.bench.socket_path)], listeners
        await ctl.close()
    finally:
        d.close()
        nmea_rx.close()


# --- socket permissions and the audit trail --------------------------------------------------


def _run(cmd: list[str]) -> None:
    subprocess.run(cmd, check=True, capture_output=True, timeout=30)


@pytest.fixture(scope="module")
def accounts() -> Iterator[tuple[pwd.struct_passwd, pwd.struct_passwd, grp.struct_group]]:
    if os.geteuid() != 0:
        pytest.skip("needs root to create users and run clients as them")
    if not (shutil.which("useradd") and shutil.which("groupadd")):
        pytest.skip("useradd/groupadd not available")
    created: list[list[str]] = []
    try:
        grp.getgrnam(GROUP)
    except KeyError:
        _run(["groupadd", GROUP])
        created.append(["groupdel", GROUP])
    for user, extra in ((USER_IN, ["-G", GROUP]), (USER_OUT, [])):
        try:
            pwd.getpwnam(user)
        except KeyError:
            _run(["useradd", "-M", "-N", "-s", "/usr/sbin/nologin", *extra, user])
            created.insert(0, ["userdel", user])
    yield pwd.getpwnam(USER_IN), pwd.getpwnam(USER_OUT), grp.getgrnam(GROUP)
    for cmd in created:
        with contextlib.suppress(subprocess.SubprocessError):
            _run(cmd)


def _client_as(user: pwd.struct_passwd, groups: list[int], path: Path, request: dict) -> tuple:
    """Fork a child that drops to ``user`` (and only ``groups``) and sends ``request``.

    A fork rather than a new interpreter: this machine's Python may live where the
    unprivileged user cannot read it. The child only uses sockets, then ``_exit``s.
    Returns (exit status, result dict with the child's pid)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child
        status = 1
        try:
            os.close(r)
            os.setgroups(groups)
            os.setgid(user.pw_gid)
            os.setuid(user.pw_uid)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(10)
            try:
                s.connect(str(path))
            except PermissionError as e:
                out: dict = {"refused": e.errno}
                status = 3
            else:
                s.sendall(json.dumps(request).encode() + b"\n")
                out = {"reply": json.loads(s.makefile("rb").readline())}
                status = 0
            os.write(w, json.dumps(out).encode())
        finally:
            os._exit(status)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    _, code = os.waitpid(pid, 0)
    result = json.loads(data) if data else {}
    result["pid"] = pid
    return os.waitstatus_to_exitcode(code), result


async def test_socket_group_permissions_and_audited_commands(base: Path, accounts) -> None:
    user_in, user_out, group = accounts
    logs = base / "logs"
    d = Daemon(base / "d", {"control": {"group": GROUP}, "record": {"dir": str(logs)}})
    try:
        ctl = await d.start()
        st = os.stat(d.bench.socket_path)
        assert stat.S_IMODE(st.st_mode) == 0o660
        assert st.st_gid == group.gr_gid
        rc, out = _client_as(user_out, [], d.bench.socket_path, {"cmd": "status"})
        assert rc == 3 and out["refused"] == 13, (rc, out)  # EACCES
        rc, out = _client_as(user_in, [group.gr_gid], d.bench.socket_path, {"cmd": "status"})
        assert rc == 0 and out["reply"]["ok"] is True, (rc, out)
        # The state-changing commands, from the group member: logged with uid/pid.
        pids = {}
        for req in (
            {"cmd": "set_heading", "deg": 42.0},
            {"cmd": "reset"},
            {"cmd": "calibrate", "step": "abort"},
        ):
            rc, out = _client_as(user_in, [group.gr_gid], d.bench.socket_path, req)
            assert rc == 0 and "reply" in out, (rc, out)
            pids[req["cmd"]] = out["pid"]
        await ctl.close()
        assert d.proc.terminate() == 0
    finally:
        d.close()
    audit = [
        json.loads(line)
        for line in d.proc.log_path.read_text().splitlines()
        if '"control command"' in line
    ]
    by_cmd = {a["request"]["cmd"]: a for a in audit}
    assert set(by_cmd) == {"set_heading", "reset", "calibrate"}
    for cmd, entry in by_cmd.items():
        assert entry["peer"]["uid"] == user_in.pw_uid
        assert entry["peer"]["pid"] == pids[cmd]
    files = sorted(logs.glob("msd700d-*.log"))
    assert files and all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in files)
    ctl_frames = [json.loads(f.payload) for p in files for f in read_log(p) if f.stream == "ctl"]
    assert ctl_frames == [
        {"cmd": "set_heading", "deg": 42.0},
        {"cmd": "reset"},
        {"cmd": "calibrate", "step": "abort"},
    ]
    # status is not a state command: not recorded.


# --- no writing through planted symlinks ---------------------------------------------------


async def test_recorder_never_writes_through_a_planted_symlink(base: Path) -> None:
    logs = base / "logs"
    logs.mkdir()
    victim = base / "victim"
    victim.write_bytes(b"precious\n")
    victim.chmod(0o644)
    # Plant links under every name the recorder could pick in the next few seconds.
    now = datetime.now(UTC)
    for s in range(-1, 20):
        stamp = (now + timedelta(seconds=s)).strftime("%Y%m%dT%H%M%SZ")
        for seq in range(3):
            (logs / f"msd700d-{stamp}-{seq:04d}.log").symlink_to(victim)
    d = Daemon(base / "d", {"record": {"dir": str(logs)}})
    try:
        ctl = await d.start()
        for i in range(20):
            d.bench.odo.write(encode_odom(1000 + 20 * i, 0.1, 0.1) + b"\r\n")
        st = await ctl.request({"cmd": "status"})
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 10
        while st["ports"]["odo"]["frames"] < 20 and loop.time() < deadline:
            await asyncio.sleep(0.05)
            st = await ctl.request({"cmd": "status"})
        rec = st["recording"]
        assert rec["active"] is True, rec
        await ctl.close()
        assert d.proc.terminate() == 0
    finally:
        d.close()
    assert victim.read_bytes() == b"precious\n"
    assert stat.S_IMODE(victim.stat().st_mode) == 0o644
    real = [p for p in logs.iterdir() if not p.is_symlink()]
    assert len(real) == 1 and stat.S_IMODE(real[0].lstat().st_mode) == 0o600
    assert Path(rec["path"]) == real[0]
    assert sum(1 for f in read_log(real[0]) if f.stream == "odo") == 20


async def test_control_socket_setup_never_follows_a_swapped_in_symlink(
    base: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An attacker who could write the socket's directory swaps the fresh socket for a
    symlink to a victim between bind and chown: the daemon (root) must not chown the
    victim, and must refuse to serve. The swap is done by wrapping the real bind."""
    from msd700d.transport import control_socket

    victim = base / "victim"
    victim.write_text("x")
    before = victim.stat()
    path = base / "control.sock"
    real = asyncio.start_unix_server

    async def bind_then_swap(*args, **kwargs):  # type: ignore[no-untyped-def]
        server = await real(*args, **kwargs)
        os.unlink(path)
        os.symlink(victim, path)
        return server

    monkeypatch.setattr(control_socket.asyncio, "start_unix_server", bind_then_swap)
    gid = os.getgid() if os.getgid() != before.st_gid else 1
    group = grp.getgrgid(gid).gr_name

    async def handler(req: dict, peer: object) -> dict:
        return {"ok": True}

    server = control_socket.ControlServer(str(path), handler, group)
    with pytest.raises(OSError, match="not our 0660 socket"):
        await server.start()
    after = victim.stat()
    assert (after.st_uid, after.st_gid, after.st_mode) == (
        before.st_uid,
        before.st_gid,
        before.st_mode,
    )
    if server._server is not None:
        server._server.close()

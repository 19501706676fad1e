"""The NTRIP client against a fake caster on loopback (real TCP), and its pure parts."""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
import socket
import stat

import pytest
from conftest import eventually

from msd700d.commands import cli
from msd700d.config import ConfigError, NtripConfig, from_dict, ntrip_password
from msd700d.protocol.ntrip import (
    ChunkedDecoder,
    NtripReplyError,
    build_request,
    head_complete,
    parse_reply_head,
)
from msd700d.protocol.rtcm3 import encode_frame
from msd700d.sim.devices.caster import FakeCaster
from msd700d.sources.ntrip import NtripClient


class Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str, dict]] = []

    def info(self, msg: str, **kw: object) -> None:
        self.lines.append(("info", msg, kw))

    def warning(self, msg: str, **kw: object) -> None:
        self.lines.append(("warning", msg, kw))

    def exception(self, msg: str, **kw: object) -> None:
        self.lines.append(("exception", msg, kw))


def _frames(n: int, seed: int = 0) -> list[bytes]:
    rng = random.Random(seed)
    return [
        encode_frame(bytes([0x43, 0x20]) + rng.randbytes(rng.randrange(10, 300))) for _ in range(n)
    ]


def _password_file(tmp_path, text: str = "secret\n", mode: int = 0o600) -> str:
    p = tmp_path / "ntrip.password"
    p.write_text(text)
    p.chmod(mode)
    return str(p)


def _cfg(caster: FakeCaster, tmp_path, **kw: object) -> NtripConfig:
    keys: dict[str, object] = {
        "caster": caster.address,
        "mountpoint": "RTCM3",
        "user": "rover",
        "password_file": _password_file(tmp_path),
        "gga_interval_s": 0.0,
        "backoff_max_s": 0.05,
        "timeout_s": 2.0,
        **kw,
    }
    return from_dict({"ntrip": keys}).ntrip


@contextlib.asynccontextmanager
async def _running(cfg: NtripConfig, gga=lambda: None, accept=True):
    out: list[bytes] = []

    def forward(frame: bytes) -> bool:
        if accept:
            out.append(frame)
        return accept

    log = Log()
    client = NtripClient(cfg, forward, gga, log)
    task = asyncio.create_task(client.run())
    try:
        yield client, out, log
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def _until(pred, timeout: float = 5.0) -> None:
    await eventually(pred, timeout, "ntrip client state")


@pytest.fixture
async def caster():
    c = await FakeCaster().start()
    yield c
    await c.close()


# -- pure parts ---------------------------------------------------------------------------


def test_request_forms():
    v2 = build_request("c.example", 2101, "MP", "u", "p", version=2, agent="x/1", gga=b"$GPGGA,1")
    assert v2.startswith(
        b"GET /MP HTTP/1.1\r\nHost: c.example:2101\r\nNtrip-Version: Ntrip/2.0\r\n"
    )
    assert b"Authorization: Basic dTpw\r\n" in v2 and b"Ntrip-GGA: $GPGGA,1\r\n" in v2
    assert v2.endswith(b"\r\n\r\n")
    v1 = build_request("c.example", 2101, "MP", "", "", version=1, agent="x/1")
    assert v1 == b"GET /MP HTTP/1.0\r\nUser-Agent: NTRIP x/1\r\n\r\n"


def test_reply_heads():
    icy = b"ICY 200 OK\r\n\xd3\x00"
    assert head_complete(icy) == 12
    assert parse_reply_head(icy[:12]).kind == "stream"
    assert head_complete(b"ICY 200 OK\r\n") is None  # wait: headers may follow
    assert head_complete(b"ICY 200 OK\r\n\r\n\xd3") == 14
    http = b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n5\r\n"
    n = head_complete(http)
    r = parse_reply_head(http[:n])
    assert (r.kind, r.protocol, r.chunked) == ("stream", "v2", True)
    r = parse_reply_head(b"HTTP/1.1 401 Unauthorized\r\n\r\n")
    assert (r.kind, r.status, r.reason) == ("refused", 401, "Unauthorized")
    st = b"HTTP/1.1 200 OK\r\nContent-Type: gnss/sourcetable\r\n\r\n"
    assert parse_reply_head(st).kind == "sourcetable"
    assert parse_reply_head(b"SOURCETABLE 200 OK\r\n\r\n").kind == "sourcetable"
    with pytest.raises(NtripReplyError, match="not an NTRIP reply"):
        parse_reply_head(b"<html><body>hello</body></html>\n\n")


def test_chunked_decoder_any_split():
    body = b"4\r\nabcd\r\n3;ext=1\r\nxyz\r\n0\r\n\r\n"
    for step in (1, 2, 5, len(body)):
        d = ChunkedDecoder()
        out = b"".join(d.feed(body[i : i + step]) for i in range(0, len(body), step))
        assert out == b"abcdxyz" and d.done
    with pytest.raises(NtripReplyError, match="chunk size"):
        ChunkedDecoder().feed(b"zz\r\n")
    with pytest.raises(NtripReplyError, match="CRLF"):
        ChunkedDecoder().feed(b"2\r\nabXY")
    with pytest.raises(NtripReplyError, match="too long"):
        ChunkedDecoder().feed(b"1" * 300)


# -- the password file --------------------------------------------------------------------


def test_password_file_must_be_private(tmp_path):
    path = _password_file(tmp_path, mode=0o644)
    n = from_dict({"ntrip": {"caster": "h:2101", "mountpoint": "M", "password_file": path}}).ntrip
    with pytest.raises(ConfigError, match=r"ntrip.password_file = .*mode 0644.*0600"):
        ntrip_password(n)
    os.chmod(path, 0o400)
    assert ntrip_password(n) == "secret"


def test_check_config_refuses_a_readable_password_file(tmp_path, capsys):
    _password_file(tmp_path, mode=0o640)
    conf = tmp_path / "msd700d.toml"
    conf.write_text(
        '[ntrip]\ncaster = "h:2101"\nmountpoint = "M"\npassword_file = "ntrip.password"\n'
    )
    assert cli.main(["check-config", str(conf)]) == 2
    err = capsys.readouterr().err
    assert "ntrip.password_file" in err and "0640" in err and str(tmp_path) in err


def test_relative_password_file_is_a_systemd_credential(tmp_path, monkeypatch):
    creds = tmp_path / "creds"
    creds.mkdir()
    (creds / "ntrip").write_text("from-systemd\n")
    (creds / "ntrip").chmod(0o400)
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(creds))
    n = from_dict(
        {"ntrip": {"caster": "h:2101", "mountpoint": "M", "password_file": "ntrip"}},
        base_dir=tmp_path,
    ).ntrip
    assert n.password_file == str(creds / "ntrip")
    assert ntrip_password(n) == "from-systemd"
    assert stat.S_IMODE(os.stat(n.password_file).st_mode) == 0o400


def test_ntrip_keys_are_checked():
    with pytest.raises(ConfigError, match=r"ntrip\.mountpoint is missing"):
        from_dict({"ntrip": {"caster": "h:2101"}})
    with pytest.raises(ConfigError, match=r'ntrip.caster = "nohost": expected'):
        from_dict({"ntrip": {"caster": "nohost"}})
    with pytest.raises(ConfigError, match=r"ntrip\.version = 3: expected 1 or 2"):
        from_dict({"ntrip": {"version": 3}})
    with pytest.raises(ConfigError, match=r"ntrip\.mountpoint"):
        from_dict({"ntrip": {"caster": "h:1", "mountpoint": "a b"}})


# -- against the fake caster --------------------------------------------------------------


async def test_v2_chunked_stream_is_framed_whole(caster, tmp_path):
    frames = _frames(30)
    async with _running(_cfg(caster, tmp_path)) as (client, out, log):
        await asyncio.wait_for(caster.connected.wait(), 5)
        stream = b"".join(frames)
        for i in range(0, len(stream), 77):  # chunks that cut frames anywhere
            caster.send(stream[i : i + 77])
        await _until(lambda: len(out) == len(frames))
        assert out == frames
        st = client.status(0.0)
        assert st["state"] == "streaming" and st["protocol"] == "v2" and st["http_status"] == 200
        assert st["frames"] == 30 and st["forwarded_frames"] == 30 and st["crc_errors"] == 0
        assert st["bytes"] == len(stream) and st["message_types"] == {"1074": 30}
    assert caster.requests[0].headers["ntrip-version"] == "Ntrip/2.0"
    assert [m for _, m, _ in log.lines] == ["ntrip: streaming"]


async def test_sourcetable_404_and_401_are_config_errors_logged_once(tmp_path):
    for version, mount, user, want_status, want in (
        (1, "NOPE", "rover", None, "no mountpoint 'NOPE'"),
        (2, "NOPE", "rover", 404, "HTTP 404"),
        (2, "RTCM3", "intruder", 401, "HTTP 401 Unauthorized: wrong user or password"),
    ):
        caster = await FakeCaster(version=version).start()
        cfg = _cfg(caster, tmp_path, mountpoint=mount, user=user, version=version)
        async with _running(cfg) as (client, _out, log):
            await caster.wait_for(lambda c=caster: len(c.requests) >= 4)
            await _until(lambda c=client: c.state == "error")
            st = client.status(0.0)
            assert want in st["last_error"] and st["http_status"] == want_status
            assert st["connects"] >= 4
            warnings = [kw for lvl, _, kw in log.lines if lvl == "warning"]
            assert len(warnings) == 1, log.lines  # one line, not one per retry
        await caster.close()


async def test_unreachable_caster_backs_off(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens once it is closed
    cfg = from_dict(
        {"ntrip": {"caster": f"127.0.0.1:{port}", "mountpoint": "M", "backoff_max_s": 0.05}}
    ).ntrip
    async with _running(cfg) as (client, _out, log):
        await _until(lambda: client.counts["connects"] >= 3)
        assert client.state in ("backoff", "connecting")
        assert "cannot connect to 127.0.0.1" in client.last_error
        assert len(log.lines) == 1


async def test_html_reply_and_silent_caster(tmp_path):
    async def html(reader, writer):
        await reader.readuntil(b"\r\n\r\n")
        writer.write(b"<html><head><title>Router login</title></head></html>\n\n")
        await writer.drain()
        writer.close()

    async def silent(reader, writer):
        await reader.readuntil(b"\r\n\r\n")
        await asyncio.sleep(10)

    for handler, want in ((html, "not an NTRIP reply"), (silent, "no reply from")):
        server = await asyncio.start_server(handler, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        cfg = from_dict(
            {"ntrip": {"caster": f"127.0.0.1:{port}", "mountpoint": "M", "timeout_s": 0.2}}
        ).ntrip
        async with _running(cfg) as (client, _out, _log):
            await _until(lambda c=client: c.last_error is not None)
            assert want in client.last_error and client.state == "backoff"
        server.close()


async def test_gga_goes_up_at_connect_and_every_interval(caster, tmp_path):
    sentence = b"$GPGGA,120000.00,0611.00000,S,10636.00000,E,1,08,1.0,10.0,M,0.0,M,,*5A"
    cfg = _cfg(caster, tmp_path, gga_interval_s=0.05)
    async with _running(cfg, gga=lambda: sentence) as (client, _out, _log):
        await caster.wait_for(lambda: len(caster.gga) >= 3)
    assert caster.requests[0].headers["ntrip-gga"] == sentence.decode()
    assert caster.gga[0] == sentence
    assert client.counts["gga_sent"] >= 3


async def test_refused_frames_are_counted_as_dropped(caster, tmp_path):
    frames = _frames(5)
    async with _running(_cfg(caster, tmp_path), accept=False) as (client, _out, _log):
        await asyncio.wait_for(caster.connected.wait(), 5)
        caster.send(b"".join(frames))
        await _until(lambda: client.counts["dropped_frames"] == 5)
        assert client.status(0.0)["forwarded_frames"] == 0


async def test_tls_to_a_plain_caster_is_a_clear_connect_error(tmp_path):
    async def plain(reader, writer):  # a caster without TLS answers the ClientHello in clear
        writer.write(b"HTTP/1.1 400 Bad Request\r\n\r\n")
        await writer.drain()
        writer.close()

    server = await asyncio.start_server(plain, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    cfg = from_dict(
        {"ntrip": {"caster": f"127.0.0.1:{port}", "mountpoint": "M", "tls": True}}
    ).ntrip
    async with _running(cfg) as (client, _out, log):
        await _until(lambda: client.last_error is not None)
        assert client.state == "backoff"
        assert client.last_error.startswith(f"cannot connect to 127.0.0.1:{port}: ")
        assert "ssl" in client.last_error.lower(), client.last_error
        assert len(log.lines) == 1
    server.close()


async def test_a_bug_in_the_client_is_shown_and_retried_not_fatal(caster, tmp_path):
    def broken_gga() -> bytes:
        raise RuntimeError("no pose for you")

    cfg = _cfg(caster, tmp_path, gga_interval_s=0.05)
    async with _running(cfg, gga=broken_gga) as (client, _out, log):
        await _until(lambda: client.counts["connects"] >= 3)
        assert "internal error: RuntimeError('no pose for you')" in client.last_error
        assert [lvl for lvl, _, _ in log.lines].count("warning") == 1

"""A fake NTRIP caster on loopback, for tests and for trying the client without RTK.

It answers like the real ones do: NTRIP 2.0 (``HTTP/1.1 200 OK``, optionally chunked)
or 1.0 (``ICY 200 OK``), ``401`` for a wrong user or password, and for an unknown
mountpoint a ``404`` (2.0) or ``SOURCETABLE 200 OK`` (1.0). Whatever the test hands to
:meth:`FakeCaster.send` goes to the connected rover as it is (frames built with the real
``protocol.rtcm3`` encoder, garbage, half frames); :meth:`drop` hangs up. Requests and
the GGA lines the rover sends up are kept for the test to look at.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
from dataclasses import dataclass, field

__all__ = ["FakeCaster", "Request"]

SOURCETABLE = (
    b"STR;RTCM3;Fake;RTCM 3.3;1005(10),1074(1),1084(1);2;GPS+GLO;SNIP;XXX;0.00;0.00;1;0;"
    b"msd700d;none;B;N;0;\r\nENDSOURCETABLE\r\n"
)


@dataclass
class Request:
    line: str
    headers: dict[str, str] = field(default_factory=dict)
    answer: str = ""  # what the caster replied: "stream", "401", "404", "sourcetable"


class FakeCaster:
    """``version`` 2 or 1 decides the reply form; ``chunked`` the 2.0 body encoding."""

    def __init__(
        self,
        *,
        mountpoint: str = "RTCM3",
        user: str = "rover",
        password: str = "secret",
        version: int = 2,
        chunked: bool = True,
    ) -> None:
        self.mountpoint = mountpoint
        self.user = user
        self.password = password
        self.version = version
        self.chunked = chunked
        self.requests: list[Request] = []
        self.gga: list[bytes] = []
        self.port = 0
        self._server: asyncio.Server | None = None
        self._writer: asyncio.StreamWriter | None = None
        self.connected = asyncio.Event()  # a rover is streaming
        self.changed = asyncio.Event()  # set on each request and GGA line
        self._tasks: set[asyncio.Task[None]] = set()

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    async def start(self) -> FakeCaster:
        self._server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        self.port = self._server.sockets[0].getsockname()[1]
        return self

    async def close(self) -> None:
        self.drop()
        if self._server is not None:
            self._server.close()
        if self._tasks:  # let the handlers see their connection end, not be cancelled
            await asyncio.wait(self._tasks, timeout=2.0)
        if self._server is not None:
            await self._server.wait_closed()

    def send(self, data: bytes) -> bool:
        """Send ``data`` to the streaming rover (a chunk of its own when chunked)."""
        w = self._writer
        if w is None or w.is_closing():
            return False
        if self.version == 2 and self.chunked:
            data = b"%X\r\n%s\r\n" % (len(data), data)
        w.write(data)
        return True

    def drop(self) -> None:
        """Hang up on the streaming rover, after what was sent has gone out."""
        w, self._writer = self._writer, None
        self.connected.clear()
        if w is not None:
            w.close()

    async def wait_for(self, pred: object, timeout: float = 10.0) -> None:
        """Wait until ``pred()`` holds, re-checked at every request and GGA line."""
        async with asyncio.timeout(timeout):
            while not pred():  # type: ignore[operator]
                self.changed.clear()
                await self.changed.wait()

    def _notify(self) -> None:
        self.changed.set()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
        try:
            head = await reader.readuntil(b"\r\n\r\n")
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, ConnectionError):
            writer.close()
            return
        lines = head.decode("latin-1").split("\r\n")
        req = Request(lines[0])
        for line in lines[1:]:
            name, sep, value = line.partition(":")
            if sep:
                req.headers[name.strip().lower()] = value.strip()
        self.requests.append(req)
        parts = lines[0].split(" ")
        path = parts[1].lstrip("/") if len(parts) > 1 else ""
        token = base64.b64encode(f"{self.user}:{self.password}".encode()).decode()
        v2 = self.version == 2
        if path != self.mountpoint:
            req.answer = "404" if v2 else "sourcetable"
            if v2:
                writer.write(b"HTTP/1.1 404 Not Found\r\nConnection: close\r\n\r\n")
            else:
                writer.write(
                    b"SOURCETABLE 200 OK\r\nContent-Type: text/plain\r\nContent-Length: %d"
                    b"\r\n\r\n%s" % (len(SOURCETABLE), SOURCETABLE)
                )
        elif req.headers.get("authorization") != f"Basic {token}":
            req.answer = "401"
            writer.write(
                b'HTTP/1.1 401 Unauthorized\r\nWWW-Authenticate: Basic realm="/%s"\r\n'
                b"Connection: close\r\n\r\n" % self.mountpoint.encode()
            )
        else:
            req.answer = "stream"
        self._notify()
        if req.answer != "stream":
            await _close(writer)
            return
        if v2:
            writer.write(
                b"HTTP/1.1 200 OK\r\nNtrip-Version: Ntrip/2.0\r\nContent-Type: gnss/data\r\n"
                + (b"Transfer-Encoding: chunked\r\n" if self.chunked else b"")
                + b"Connection: close\r\n\r\n"
            )
        else:
            writer.write(b"ICY 200 OK\r\n")
        self.drop()  # one rover at a time
        self._writer = writer
        self.connected.set()
        try:
            while True:
                up = await reader.readline()
                if not up:
                    break
                if up.startswith(b"$") and b"GGA," in up[:7]:
                    self.gga.append(up.rstrip(b"\r\n"))
                    self._notify()
        except ConnectionError:
            pass
        finally:
            if self._writer is writer:
                self._writer = None
                self.connected.clear()
            await _close(writer)


async def _close(writer: asyncio.StreamWriter) -> None:
    writer.close()
    with contextlib.suppress(Exception):
        await writer.wait_closed()

"""The control socket: a Unix stream socket speaking JSON lines (see protocol.control).

Transport only: it frames request lines, bounds them, parses them with the pure codec,
and hands each valid request to ``handler`` (the daemon), writing back its reply. A bad
request gets an error reply; an overlong line or a client that does not read its
replies gets its connection closed. The daemon is never affected by a client.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import os
import socket
import stat
import struct
from collections import Counter
from collections.abc import Awaitable, Callable
from typing import Any

from ..protocol.control import MAX_LINE, RequestError, encode, parse_request

Handler = Callable[[dict[str, Any], "Peer"], Awaitable[dict[str, Any]]]
# A client that lets this much of its replies pile up unread is dropped.
MAX_UNREAD = 256 * 1024
MAX_CLIENTS = 64


class Peer:
    """Who is on the other end (SO_PEERCRED), for the audit log."""

    def __init__(self, sock: socket.socket | None) -> None:
        self.pid = self.uid = self.gid = -1
        if sock is not None:
            with contextlib.suppress(OSError):
                creds = sock.getsockopt(
                    socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")
                )
                self.pid, self.uid, self.gid = struct.unpack("3i", creds)

    def as_dict(self) -> dict[str, int]:
        return {"pid": self.pid, "uid": self.uid, "gid": self.gid}


class ControlServer:
    def __init__(self, path: str, handler: Handler, group: str = "") -> None:
        self.path = path
        self.group = group
        self.handler = handler
        self.counts: Counter[str] = Counter()
        self._server: asyncio.AbstractServer | None = None
        self._clients: set[asyncio.Task[None]] = set()
        self._writers: dict[asyncio.Task[None], asyncio.StreamWriter] = {}

    async def start(self) -> None:
        d = os.path.dirname(self.path)
        if d:
            os.makedirs(d, exist_ok=True)
        # A stale socket from a crashed run: remove it, but never anything that is not one.
        with contextlib.suppress(FileNotFoundError):
            if not stat.S_ISSOCK(os.lstat(self.path).st_mode):
                raise OSError(f"{self.path} exists and is not a socket; refusing to replace it")
            os.unlink(self.path)
        old = os.umask(0o117)  # created 0660 atomically, no window of wider access
        try:
            self._server = await asyncio.start_unix_server(
                self._serve, path=self.path, limit=MAX_LINE + 1
            )
        finally:
            os.umask(old)
        # The mode is exact already (umask). Never follow a symlink swapped in at the path
        # since bind: as root, chown/chmod through one would hand out any file.
        if self.group:
            os.chown(self.path, -1, grp.getgrnam(self.group).gr_gid, follow_symlinks=False)
        st = os.lstat(self.path)
        if not stat.S_ISSOCK(st.st_mode) or stat.S_IMODE(st.st_mode) != 0o660:
            raise OSError(f"{self.path}: not our 0660 socket after bind; refusing to serve")

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            # End each client by dropping its connection, not by cancelling its task:
            # asyncio (3.11) logs a CancelledError traceback for a cancelled handler
            # task, which in the journal looks like a crash at every stop.
            for w in list(self._writers.values()):
                w.transport.abort()
            if self._clients:
                await asyncio.wait(list(self._clients), timeout=1.0)
            for t in list(self._clients):
                t.cancel()  # still waiting on a reply after 1 s: no choice left
            await asyncio.gather(*self._clients, return_exceptions=True)
            await self._server.wait_closed()
            self._server = None
        with contextlib.suppress(OSError):
            os.unlink(self.path)

    @property
    def clients(self) -> int:
        return len(self._clients)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        if len(self._clients) >= MAX_CLIENTS:
            self.counts["refused:too_many_clients"] += 1
            writer.write(encode({"ok": False, "error": "too many clients"}) + b"\n")
            writer.close()
            return
        self._clients.add(task)
        self._writers[task] = writer
        self.counts["connections"] += 1
        peer = Peer(writer.get_extra_info("socket"))
        try:
            while True:
                try:
                    line = await reader.readuntil(b"\n")
                except asyncio.IncompleteReadError:
                    break  # client closed (a partial last line without \n is dropped)
                except asyncio.LimitOverrunError:
                    self.counts["closed:overlong"] += 1
                    writer.write(
                        encode({"ok": False, "error": f"request over {MAX_LINE} bytes"}) + b"\n"
                    )
                    break
                self.counts["requests"] += 1
                try:
                    request = parse_request(line)
                except RequestError as e:
                    self.counts["errors"] += 1
                    reply: dict[str, Any] = {"ok": False, "error": str(e)}
                except Exception as e:  # the codec should raise RequestError only
                    # e.g. OverflowError from a 400-digit integer: still an error reply,
                    # not a dropped connection (and counted, so the bug gets noticed).
                    self.counts["errors"] += 1
                    self.counts["parser_bugs"] += 1
                    reply = {"ok": False, "error": f"malformed request ({type(e).__name__})"}
                else:
                    try:
                        reply = await self.handler(request, peer)
                    except Exception as e:  # a handler bug must not kill the server
                        self.counts["handler_errors"] += 1
                        reply = {"ok": False, "error": f"internal error: {type(e).__name__}"}
                writer.write(encode(reply) + b"\n")
                if writer.transport.get_write_buffer_size() > MAX_UNREAD:
                    self.counts["closed:not_reading"] += 1
                    # close() would wait for the unread replies to be flushed: forever,
                    # keeping the socket and its buffers. Drop them.
                    writer.transport.abort()
                    break
                # Requests pipelined by one client are all buffered already, and neither
                # the parser nor a status reply awaits anything: yield, so one client
                # cannot hold the event loop (and the EKF task) for a whole buffer.
                await asyncio.sleep(0)
        except (ConnectionError, OSError):
            self.counts["closed:error"] += 1
        finally:
            self._clients.discard(task)
            self._writers.pop(task, None)
            writer.close()
            try:
                await asyncio.wait_for(writer.wait_closed(), 1.0)
            except Exception:
                writer.transport.abort()  # a peer that stopped reading: do not wait on it

"""NTRIP client: RTK corrections from a caster, as whole RTCM 3 frames, to a sink.

One task keeps one connection to ``[ntrip] caster``: request the mountpoint (NTRIP 2.0
or 1.0, see ``protocol.ntrip``), read the reply, then pass the stream (de-chunked when
the caster chunks it) through the RTCM 3 framer and hand each CRC-checked frame to
``forward`` — the daemon's write to the GPS port, which refuses (and we count) a frame
it has no room for. With ``gga_interval_s`` the fused position goes up as GGA, for
casters that pick or compute a base near the rover.

Whatever goes wrong — caster unreachable, 401, unknown mountpoint, the link dropped or
silent, garbage instead of RTCM — becomes ``state`` / ``last_error`` in the status and
one log line per distinct problem (not one per retry), and the client reconnects with
an exponential backoff. Nothing here can hold up the EKF loop: reads are bounded
chunks, the framer's buffer is bounded, and reading is paced to at most
``_MAX_RATE`` bytes a second, so a flooding caster is slowed by TCP flow control.
"""

from __future__ import annotations

import asyncio
import contextlib
import ssl
from collections import Counter
from collections.abc import Callable
from typing import Any

from .. import __version__
from ..config import ConfigError, NtripConfig, ntrip_password
from ..protocol.ntrip import (
    MAX_HEAD,
    ChunkedDecoder,
    NtripReplyError,
    build_request,
    head_complete,
    parse_reply_head,
)
from ..protocol.rtcm3 import Rtcm3Framer, message_number
from ..transport.clock import stamp

__all__ = ["NtripClient"]

_BACKOFF_INITIAL = 1.0
_STABLE_S = 60.0  # streamed this long: the next failure starts the backoff over
_CHUNK = 4096
# Corrections are 0.5-5 kB/s; a 115200-baud port carries 11.5 kB/s. Reading faster
# than this only burns CPU on frames the port would drop.
_MAX_RATE = 65536.0
_MAX_TYPES = 64  # distinct message numbers listed in the status


class _Problem(Exception):
    """Why a connection ended: ``text`` for the status; ``config`` for refusals a
    retry will not cure by itself (wrong password, no such mountpoint)."""

    def __init__(self, text: str, *, status: int | None = None, config: bool = False) -> None:
        super().__init__(text)
        self.text = text
        self.status = status
        self.config = config


def split_caster(caster: str) -> tuple[str, int]:
    host, _, port = caster.rpartition(":")
    return host.strip("[]"), int(port)


class NtripClient:
    """See the module docstring. ``gga`` returns the position sentence to send (no
    CRLF), or None while there is none; ``log`` is a structlog-style logger."""

    def __init__(
        self,
        cfg: NtripConfig,
        forward: Callable[[bytes], bool],
        gga: Callable[[], bytes | None],
        log: Any,
    ) -> None:
        self.cfg = cfg
        self.forward = forward
        self.gga = gga
        self.log = log
        self.enabled = bool(cfg.caster)
        self.state = "connecting" if self.enabled else "off"
        self.protocol: str | None = None
        self.last_error: str | None = None
        self.http_status: int | None = None
        self.framer = Rtcm3Framer()
        self.counts: Counter[str] = Counter()
        self.types: Counter[int] = Counter()
        self.last_frame_t: float | None = None
        self.stream_started: float | None = None
        self._logged: str | None = None  # the problem last logged
        self._announce = True  # log the next start of streaming

    # -- the task -------------------------------------------------------------------------

    async def run(self) -> None:
        initial = min(_BACKOFF_INITIAL, self.cfg.backoff_max_s)
        delay = initial
        while True:
            self.state = "connecting"
            self.stream_started = None
            try:
                await self._session()
                problem = _Problem("the caster closed the connection")
            except _Problem as p:
                problem = p
            except Exception as e:  # a bug here must not stop the daemon (it ends on a task)
                problem = _Problem(f"internal error: {e!r}")
                self.log.exception("ntrip: internal error")
            finally:
                self.framer.discard()  # a half frame is never completed by the next link
            if self.stream_started is not None and stamp() - self.stream_started >= _STABLE_S:
                delay = initial
                self._logged = None  # recovered for a while: a new failure is news
            self.stream_started = None
            self.last_error = problem.text
            self.http_status = problem.status
            self.state = "error" if problem.config else "backoff"
            if problem.text != self._logged:
                self._logged = problem.text
                self._announce = True
                self.log.warning(
                    "ntrip: no corrections",
                    caster=self.cfg.caster,
                    mountpoint=self.cfg.mountpoint,
                    error=problem.text,
                    retry_s=delay,
                )
            await asyncio.sleep(delay)
            delay = min(delay * 2, self.cfg.backoff_max_s)

    async def _session(self) -> None:
        cfg = self.cfg
        try:
            password = ntrip_password(cfg)
        except ConfigError as e:
            raise _Problem(str(e), config=True) from None
        host, port = split_caster(cfg.caster)
        context = ssl.create_default_context() if cfg.tls else None
        self.counts["connects"] += 1
        try:
            async with asyncio.timeout(cfg.timeout_s):
                reader, writer = await asyncio.open_connection(
                    host, port, ssl=context, server_hostname=host if cfg.tls else None
                )
        except TimeoutError:
            what = "no TLS handshake" if cfg.tls else "no answer"
            raise _Problem(
                f"cannot connect to {cfg.caster}: {what} in {cfg.timeout_s:g} s"
            ) from None
        except (OSError, ssl.SSLError) as e:
            raise _Problem(f"cannot connect to {cfg.caster}: {e.strerror or e}") from None
        try:
            await self._converse(reader, writer, host, port, password)
        except (OSError, ssl.SSLError) as e:
            raise _Problem(f"connection to {cfg.caster} lost: {e.strerror or e}") from None
        finally:
            writer.close()
            with contextlib.suppress(Exception):
                async with asyncio.timeout(1.0):
                    await writer.wait_closed()

    async def _converse(
        self,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        host: str,
        port: int,
        password: str,
    ) -> None:
        cfg = self.cfg
        gga = self._gga() if cfg.gga_interval_s > 0 and cfg.version == 2 else None
        writer.write(
            build_request(
                host,
                port,
                cfg.mountpoint,
                cfg.user,
                password,
                version=cfg.version,
                agent=f"msd700d/{__version__}",
                gga=gga,
            )
        )
        head, rest = await self._read_head(reader)
        try:
            reply = parse_reply_head(head)
        except NtripReplyError as e:
            raise _Problem(str(e)) from None
        where = f"{cfg.caster}/{cfg.mountpoint}"
        if reply.kind == "sourcetable":
            raise _Problem(
                f"no mountpoint {cfg.mountpoint!r} on {cfg.caster} (it sent its source table)",
                status=reply.status if reply.protocol == "v2" else None,
                config=True,
            )
        if reply.kind == "refused":
            status = reply.status
            if status == 401:
                text = f"{where}: HTTP 401 {reply.reason}: wrong user or password"
            elif status == 404:
                text = f"{where}: HTTP 404 {reply.reason}: no such mountpoint"
            else:
                text = f"{where}: HTTP {status} {reply.reason}".rstrip()
            raise _Problem(text, status=status, config=status in (401, 403, 404))
        self.protocol = reply.protocol
        self.http_status = reply.status
        self.state = "streaming"
        self.stream_started = stamp()
        if self._announce:
            self._announce = False
            self.log.info(
                "ntrip: streaming",
                caster=cfg.caster,
                mountpoint=cfg.mountpoint,
                protocol=reply.protocol,
            )
        await self._stream(reader, writer, rest, ChunkedDecoder() if reply.chunked else None)

    async def _read_head(self, reader: asyncio.StreamReader) -> tuple[bytes, bytes]:
        data = b""
        try:
            async with asyncio.timeout(self.cfg.timeout_s):
                while (end := head_complete(data)) is None:
                    if len(data) > MAX_HEAD:
                        raise _Problem(f"not an NTRIP reply: {data[:60].decode('latin-1')!r}")
                    chunk = await reader.read(_CHUNK)
                    if not chunk:
                        raise _Problem(
                            "the caster closed the connection before replying"
                            if not data
                            else f"not an NTRIP reply: {data[:60].decode('latin-1')!r}"
                        )
                    data += chunk
        except TimeoutError:
            raise _Problem(f"no reply from {self.cfg.caster} in {self.cfg.timeout_s:g} s") from None
        return data[:end], data[end:]

    async def _stream(
        self,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        first: bytes,
        dechunk: ChunkedDecoder | None,
    ) -> None:
        cfg = self.cfg
        interval = cfg.gga_interval_s
        loop = asyncio.get_running_loop()
        now = loop.time()
        next_gga = now if interval > 0 else None
        last_data = now
        budget_t = now  # pacing: when the bytes read so far are "paid for"
        data = first
        while True:
            if data:
                last_data = loop.time()
                self._take(data, dechunk)
                budget_t = max(budget_t, last_data) + len(data) / _MAX_RATE
                if budget_t - last_data > 0.05:
                    await asyncio.sleep(budget_t - last_data)
            now = loop.time()
            if next_gga is not None and now >= next_gga:
                sentence = self._gga()
                if sentence is not None:
                    writer.write(sentence + b"\r\n")
                    self.counts["gga_sent"] += 1
                next_gga = now + interval
            wait = cfg.timeout_s - (now - last_data)
            if wait <= 0:
                raise _Problem(f"no data from the caster for {cfg.timeout_s:g} s")
            if next_gga is not None:
                wait = min(wait, max(next_gga - now, 0.0))
            try:
                async with asyncio.timeout(wait):
                    data = await reader.read(_CHUNK)
            except TimeoutError:
                data = b""
                continue
            if not data:
                return  # the caster closed the connection

    def _take(self, data: bytes, dechunk: ChunkedDecoder | None) -> None:
        self.counts["bytes_received"] += len(data)
        if dechunk is not None:
            try:
                data = dechunk.feed(data)
            except NtripReplyError as e:
                raise _Problem(str(e)) from None
        self.counts["bytes"] += len(data)
        frames = self.framer.feed(data)
        if frames:
            self.last_frame_t = stamp()
        for frame in frames:
            number = message_number(frame)
            if number is not None and (number in self.types or len(self.types) < _MAX_TYPES):
                self.types[number] += 1
            if self.forward(frame):
                self.counts["forwarded_frames"] += 1
            else:
                self.counts["dropped_frames"] += 1
        if dechunk is not None and dechunk.done:
            raise _Problem("the caster ended the stream")

    def _gga(self) -> bytes | None:
        try:
            return self.gga()
        except ValueError:  # a pose NMEA cannot carry (non-finite): send none this time
            self.counts["gga_unencodable"] += 1
            return None

    # -- status ---------------------------------------------------------------------------

    def status(self, now: float) -> dict[str, Any]:
        f = self.framer.counts
        age = None if self.last_frame_t is None else round(now - self.last_frame_t, 3)
        return {
            "state": self.state,
            "caster": self.cfg.caster or None,
            "mountpoint": self.cfg.mountpoint or None,
            "protocol": self.protocol,
            "last_error": self.last_error,
            "http_status": self.http_status,
            "connects": self.counts["connects"],
            "streaming_s": None
            if self.stream_started is None
            else round(now - self.stream_started, 1),
            "bytes": self.counts["bytes"],
            "frames": f["frames"],
            "forwarded_frames": self.counts["forwarded_frames"],
            "dropped_frames": self.counts["dropped_frames"],
            "crc_errors": f["crc_errors"],
            "garbage_bytes": f["garbage_bytes"],
            "torn_bytes": f["torn_bytes"],
            "last_correction_age_s": age,
            "gga_sent": self.counts["gga_sent"],
            "message_types": {str(k): v for k, v in sorted(self.types.items())},
        }

"""NTRIP client protocol (pure): the request, the caster's reply head, chunked bodies.

NTRIP 2.0 is HTTP/1.1 (``Ntrip-Version: Ntrip/2.0``; the caster may send the stream
with chunked transfer encoding); NTRIP 1.0 is HTTP/1.0-like, and the caster answers
``ICY 200 OK`` before the raw stream, or ``SOURCETABLE 200 OK`` plus its list of
mountpoints when the one asked for does not exist. Most casters answer a 2.0 request
from a 1.0 client the 1.0 way, so a client must read both forms whatever it asked for.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field

__all__ = ["ChunkedDecoder", "NtripReplyError", "Reply", "build_request", "parse_reply_head"]

MAX_HEAD = 8192  # bytes of status line + headers accepted before giving up


class NtripReplyError(ValueError):
    """The caster's reply is not an NTRIP/HTTP reply, or its chunked body is broken."""


def build_request(
    host: str,
    port: int,
    mountpoint: str,
    user: str,
    password: str,
    *,
    version: int,
    agent: str,
    gga: bytes | None = None,
) -> bytes:
    """The GET for ``mountpoint``. ``gga`` (a sentence without CRLF) goes into the 2.0
    ``Ntrip-GGA`` header, so a VRS caster can pick a base before the first byte."""
    if version == 2:
        lines = [
            f"GET /{mountpoint} HTTP/1.1",
            f"Host: {host}:{port}",
            "Ntrip-Version: Ntrip/2.0",
            f"User-Agent: NTRIP {agent}",
        ]
        if gga is not None:
            lines.append("Ntrip-GGA: " + gga.decode("ascii"))
        lines.append("Connection: close")
    else:
        lines = [f"GET /{mountpoint} HTTP/1.0", f"User-Agent: NTRIP {agent}"]
    if user or password:
        token = base64.b64encode(f"{user}:{password}".encode()).decode("ascii")
        lines.append(f"Authorization: Basic {token}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode("utf-8")


@dataclass(frozen=True, slots=True)
class Reply:
    """A reply head. ``kind``: ``"stream"`` (corrections follow), ``"sourcetable"``
    (no such mountpoint), ``"refused"`` (an HTTP error status)."""

    kind: str
    protocol: str  # "v1" (ICY/SOURCETABLE) or "v2" (HTTP)
    status: int | None
    reason: str
    headers: dict[str, str] = field(default_factory=dict)

    @property
    def chunked(self) -> bool:
        return "chunked" in self.headers.get("transfer-encoding", "").lower()


def head_complete(data: bytes) -> int | None:
    """Length of the reply head in ``data`` (through its blank line), or None if the
    head is not complete yet. An ICY reply may have no headers and no blank line: its
    status line alone is the head."""
    first = data.find(b"\n")
    if first < 0:
        return None
    if data.startswith(b"ICY "):
        # "ICY 200 OK\r\n", optionally followed by headers and a blank line; the raw
        # stream starts with 0xD3, never with a header line, so decide on the next byte.
        rest = data[first + 1 :]
        if rest in (b"", b"\r"):
            return None
        if rest.startswith(b"\r\n"):
            return first + 3
        if rest.startswith(b"\n"):
            return first + 2
        if not rest[:1].isalpha():
            return first + 1
    for sep in (b"\r\n\r\n", b"\n\n"):
        end = data.find(sep)
        if end >= 0:
            return end + len(sep)
    return None


def parse_reply_head(head: bytes) -> Reply:
    """Classify a complete reply head (see :func:`head_complete`)."""
    text = head.decode("latin-1")
    lines = text.replace("\r\n", "\n").split("\n")
    status_line = lines[0].strip()
    headers: dict[str, str] = {}
    for line in lines[1:]:
        name, sep, value = line.partition(":")
        if sep and name.strip():
            headers[name.strip().lower()] = value.strip()
    if status_line.startswith("ICY 200"):
        return Reply("stream", "v1", 200, "OK", headers)
    if status_line.startswith("SOURCETABLE 200"):
        return Reply("sourcetable", "v1", 200, "SOURCETABLE", headers)
    parts = status_line.split(" ", 2)
    if len(parts) < 2 or not parts[0].startswith("HTTP/") or not parts[1].isdigit():
        raise NtripReplyError(f"not an NTRIP reply: {_show(head[:60])}")
    status = int(parts[1])
    reason = parts[2].strip() if len(parts) > 2 else ""
    if status != 200:
        return Reply("refused", "v2", status, reason, headers)
    if "sourcetable" in headers.get("content-type", "").lower():
        return Reply("sourcetable", "v2", status, reason, headers)
    return Reply("stream", "v2", status, reason, headers)


def _show(data: bytes) -> str:
    return repr(data.decode("latin-1"))


class ChunkedDecoder:
    """HTTP/1.1 chunked transfer decoding, incrementally and in bounded memory: the
    data of a chunk is passed on as it arrives, only a size line is buffered (at most
    ``MAX_LINE`` bytes). Chunk extensions and trailers are skipped. Raises
    :class:`NtripReplyError` on a malformed size line; :attr:`done` after the last
    (zero-size) chunk."""

    MAX_LINE = 256

    def __init__(self) -> None:
        self._line = bytearray()
        self._left = 0  # data bytes left in the current chunk
        self._crlf = 0  # bytes of the CRLF after a chunk's data still to skip
        self.done = False

    def feed(self, data: bytes) -> bytes:
        out = bytearray()
        pos, n = 0, len(data)
        while pos < n and not self.done:
            if self._left:
                take = min(self._left, n - pos)
                out += data[pos : pos + take]
                self._left -= take
                pos += take
                if not self._left:
                    self._crlf = 2
                continue
            if self._crlf:
                skip = data[pos : pos + self._crlf]
                for i, b in enumerate(skip):
                    expected = b"\r\n"[2 - self._crlf + i]
                    if b != expected:
                        raise NtripReplyError("chunked body: no CRLF after a chunk's data")
                self._crlf -= len(skip)
                pos += len(skip)
                continue
            nl = data.find(b"\n", pos)
            if nl < 0:
                self._line += data[pos:]
                pos = n
                if len(self._line) > self.MAX_LINE:
                    raise NtripReplyError("chunked body: chunk size line too long")
                continue
            self._line += data[pos:nl]
            pos = nl + 1
            size_text = bytes(self._line).split(b";", 1)[0].strip()
            self._line.clear()
            try:
                size = int(size_text, 16)
            except ValueError:
                raise NtripReplyError(
                    f"chunked body: bad chunk size {_show(size_text[:20])}"
                ) from None
            if size < 0:
                raise NtripReplyError("chunked body: negative chunk size")
            if size == 0:
                self.done = True  # trailers, if any, are not needed
            self._left = size
        return bytes(out)

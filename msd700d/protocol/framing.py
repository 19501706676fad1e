"""Line framing for every text stream: raw bytes in, complete lines out.

A line ends at CR, LF, CRLF or a NUL byte. NUL counts as a terminator because receivers
and serial drivers emit bursts of NULs on power-up and after a break; treating them as
separators resynchronises at once instead of gluing the junk to the next sentence.
Empty lines are not frames and vanish without a count (CRLF is simply CR + empty line).

The buffer is bounded: a line longer than ``max_line`` bytes before its terminator (a
binary burst, a stuck transmitter) is dropped whole, up to and including the rest that
arrives before the next terminator. It is counted once as ``rejected:overlong`` and its
bytes in :attr:`LineFramer.dropped_bytes`, so memory stays at most ``max_line`` bytes
whatever is fed. Every line handed out counts as ``used``.
"""

from __future__ import annotations

import re

from msd700d.protocol.tally import Tally

__all__ = ["LineFramer"]

_TERMINATOR = re.compile(rb"[\r\n\x00]")


class LineFramer:
    """Split a byte stream into lines without terminators.

    ``feed(data)`` may be called with any chunking (a byte at a time or megabytes at
    once); the lines produced are the same.
    """

    __slots__ = ("_discarding", "_pending", "dropped_bytes", "max_line", "tally")

    def __init__(self, max_line: int = 4096) -> None:
        if max_line < 1:
            raise ValueError(f"max_line must be at least 1 byte, got {max_line!r}")
        self.max_line = max_line
        self.tally = Tally()
        self.dropped_bytes = 0
        self._pending = bytearray()
        # True while skipping the rest of an overlong line (already counted).
        self._discarding = False

    def feed(self, data: bytes) -> list[bytes]:
        """Return the lines completed by ``data`` (possibly none)."""
        if not data:
            return []
        parts = _TERMINATOR.split(data)
        if len(parts) == 1:
            self._extend(data)
            return []
        out: list[bytes] = []
        limit = self.max_line
        head = parts[0]
        if self._pending or self._discarding:
            self._end_pending(head, out)
        elif head:  # the usual chunk: starts a line and ends one (nothing pending)
            if len(head) > limit:
                self._reject(len(head))
            else:
                out.append(head)
        for part in parts[1:-1]:
            if not part:
                continue
            if len(part) > limit:
                self._reject(len(part))
            else:
                out.append(part)
        if out:
            self.tally["used"] += len(out)
        if parts[-1]:
            self._extend(parts[-1])
        return out

    def flush(self) -> list[bytes]:
        """Return the pending partial line (at end of input) and reset."""
        if self._discarding:
            self._discarding = False
            return []
        if not self._pending:
            return []
        line = bytes(self._pending)
        self._pending.clear()
        self.tally.used()
        return [line]

    def discard(self) -> int:
        """Drop the pending partial line (the link broke mid-line), counted as
        ``rejected:torn``; returns the bytes dropped."""
        n = len(self._pending)
        was_discarding = self._discarding
        self._pending.clear()
        self._discarding = False
        if n and not was_discarding:
            self.tally.rejected("torn")
            self.dropped_bytes += n
        return n

    @property
    def pending(self) -> int:
        """Bytes buffered for the current, unfinished line."""
        return len(self._pending)

    def _end_pending(self, head: bytes, out: list[bytes]) -> None:
        """A terminator arrived: ``head`` completes the pending line."""
        if self._discarding:
            self._discarding = False
            self.dropped_bytes += len(head)
            return
        if self._pending:
            self._pending += head
            line = bytes(self._pending)
            self._pending.clear()
        else:
            line = head
        if not line:
            return
        if len(line) > self.max_line:
            self._reject(len(line))
        else:
            out.append(line)

    def _extend(self, chunk: bytes) -> None:
        """Buffer a chunk that has no terminator yet, dropping the line if it outgrows
        the limit."""
        if not chunk:
            return
        if self._discarding:
            self.dropped_bytes += len(chunk)
            return
        if len(self._pending) + len(chunk) > self.max_line:
            self._reject(len(self._pending) + len(chunk))
            self._pending.clear()
            self._discarding = True
        else:
            self._pending += chunk

    def _reject(self, nbytes: int) -> None:
        self.tally.rejected("overlong")
        self.dropped_bytes += nbytes

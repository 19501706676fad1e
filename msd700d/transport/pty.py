"""A fake serial device: a pseudo-terminal whose slave side is reachable at a fixed path.

The daemon opens devices by path, often a udev symlink (``/dev/gps0``). :class:`FakePty`
plays the device side: it owns the pty master, keeps a symlink at ``link`` pointing to
the current slave (``/dev/pts/N``), and can be unplugged (master closed: the reader sees a
hang-up; the symlink disappears) and plugged in again (a new pty, the symlink repointed
atomically) — what a USB adapter does. Tests, the fake GPS / motor controller and the
simulator use it; it is not used by the daemon itself.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import select
import struct
import termios
import time
import tty
from pathlib import Path

__all__ = ["FakePty"]


class FakePty:
    """The device side of a pty, published at the symlink ``link``.

    ``write`` never blocks: like a UART nobody listens to, bytes the line discipline
    cannot take are dropped (the return value says how many went out). The slave side is
    set raw, and an fd to it is held while plugged so the pty lives across the reader's
    reopen cycles.
    """

    def __init__(self, link: str | os.PathLike[str], *, plugged: bool = True) -> None:
        self.link = Path(link)
        self.slave_path: str | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self.replugs = 0
        if plugged:
            self.replug()

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def fileno(self) -> int:
        """The master fd (e.g. for ``loop.add_reader``). Raises if unplugged."""
        if self._master is None:
            raise OSError("FakePty is unplugged")
        return self._master

    def replug(self) -> None:
        """(Re)create the pty and point ``link`` at its slave; unplugs first if needed."""
        if self.plugged:
            self.unplug(remove_link=False)
        master, slave = os.openpty()
        try:
            tty.setraw(slave)  # no echo, no CR/LF translation: bytes pass unchanged
            os.set_blocking(master, False)
            os.set_inheritable(master, False)
            slave_path = os.ttyname(slave)
            tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(slave_path)
            os.replace(tmp, self.link)  # atomic: a reader never sees the path missing
        except BaseException:
            os.close(master)
            os.close(slave)
            raise
        self._master, self._slave, self.slave_path = master, slave, slave_path
        self.replugs += 1

    def unplug(self, *, remove_link: bool = True) -> None:
        """Close the pty (the reader gets a hang-up); by default the path disappears too."""
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        if remove_link:
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()

    def write(self, data: bytes) -> int:
        """Send ``data`` to whoever has the device open; returns the bytes accepted."""
        if self._master is None:
            return 0
        sent = 0
        view = memoryview(data)
        while sent < len(data):
            try:
                n = os.write(self._master, view[sent:])
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break  # EIO: no slave side at the moment
            sent += n
        return sent

    def pending(self) -> int:
        """Bytes written that the reader has not read yet (0 when unplugged)."""
        if self._slave is None:
            return 0
        try:
            buf = fcntl.ioctl(self._slave, termios.FIONREAD, b"\0\0\0\0")
        except OSError:
            return 0
        return int(struct.unpack("i", buf)[0])

    def read(self, n: int = 65536, timeout: float = 1.0) -> bytes:
        """Bytes the reader wrote to the device, waiting up to ``timeout``; b"" if none."""
        if self._master is None:
            return b""
        ready, _, _ = select.select([self._master], [], [], timeout)
        if not ready:
            return b""
        try:
            return os.read(self._master, n)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return b""  # EIO while no slave is open

    def read_until(self, marker: bytes, timeout: float = 1.0) -> bytes:
        """Read until ``marker`` has been seen or ``timeout`` has passed; returns all read."""
        buf = bytearray()
        deadline = time.monotonic() + timeout
        while marker not in buf:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            buf += self.read(timeout=left)
        return bytes(buf)

    def close(self) -> None:
        self.unplug()

    def __enter__(self) -> FakePty:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

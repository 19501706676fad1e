"""A serial port that survives unplugging: raw byte chunks in, bytes out. No formats.

:class:`SerialPort` keeps a device open for as long as it is iterated: a missing device
is waited for, a read error / zero-length read / hang-up (pyserial reports all three as
``SerialException``) closes the port and reopens it with a capped exponential backoff,
and with ``baud="auto"`` each (re)open tries the rates in turn until the caller's probe
accepts what arrives. State changes (``idle``, ``waiting``, ``probing``, ``open``,
``closed``) are reported once each through ``on_state(old, new)``, never per retry.

Built on pyserial-asyncio-fast: opening and closing run in an executor, and a reopen
waits for the old transport's ``connection_lost`` (the fd is really closed by then).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import os
import termios
from collections.abc import AsyncGenerator, AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import serial
import serial_asyncio_fast

__all__ = ["DEFAULT_BAUDS", "PortCounters", "SerialPort"]

DEFAULT_BAUDS: tuple[int, ...] = (4800, 9600, 19200, 38400, 57600, 115200)

# Flow control towards a slow consumer: pause reading above this many queued chunks (each
# at most 1 KiB from the transport), resume below the low mark.
_HIGH_CHUNKS = 256
_LOW_CHUNKS = 64
_PROBE_KEEP = 4096  # bytes of probe input kept (a few NMEA sentences)
_CLOSE_TIMEOUT = 2.0  # seconds to wait for a closing transport's connection_lost

# What opening a device or setting its rate raises when the device goes away in the
# middle (a USB adapter unplugged, a pty hung up): pyserial turns most errors into
# SerialException, but a tcsetattr or tcflush that fails raises termios.error, which is
# not an OSError. Each is a failed open (or probe), never the end of the port.
_DEVICE_ERRORS = (serial.SerialException, OSError, ValueError, termios.error)


@dataclass(slots=True)
class PortCounters:
    """Cumulative counters, for the status command."""

    opens: int = 0  # successful opens
    open_failures: int = 0  # failed open attempts (device missing, busy, …)
    reconnects: int = 0  # opens after the first
    read_errors: int = 0  # links lost to an error (unplug, hang-up, zero-length read)
    bytes_in: int = 0
    bytes_out: int = 0
    writes_dropped: int = 0  # write() calls dropped: port absent or output buffer full
    probe_rounds_failed: int = 0  # full passes over the baud list without a valid probe
    reprobes: int = 0  # auto baud: probing again after data stopped looking valid
    handler_errors: int = 0  # chunks whose handler raised (a bug there; reading goes on)
    faults: int = 0  # links ended by an unexpected error in the port itself (reopened)


class _Link(asyncio.Protocol):
    """One open of the device: queues what the transport delivers."""

    def __init__(self, loop: asyncio.AbstractEventLoop, rate: int) -> None:
        self.rate = rate  # the baud rate the device is set to
        self.queue: asyncio.Queue[bytes | None] = asyncio.Queue()
        self.lost: asyncio.Future[Exception | None] = loop.create_future()
        self.transport: serial_asyncio_fast.SerialTransport | None = None
        self.paused = False
        self.got_data = False
        #: While set, data goes to this function from the transport's read callback
        #: instead of the queue (see :meth:`SerialPort.feed`).
        self.deliver: Callable[[bytes], None] | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def data_received(self, data: bytes) -> None:
        deliver = self.deliver
        if deliver is not None:
            deliver(data)
            return
        self.queue.put_nowait(data)
        if not self.paused and self.queue.qsize() > _HIGH_CHUNKS and self.transport is not None:
            self.paused = True
            self.transport.pause_reading()

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.lost.done():
            self.lost.set_result(exc)
        self.queue.put_nowait(None)  # end of this link, after any data still queued

    async def next_chunk(self, timeout: float | None = None) -> bytes | None:
        """The next chunk; None when the link is gone; TimeoutError after ``timeout``."""
        if timeout is None:
            data = await self.queue.get()
        else:
            async with asyncio.timeout(timeout):
                data = await self.queue.get()
        if self.paused and self.queue.qsize() < _LOW_CHUNKS and self.transport is not None:
            self.paused = False
            self.transport.resume_reading()
        return data

    def take_queued(self) -> list[bytes]:
        """The chunks queued so far, in order (the end marker stays queued)."""
        out = []
        while self.queue.qsize():
            data = self.queue.get_nowait()
            if data is None:
                self.queue.put_nowait(None)
                break
            out.append(data)
        if self.paused and self.transport is not None:
            self.paused = False
            self.transport.resume_reading()
        return out

    def drain(self) -> None:
        """Forget queued data (received at a baud rate we are leaving)."""
        while self.queue.qsize():
            if self.queue.get_nowait() is None:
                self.queue.put_nowait(None)  # keep the end marker
                return

    def abort(self) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.abort()


_READ_SIZE = 4096  # bytes per read: a burst of NMEA at 115200 baud in one call


class _Transport(serial_asyncio_fast.SerialTransport):
    """-fast's transport, reading with one ``read`` per readable event. pyserial's
    ``read`` on a non-blocking port costs a ``select`` and a timeout object besides the
    ``read``; the event loop has already said the fd is readable. Errors are pyserial's:
    a failed read or a zero-length one (a hang-up) closes the link with a
    ``SerialException``, which the port reports and reopens after.

    A chunk goes straight to the link's ``deliver`` when one is set (the daemon's
    path): this runs at every line, from caches the 10 ms since the last one have
    cooled, so each Python call it saves is worth more than it looks."""

    def __init__(self, loop: asyncio.AbstractEventLoop, protocol: _Link, device: serial.Serial):
        super().__init__(loop, protocol, device)
        self._link = protocol
        self._fd: int = device.fileno()  # fixed for the transport's life

    def _read_ready(self) -> None:
        try:
            data = os.read(self._fd, _READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except (OSError, serial.SerialException) as exc:
            self._close(exc=serial.SerialException(f"read failed: {exc}"))
            return
        if not data:
            self._close(
                exc=serial.SerialException(
                    "device reports readiness to read but returned no data "
                    "(device disconnected or multiple access on port?)"
                )
            )
            return
        deliver = self._link.deliver
        if deliver is not None:
            deliver(data)
        else:
            self._link.data_received(data)


_REPROBE = b""  # queued by the read callback: the data stopped passing the probe


class _Watch:
    """Auto baud: is what arrives still valid? Checked once a second on the last 4 KiB,
    so the cost is nil at any rate."""

    def __init__(self, port: SerialPort, link: _Link) -> None:
        self.port = port
        self.link = link
        self.loop = asyncio.get_running_loop()
        self.recent = bytearray()
        self.last_ok = self.next_check = self.loop.time()

    def reset(self) -> None:
        self.recent.clear()
        self.last_ok = self.next_check = self.loop.time()

    def lost(self, data: bytes) -> bool:
        """Whether the data has not passed the probe for ``reprobe_after`` seconds."""
        recent = self.recent
        recent += data
        del recent[:-_PROBE_KEEP]
        now = self.loop.time()
        if now < self.next_check:
            return False
        self.next_check = now + 1.0
        port = self.port
        if port.probe(bytes(recent)):  # type: ignore[misc]
            self.last_ok = now
            recent.clear()
            return False
        if now - self.last_ok <= port.reprobe_after:  # type: ignore[operator]
            return False
        port.counters.reprobes += 1
        port.last_error = f"no valid data for {now - self.last_ok:.0f} s at {self.link.rate} baud"
        return True


def _clear_hupcl(transport: asyncio.BaseTransport, port: SerialPort) -> None:
    """Keep DTR up when the port is closed. Opening a tty raises DTR, and with HUPCL (the
    usual default) closing drops it; an Arduino's auto-reset circuit resets the board on
    the next rise, so every daemon restart would reset the motor controller — on a
    moving robot. Without HUPCL, DTR stays up from the first open (which still resets a
    freshly plugged board: that is its circuit) across restarts."""
    try:
        fd = transport.serial.fileno()  # type: ignore[attr-defined]
        attrs = termios.tcgetattr(fd)
        if attrs[2] & termios.HUPCL:
            attrs[2] &= ~termios.HUPCL
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except (AttributeError, OSError, termios.error) as exc:
        port.last_error = f"cannot keep DTR up (HUPCL): {exc}"


class SerialPort:
    """A device path kept open across unplugs, read as raw chunks (see module docstring).

    ``device`` may be a symlink (udev name, pty link); it is resolved at every open.
    ``baud="auto"`` requires ``probe``: a function of the bytes received so far (at most
    the last 4 KiB) that says whether they look valid at the current rate; each rate gets
    ``probe_timeout`` seconds. The first rate tried is the last one that passed. While
    open, data that keeps arriving but has not passed the probe for ``reprobe_after``
    seconds (the device came back at another rate without an unplug, e.g. a receiver on
    a fixed UART reset to its default) starts probing again; silence never does.

    Silence is not an error here (a port may legitimately be quiet); the caller tracks
    the age of the last frame. Nothing a device does ends the iteration: an error that
    is not one of the known device errors ends the link as a read error would (counted
    in ``faults``, told to ``on_error``) and the port reopens. Iterate with
    ``contextlib.aclosing`` or call :meth:`close` so the device is released when the
    consumer stops early.
    """

    def __init__(
        self,
        device: str,
        baud: int | Literal["auto"],
        *,
        on_state: Callable[[str, str], None] | None = None,
        backoff_initial: float = 0.1,
        backoff_max: float = 2.0,
        probe: Callable[[bytes], bool] | None = None,
        bauds: Sequence[int] = DEFAULT_BAUDS,
        probe_timeout: float = 2.5,
        reprobe_after: float | None = 10.0,
        max_write_buffer: int = 16384,
        hold_dtr: bool = False,
        on_error: Callable[[str, Exception], None] | None = None,
    ) -> None:
        if baud == "auto":
            if probe is None:
                raise ValueError('baud="auto" needs a probe function')
            if not bauds:
                raise ValueError('baud="auto" needs a non-empty list of rates')
        elif not isinstance(baud, int) or isinstance(baud, bool) or baud <= 0:
            raise ValueError(f'baud must be a positive integer or "auto", got {baud!r}')
        if not 0 < backoff_initial <= backoff_max:
            raise ValueError("need 0 < backoff_initial <= backoff_max")
        self.device = device
        self.auto = baud == "auto"
        self.bauds = tuple(bauds)
        #: The rate in use, or last found by probing (None until then).
        self.baud: int | None = None if baud == "auto" else baud
        self.on_state = on_state
        #: Told ``("handler", exc)`` when the sink raised, ``("fault", exc)`` when an
        #: unexpected error ended a link (both counted; the port goes on either way).
        self.on_error = on_error
        self.backoff_initial = backoff_initial
        self.backoff_max = backoff_max
        self.probe = probe
        self.probe_timeout = probe_timeout
        self.reprobe_after = reprobe_after
        self.max_write_buffer = max_write_buffer
        self.hold_dtr = hold_dtr
        self.counters = PortCounters()
        #: The most recent open/read/probe error (kept after recovery, for the status).
        self.last_error: str | None = None
        self._state = "idle"
        self._link: _Link | None = None
        self._closed = False
        self._iterating = False
        self._wake = asyncio.Event()
        self._serve_task: asyncio.Task[None] | None = None

    # -- public -----------------------------------------------------------------------

    @property
    def state(self) -> str:
        return self._state

    def chunks(self) -> AsyncIterator[bytes]:
        """Raw byte chunks from the device, across unplugs, until :meth:`close`."""
        return self._run(None)

    async def feed(self, sink: Callable[[bytes], None]) -> None:
        """The same chunks as :meth:`chunks`, each handed to ``sink`` from the transport's
        read callback — no queue, no task wake-up per chunk — until :meth:`close`.

        ``sink`` runs inside the event loop's reader callback, so it must not block. An
        exception from it loses that chunk only: it is counted (``handler_errors``),
        passed to ``on_error`` and reading goes on. Opening, reconnecting and baud
        probing are those of :meth:`chunks` (they run in the task that awaits this)."""
        async for _ in self._run(sink):
            pass  # pragma: no cover - the sink path yields nothing

    async def _run(self, sink: Callable[[bytes], None] | None) -> AsyncIterator[bytes]:
        """Open, read, reopen: the chunks are yielded, or given to ``sink`` if set."""
        if self._iterating:
            raise RuntimeError(f"{self.device}: chunks() is already being iterated")
        self._iterating = True
        backoff = self.backoff_initial
        try:
            while not self._closed:
                link = await self._open()
                if link is not None and self._closed:  # close() came during the open
                    await self._drop(link)
                    break
                if link is None:
                    self._set_state("waiting")
                    await self._pause(backoff)
                    backoff = min(backoff * 2, self.backoff_max)
                    continue
                try:
                    async with contextlib.aclosing(self._read_link(link, sink)) as chunks:
                        async for data in chunks:
                            yield data
                except Exception as exc:
                    # A bug or an error no device should raise: the link ends as an
                    # unplug would, said once, and the port reopens after the backoff.
                    self.counters.faults += 1
                    self.last_error = f"{type(exc).__name__}: {exc}"
                    link.got_data = False
                    self._tell("fault", exc)
                finally:
                    await self._drop(link)
                if self._closed:
                    break
                self._set_state("waiting")
                if link.got_data:
                    backoff = self.backoff_initial  # it worked: reopen at once
                else:
                    # Opens but yields nothing: do not spin on it.
                    await self._pause(backoff)
                    backoff = min(backoff * 2, self.backoff_max)
        finally:
            self._iterating = False
            self._set_state("closed" if self._closed else "idle")

    async def _read_link(
        self, link: _Link, sink: Callable[[bytes], None] | None
    ) -> AsyncGenerator[bytes, None]:
        """One open link until it is lost: probe (auto baud), then its chunks, re-probing
        when the data stops passing the probe."""
        if self.auto:
            self._set_state("probing")
            first = await self._find_baud(link)
            if first is None:
                return  # lost or closed while probing
            self._set_state("open")
            if sink is None:
                yield first
            else:
                self._hand(sink, first)
        else:
            self._set_state("open")
        watch = _Watch(self, link) if self.auto and self.reprobe_after is not None else None
        while True:
            if sink is None:
                data = await link.next_chunk()
                if data is None:
                    return  # link lost (or closed by us)
                link.got_data = True
                self.counters.bytes_in += len(data)
                yield data
                if watch is None or not watch.lost(data):
                    continue
            elif not await self._deliver(link, sink, watch):
                return  # link lost (or closed by us)
            self._set_state("probing")
            first = await self._find_baud(link)
            if first is None:
                return
            self._set_state("open")
            watch.reset()  # type: ignore[union-attr]  # only a watch reprobes
            if sink is None:
                yield first
            else:
                self._hand(sink, first)

    def _hand(self, sink: Callable[[bytes], None], data: bytes) -> None:
        """``sink(data)``; what it raises costs that chunk only (counted, told)."""
        try:
            sink(data)
        except Exception as exc:
            self._handler_failed(exc)

    def _handler_failed(self, exc: Exception) -> None:
        self.counters.handler_errors += 1
        self.last_error = f"input handler failed: {type(exc).__name__}: {exc}"
        self._tell("handler", exc)

    def _tell(self, kind: str, exc: Exception) -> None:
        if self.on_error is not None:
            with contextlib.suppress(Exception):  # the reporter must not end the port
                self.on_error(kind, exc)

    async def _deliver(
        self, link: _Link, sink: Callable[[bytes], None], watch: _Watch | None
    ) -> bool:
        """Hand ``link``'s chunks to ``sink`` from its read callback until the link is
        lost (False) or, with auto baud, the data stops passing the probe (True)."""
        counters = self.counters
        failed = self._handler_failed

        def deliver(data: bytes) -> None:
            link.got_data = True
            counters.bytes_in += len(data)
            try:
                sink(data)
            except Exception as exc:  # in the loop's callback: count it, read on
                failed(exc)
            if watch is not None and watch.lost(data):
                link.deliver = None  # what follows is queued for the probe
                link.queue.put_nowait(_REPROBE)

        link.deliver = deliver
        try:
            for data in link.take_queued():  # arrived before the switch
                link.data_received(data)
            return await link.next_chunk() is not None
        finally:
            link.deliver = None

    async def write(self, data: bytes) -> bool:
        """Queue ``data`` for the device without waiting for it to go out.

        Dropped (counted in ``writes_dropped``, returns False) while the port is not open
        or when more than ``max_write_buffer`` bytes are already waiting. If nobody
        iterates :meth:`chunks`, the first call starts a task that keeps the port open
        (discarding its input).
        """
        if not self._iterating and self._serve_task is None and not self._closed:
            self._serve_task = asyncio.get_running_loop().create_task(self._serve())
        return self.write_nowait(data)

    def write_nowait(self, data: bytes, max_buffer: int | None = None) -> bool:
        """Queue ``data`` whole, or drop it whole: the same rules as :meth:`write`, with
        ``max_buffer`` (if given) in place of ``max_write_buffer``, for a port someone
        iterates. One call is one ``transport.write``: the transport sends buffers in
        order and whole, so what one call queues is never interleaved with another's
        bytes (RTCM frames to a receiver that also gets other writes)."""
        limit = self.max_write_buffer if max_buffer is None else max_buffer
        link = self._link
        tr = link.transport if link is not None else None
        if (
            tr is None
            or self._state != "open"
            or tr.is_closing()
            or tr.get_write_buffer_size() + len(data) > limit
        ):
            self.counters.writes_dropped += 1
            return False
        tr.write(data)
        self.counters.bytes_out += len(data)
        return True

    def close(self) -> None:
        """Stop: the open link is aborted and :meth:`chunks` ends. Idempotent."""
        self._closed = True
        self._wake.set()
        if self._link is not None:
            self._link.abort()
        if not self._iterating:
            self._set_state("closed")

    async def wait_closed(self) -> None:
        """After :meth:`close`: wait until the device fd is closed and iteration ended."""
        link = self._link
        if link is not None:
            await link.lost
        if self._serve_task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await self._serve_task

    # -- internals --------------------------------------------------------------------

    def _set_state(self, new: str) -> None:
        old, self._state = self._state, new
        if old != new and self.on_state is not None:
            try:
                self.on_state(old, new)
            except Exception as exc:  # the listener's bug (the rosserial host decodes here)
                self._handler_failed(exc)

    async def _pause(self, delay: float) -> None:
        """Sleep ``delay`` seconds, or less if :meth:`close` is called."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(delay):
                await self._wake.wait()

    async def _serve(self) -> None:
        async for _ in self.chunks():
            pass

    async def _open(self) -> _Link | None:
        loop = asyncio.get_running_loop()
        baud = self.baud if self.baud is not None else self.bauds[0]
        link = _Link(loop, baud)
        device = None
        try:
            # exclusive: flock the device, so a second daemon cannot split its stream.
            if "://" in self.device:  # a pyserial URL (socket://, rfc2217://…)
                transport, _ = await serial_asyncio_fast.create_serial_connection(
                    loop, lambda: link, self.device, baudrate=baud, exclusive=True
                )
            else:
                device = await loop.run_in_executor(
                    None,
                    functools.partial(
                        serial.serial_for_url, self.device, baudrate=baud, exclusive=True
                    ),
                )
                # Sets the port non-blocking: one more tcsetattr, which can fail too.
                transport = _Transport(loop, link, device)
        except Exception as exc:
            if device is not None:  # opened, then gone before the transport took it
                with contextlib.suppress(Exception):
                    device.close()
            self.counters.open_failures += 1
            if isinstance(exc, _DEVICE_ERRORS):
                self.last_error = str(exc)
            else:  # not a device's error: a bug, said as a fault; the port waits, retries
                self.counters.faults += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                self._tell("fault", exc)
            return None
        self.counters.opens += 1
        if self.counters.opens > 1:
            self.counters.reconnects += 1
        if self.hold_dtr:
            _clear_hupcl(transport, self)
        link.transport = transport  # connection_made comes later, via call_soon
        self._link = link
        return link

    async def _drop(self, link: _Link) -> None:
        """Close ``link`` and wait until its fd is really closed (a -fast requirement)."""
        link.abort()
        try:
            # Bounded: if -fast's closing task was cancelled (loop shutdown), connection_lost
            # never comes, and waiting forever would hang the shutdown.
            async with asyncio.timeout(_CLOSE_TIMEOUT):
                exc = await asyncio.shield(link.lost)
        except TimeoutError:
            exc = None
            self.last_error = "close did not complete"
        if exc is not None:
            self.counters.read_errors += 1
            self.last_error = str(exc)
        if self._link is link:
            self._link = None

    async def _find_baud(self, link: _Link) -> bytes | None:
        """Try the rates until the probe passes; the bytes that passed, or None if the
        link went away or the port was closed first."""
        assert self.probe is not None
        loop = asyncio.get_running_loop()
        current = link.rate
        order = [current, *(b for b in self.bauds if b != current)]
        while True:
            for rate in order:
                if rate != current:
                    tr = link.transport
                    if tr is None or tr.is_closing():
                        return None
                    try:
                        tr.serial.baudrate = rate  # type: ignore[union-attr]  # tcsetattr
                    except _DEVICE_ERRORS as exc:
                        self.last_error = f"cannot set {rate} baud: {exc}"
                        return None
                    current = link.rate = rate
                    link.drain()
                seen = bytearray()
                deadline = loop.time() + self.probe_timeout
                while (left := deadline - loop.time()) > 0:
                    try:
                        data = await link.next_chunk(left)
                    except TimeoutError:
                        break
                    if data is None or self._closed:
                        return None
                    self.counters.bytes_in += len(data)
                    seen += data
                    del seen[:-_PROBE_KEEP]
                    if self.probe(bytes(seen)):
                        self.baud = rate
                        link.got_data = True
                        return bytes(seen)
            self.counters.probe_rounds_failed += 1
            self.last_error = f"no valid data at any of {list(self.bauds)} baud"

"""SerialPort on real pseudo-terminals: symlinked paths, unplug/replug, waiting for a
missing device, baud probing, output writes. Everything waits on events with timeouts."""

from __future__ import annotations

import asyncio
import contextlib
import termios
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import break_next_link, eventually_blocking

from msd700d.transport.pty import FakePty
from msd700d.transport.serial import SerialPort

TIMEOUT = 5.0
FAST = {"backoff_initial": 0.005, "backoff_max": 0.05}


class Watch:
    """Records state changes and received bytes; lets a test wait for a condition."""

    def __init__(self) -> None:
        self.states: list[tuple[str, str]] = []
        self.data = bytearray()
        self.in_task: list[bool] = []  # per chunk: handed over in a task, or in a callback
        self._event = asyncio.Event()

    def on_state(self, old: str, new: str) -> None:
        self.states.append((old, new))
        self._event.set()

    def got(self, chunk: bytes) -> None:
        self.data += chunk
        self.in_task.append(asyncio.current_task() is not None)
        self._event.set()

    @property
    def state(self) -> str:
        return self.states[-1][1] if self.states else "idle"

    async def until(self, pred: Callable[[], bool], timeout: float = TIMEOUT) -> None:
        """Wait until ``pred()`` holds: re-checked on every state change or chunk, and
        every 10 ms for conditions on counters; fails after ``timeout``."""
        async with asyncio.timeout(timeout):
            while not pred():
                self._event.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._event.wait(), 0.01)

    async def until_state(self, state: str) -> None:
        await self.until(lambda: self.state == state)


# The two ways to read a port: iterating its chunks, or having them fed to a callback.
MODES = pytest.mark.parametrize("feed", [False, True], ids=["chunks", "feed"])


@contextlib.asynccontextmanager
async def reading(port: SerialPort, watch: Watch, feed: bool = False):  # type: ignore[no-untyped-def]
    async def consume() -> None:
        if feed:
            await port.feed(watch.got)
            return
        async with contextlib.aclosing(port.chunks()) as chunks:
            async for chunk in chunks:
                watch.got(chunk)

    task = asyncio.create_task(consume())
    try:
        yield task
    finally:
        port.close()
        await asyncio.wait_for(task, TIMEOUT)
        await port.wait_closed()


def line_speed(fake: FakePty) -> int:
    """The pty's current input speed constant (termios.Bxxxx), as the port set it."""
    assert fake._slave is not None
    return termios.tcgetattr(fake._slave)[4]


@MODES
async def test_reads_bytes_through_a_symlink(tmp_path: Path, feed: bool) -> None:
    link = tmp_path / "gps0"
    with FakePty(link) as fake:
        assert link.is_symlink() and Path(fake.slave_path or "").exists()
        watch = Watch()
        port = SerialPort(str(link), 9600, on_state=watch.on_state, **FAST)
        async with reading(port, watch, feed):
            await watch.until_state("open")
            assert line_speed(fake) == termios.B9600
            payload = bytes(range(256)) * 8  # binary-clean, larger than one read
            assert fake.write(payload) == len(payload)
            await watch.until(lambda: len(watch.data) >= len(payload))
            assert bytes(watch.data) == payload
        assert port.counters.bytes_in == len(payload) and port.counters.opens == 1
    # Fed: every chunk was handled in the transport's read callback, with no task woken.
    assert watch.in_task and set(watch.in_task) == {not feed}
    assert watch.states == [("idle", "open"), ("open", "closed")]
    assert port.state == "closed"


@MODES
@pytest.mark.parametrize("remove_link", [True, False], ids=["path-gone", "path-stale"])
async def test_unplug_then_replug_recovers(tmp_path: Path, remove_link: bool, feed: bool) -> None:
    link = tmp_path / "odo0"
    with FakePty(link) as fake:
        watch = Watch()
        port = SerialPort(str(link), 57600, on_state=watch.on_state, **FAST)
        async with reading(port, watch, feed):
            await watch.until_state("open")
            fake.write(b"before\n")
            await watch.until(lambda: b"before\n" in watch.data)

            fake.unplug(remove_link=remove_link)
            await watch.until_state("waiting")
            # Retries happen, but the state is reported once.
            await watch.until(lambda: port.counters.open_failures >= 3)
            assert watch.states[-1] == ("open", "waiting")

            fake.replug()
            await watch.until_state("open")
            fake.write(b"after\n")
            await watch.until(lambda: b"after\n" in watch.data)
        assert bytes(watch.data) == b"before\nafter\n"
        c = port.counters
        assert (c.opens, c.reconnects, c.read_errors) == (2, 1, 1)
        assert port.last_error is not None
    assert watch.states == [
        ("idle", "open"),
        ("open", "waiting"),
        ("waiting", "open"),
        ("open", "closed"),
    ]


class HangUpOnce:
    """Wraps a termios-level call so that, once armed, the device is unplugged just
    before the call runs: the call then fails on a real hung-up pty, as it does when a
    USB adapter goes away in the middle of an open or a baud change."""

    def __init__(self, fake: FakePty, call: Callable[..., object]) -> None:
        self.fake = fake
        self.call = call
        self.armed = False
        self.fired = 0

    def __call__(self, *args: object) -> object:
        if self.armed:
            self.armed = False
            self.fired += 1
            self.fake.unplug(remove_link=False)
        return self.call(*args)


@MODES
async def test_a_hang_up_in_the_middle_of_the_open_is_a_failed_open(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, feed: bool
) -> None:
    """pyserial's open ends with tcflush, which raises termios.error (not an OSError) on
    a device hung up since the open(2). That must be a failed open like any other: the
    port waits for the device and reads on, its iteration never ends."""
    import serial.serialposix

    link = tmp_path / "odo0"
    with FakePty(link) as fake:
        hang = HangUpOnce(fake, serial.serialposix.Serial._reset_input_buffer)
        monkeypatch.setattr(serial.serialposix.Serial, "_reset_input_buffer", lambda s: hang(s))
        watch = Watch()
        port = SerialPort(str(link), 57600, on_state=watch.on_state, **FAST)
        async with reading(port, watch, feed) as task:
            await watch.until_state("open")
            fake.write(b"before\n")
            await watch.until(lambda: b"before\n" in watch.data)
            hang.armed = True
            fake.unplug(remove_link=False)  # the link stays: the reopen finds the device
            fake.replug()  # and hangs it up in the middle of the open (armed)
            await watch.until(lambda: hang.fired == 1)
            await watch.until(lambda: port.counters.open_failures >= 1)
            assert not task.done()
            fake.replug()
            await watch.until_state("open")
            fake.write(b"after\n")
            await watch.until(lambda: b"after\n" in watch.data)
        assert task.exception() is None
        assert port.counters.faults == 0  # a known device error, not a fault


@MODES
async def test_a_hang_up_while_the_probe_sets_a_rate_ends_the_link_not_the_port(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, feed: bool
) -> None:
    """Setting the next rate while probing: tcgetattr passes, the device goes, the
    tcsetattr fails with termios.error. The link ends; the port reopens and probes."""
    link = tmp_path / "gps"
    with FakePty(link) as fake:
        hang = HangUpOnce(fake, termios.tcsetattr)
        monkeypatch.setattr(termios, "tcsetattr", hang)
        good = False

        def probe(data: bytes) -> bool:
            if not good:
                hang.armed = True  # the next rate change meets a hung-up device
            return good and b"$GPTXT" in data

        watch = Watch()
        port = SerialPort(
            str(link), "auto", on_state=watch.on_state, probe=probe, bauds=(4800, 9600),
            probe_timeout=0.05, **FAST,
        )  # fmt: skip
        feeder = asyncio.create_task(feed_until_cancelled(fake, b"$GPTXT,hello*00\r\n"))
        try:
            async with reading(port, watch, feed) as task:
                await watch.until(lambda: hang.fired == 1)
                await watch.until(lambda: port.counters.open_failures >= 1)
                assert not task.done()
                good = True
                hang.armed = False
                fake.replug()
                await watch.until_state("open")
                await watch.until(lambda: b"$GPTXT" in watch.data)
        finally:
            feeder.cancel()
        assert task.exception() is None
        assert port.counters.opens >= 2 and port.counters.faults == 0


@pytest.mark.parametrize("baud", [57600, "auto"], ids=["in-callback", "probed-first-chunk"])
async def test_a_handler_that_raises_costs_its_chunk_only(tmp_path: Path, baud: int | str) -> None:
    """Fed chunks run the source's handler inside the read callback (or, for the chunk
    that passed the probe, in the port's task). A handler bug must not end the reading:
    the chunk is counted as a handler error, told to on_error, and reading goes on."""
    link = tmp_path / "dev"
    errors: list[tuple[str, str]] = []
    with FakePty(link) as fake:
        watch = Watch()

        def sink(chunk: bytes) -> None:
            if b"boom" in chunk:
                raise RuntimeError("handler bug")
            watch.got(chunk)

        port = SerialPort(
            str(link),
            baud,  # type: ignore[arg-type]
            on_state=watch.on_state,
            on_error=lambda kind, exc: errors.append((kind, str(exc))),
            probe=lambda data: b"boom" in data,
            **FAST,
        )
        task = asyncio.create_task(port.feed(sink))
        try:
            if baud == "auto":
                await watch.until_state("probing")
            else:
                await watch.until_state("open")
            fake.write(b"boom\n")  # the auto-baud probe passes on it: its first chunk
            await watch.until(lambda: port.counters.handler_errors == 1)
            fake.write(b"fine\n")
            await watch.until(lambda: b"fine\n" in watch.data)
            assert not task.done() and port.state == "open"
        finally:
            port.close()
            await asyncio.wait_for(task, TIMEOUT)
        assert errors == [("handler", "handler bug")]
        assert "RuntimeError: handler bug" in (port.last_error or "")
        assert port.counters.opens == 1 and port.counters.faults == 0


async def test_an_unexpected_error_in_the_port_ends_the_link_and_the_port_reopens(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Whatever the link's code raises besides the device errors (a bug): counted as a
    fault, told, the link dropped and reopened after the backoff — never the end."""
    link = tmp_path / "dev"
    errors: list[str] = []
    break_next_link(monkeypatch, KeyError("a bug"))
    with FakePty(link) as fake:
        watch = Watch()
        port = SerialPort(
            str(link), 9600, on_state=watch.on_state,
            on_error=lambda kind, exc: errors.append(kind), **FAST,
        )  # fmt: skip
        async with reading(port, watch, feed=True) as task:
            await watch.until(lambda: port.counters.opens == 2)
            await watch.until_state("open")
            fake.write(b"after\n")
            await watch.until(lambda: b"after\n" in watch.data)
            assert not task.done()
        assert errors == ["fault"] and port.counters.faults == 1
        assert "KeyError" in (port.last_error or "")
        assert watch.states[:3] == [("idle", "open"), ("open", "waiting"), ("waiting", "open")]


async def test_repeated_unplugs(tmp_path: Path) -> None:
    link = tmp_path / "dev"
    with FakePty(link) as fake:
        watch = Watch()
        port = SerialPort(str(link), 9600, on_state=watch.on_state, **FAST)
        async with reading(port, watch):
            for i in range(5):
                await watch.until_state("open")
                msg = b"round %d\n" % i
                fake.write(msg)
                await watch.until(lambda msg=msg: watch.data.endswith(msg))  # type: ignore[misc]
                fake.unplug()
                await watch.until_state("waiting")
                fake.replug()
            await watch.until_state("open")
        assert port.counters.reconnects == 5


async def test_missing_device_at_start_is_waited_for(tmp_path: Path) -> None:
    link = tmp_path / "later"
    watch = Watch()
    port = SerialPort(str(link), 4800, on_state=watch.on_state, **FAST)
    async with reading(port, watch):
        await watch.until(lambda: port.counters.open_failures >= 3)
        assert watch.states == [("idle", "waiting")]
        assert "No such file" in (port.last_error or "")
        with FakePty(link) as fake:
            await watch.until_state("open")
            fake.write(b"hello")
            await watch.until(lambda: watch.data == b"hello")
    assert watch.states == [("idle", "waiting"), ("waiting", "open"), ("open", "closed")]


async def test_close_while_waiting_ends_promptly(tmp_path: Path) -> None:
    watch = Watch()
    port = SerialPort(str(tmp_path / "never"), 9600, on_state=watch.on_state, backoff_max=60)
    async with reading(port, watch) as task:
        await watch.until_state("waiting")
    assert task.done() and port.state == "closed"


async def test_chunks_cannot_be_iterated_twice(tmp_path: Path) -> None:
    watch = Watch()
    port = SerialPort(str(tmp_path / "x"), 9600, on_state=watch.on_state, **FAST)
    async with reading(port, watch):
        await watch.until_state("waiting")
        with pytest.raises(RuntimeError, match="already"):
            await anext(port.chunks())


@pytest.mark.parametrize(
    "kwargs",
    [
        {"baud": "auto"},  # no probe
        {"baud": 0},
        {"baud": "9600"},
        {"baud": 9600, "backoff_initial": 0.0},
        {"baud": "auto", "probe": bool, "bauds": ()},
    ],
)
def test_bad_arguments_raise(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        SerialPort("/dev/null", **kwargs)  # type: ignore[arg-type]


# --- baud probing -----------------------------------------------------------------------


async def feed_until_cancelled(fake: FakePty, line: bytes) -> None:
    """The device talks continuously, like a GPS (paced by the loop, not a tuned sleep)."""
    while True:
        fake.write(line)
        await asyncio.sleep(0.005)


@MODES
async def test_auto_baud_tries_rates_until_the_probe_passes_and_keeps_it(
    tmp_path: Path, feed: bool
) -> None:
    link = tmp_path / "gps"
    speeds = {termios.B4800: 4800, termios.B9600: 9600, termios.B19200: 19200}
    with FakePty(link) as fake:
        probed: list[int] = []

        def probe(data: bytes) -> bool:
            # A pty passes bytes at any "rate", so the probe accepts only when the line
            # is really set to 19200 (read back from the pty's termios).
            rate = speeds.get(line_speed(fake), 0)
            if not probed or probed[-1] != rate:
                probed.append(rate)
            return rate == 19200 and b"$GPTXT" in data

        watch = Watch()
        port = SerialPort(
            str(link),
            "auto",
            on_state=watch.on_state,
            probe=probe,
            bauds=(4800, 9600, 19200, 38400),
            probe_timeout=0.1,
            **FAST,
        )
        feeder = asyncio.create_task(feed_until_cancelled(fake, b"$GPTXT,hello*00\r\n"))
        try:
            async with reading(port, watch, feed):
                await watch.until_state("open")
                assert probed == [4800, 9600, 19200]
                assert port.baud == 19200
                # The bytes that passed the probe are delivered, not swallowed.
                await watch.until(lambda: watch.data.startswith(b"$GPTXT"))

                # After a replug the last good rate is tried first.
                probed.clear()
                fake.unplug()
                await watch.until_state("waiting")
                fake.replug()
                await watch.until_state("open")
                assert probed == [19200]
        finally:
            feeder.cancel()
        assert watch.states[:3] == [("idle", "probing"), ("probing", "open"), ("open", "waiting")]
        assert watch.states[3:] == [
            ("waiting", "probing"),
            ("probing", "open"),
            ("open", "closed"),
        ]


async def test_auto_baud_that_never_matches_keeps_probing_quietly(tmp_path: Path) -> None:
    link = tmp_path / "noise"
    with FakePty(link) as fake:
        calls = 0

        def probe(data: bytes) -> bool:
            nonlocal calls
            calls += 1
            return False

        watch = Watch()
        port = SerialPort(
            str(link), "auto", on_state=watch.on_state, probe=probe, bauds=(4800, 9600),
            probe_timeout=0.02, **FAST,
        )  # fmt: skip
        feeder = asyncio.create_task(feed_until_cancelled(fake, b"\xff\x00garbage"))
        try:
            async with reading(port, watch):
                await watch.until(lambda: port.counters.probe_rounds_failed >= 2)
                assert calls > 0 and watch.data == b""
        finally:
            feeder.cancel()
        assert watch.states == [("idle", "probing"), ("probing", "closed")]
        assert port.baud is None


# --- output -----------------------------------------------------------------------------


async def test_write_only_port_opens_itself_and_survives_replug(tmp_path: Path) -> None:
    link = tmp_path / "nmea_out"
    with FakePty(link) as fake:
        watch = Watch()
        port = SerialPort(str(link), 9600, on_state=watch.on_state, **FAST)
        # Nobody iterates chunks(): the first write starts the port and is dropped.
        assert not await port.write(b"too early\r\n")
        await watch.until_state("open")
        assert await port.write(b"$GPHDT,90.0,T*00\r\n")
        got = await asyncio.to_thread(fake.read_until, b"\r\n", TIMEOUT)
        assert got == b"$GPHDT,90.0,T*00\r\n"

        fake.unplug()
        await watch.until_state("waiting")
        assert not await port.write(b"lost\r\n")
        fake.replug()
        await watch.until_state("open")
        assert await port.write(b"again\r\n")
        got = await asyncio.to_thread(fake.read_until, b"\r\n", TIMEOUT)
        assert got == b"again\r\n"
        assert port.counters.writes_dropped == 2
        port.close()
        await port.wait_closed()
    assert watch.state == "closed"


async def test_write_drops_when_nobody_drains_the_device(tmp_path: Path) -> None:
    link = tmp_path / "stuck"
    with FakePty(link):  # the device side never reads
        watch = Watch()
        port = SerialPort(str(link), 9600, on_state=watch.on_state, max_write_buffer=4096, **FAST)
        async with reading(port, watch):
            await watch.until_state("open")
            chunk = b"x" * 1000
            results = [await port.write(chunk) for _ in range(1000)]  # 1 MB, never blocks
            assert results[0] is True
            assert results.count(False) == port.counters.writes_dropped > 0
            assert port.counters.bytes_out == results.count(True) * len(chunk)


def test_fakepty_write_and_read_without_a_reader(tmp_path: Path) -> None:
    fake = FakePty(tmp_path / "p", plugged=False)
    assert not fake.plugged and fake.write(b"x") == 0 and fake.read(timeout=0) == b""
    fake.replug()
    assert fake.plugged and (tmp_path / "p").resolve() == Path(fake.slave_path or "")
    assert fake.read(timeout=0.01) == b""  # nothing written by anyone: times out
    first = fake.slave_path
    fake.replug()
    assert fake.replugs == 2 and (tmp_path / "p").resolve() == Path(fake.slave_path or "")
    assert first is not None
    fake.close()
    assert not (tmp_path / "p").exists()


async def test_slow_consumer_pauses_reading_without_losing_bytes(tmp_path: Path) -> None:
    link = tmp_path / "fast"
    with FakePty(link) as fake:
        watch = Watch()
        port = SerialPort(str(link), 115200, on_state=watch.on_state, **FAST)
        chunks = port.chunks()
        first = asyncio.ensure_future(anext(chunks))
        try:
            await watch.until_state("open")
            block = bytes(range(256)) * 4
            sent = bytearray()

            def paused() -> bool:
                return port._link is not None and port._link.paused

            # Nobody consumes: the port queues a bounded amount, then stops reading; the pty
            # then fills up and refuses bytes (nothing is lost, unlike a UART overrun).
            async with asyncio.timeout(TIMEOUT):
                while True:
                    n = fake.write(block)
                    sent += block[:n]
                    if n == 0 and paused():
                        break
                    # A loop turn so the port reads; when the pty is full, give the kernel
                    # a moment to move bytes to the reader side.
                    await asyncio.sleep(0 if n else 0.001)
            got = bytearray(await first)
            while len(got) < len(sent):
                got += await asyncio.wait_for(anext(chunks), TIMEOUT)
            assert got == sent
            assert not paused()  # reading resumed once the consumer caught up
            fake.write(b"more")
            assert await asyncio.wait_for(anext(chunks), TIMEOUT) == b"more"
        finally:
            port.close()
            await chunks.aclose()
            await port.wait_closed()


@pytest.mark.parametrize("hold", [True, False], ids=["hold_dtr", "reset_on_open"])
async def test_hold_dtr_clears_hupcl_so_a_restart_does_not_reset_the_board(
    tmp_path: Path, hold: bool
) -> None:
    link = tmp_path / "odo0"
    with FakePty(link) as fake:
        assert fake._slave is not None
        attrs = termios.tcgetattr(fake._slave)
        attrs[2] |= termios.HUPCL  # a USB serial adapter's usual default
        termios.tcsetattr(fake._slave, termios.TCSANOW, attrs)
        watch = Watch()
        port = SerialPort(str(link), 115200, on_state=watch.on_state, hold_dtr=hold, **FAST)
        async with reading(port, watch):
            await watch.until_state("open")
            hupcl = bool(termios.tcgetattr(fake._slave)[2] & termios.HUPCL)
            assert hupcl is not hold
            assert port.last_error is None


def test_fake_pty_says_what_its_reader_has_not_read_yet(tmp_path: Path) -> None:
    """What a tool waits for before closing a fake port: closing discards unread bytes."""
    import os

    with FakePty(tmp_path / "dev0") as fake:
        fd = os.open(tmp_path / "dev0", os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            assert fake.pending() == 0
            assert fake.write(b"$ODOM,1,0.1,0.1*00\r\n") == 20
            eventually_blocking(
                lambda: fake.pending() == 20, TIMEOUT, "bytes queued"
            )  # the kernel queues it a moment later
            assert os.read(fd, 8) == b"$ODOM,1,"
            assert fake.pending() == 12
            os.read(fd, 64)
            assert fake.pending() == 0
        finally:
            os.close(fd)
    assert fake.pending() == 0  # closed

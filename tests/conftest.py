"""Shared test builders and the one wait helper.

- :func:`make_cfg` — a config at the test datum, sections as keyword arguments
  (``filter={"max_dt_s": 0.2}``; ``a__b`` nests, for sub-tables);
- :func:`make_fix` — a GPS fix at local east/north metres about the datum;
- :func:`eventually` / :func:`eventually_blocking` — wait for a condition with a timeout,
  instead of a sleep tuned by observation;
- :func:`memory_growth` — what many calls of a compiled extension leave allocated;
- :func:`break_next_link` — a bug in the serial port's own code, once.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

from msd700d import config
from msd700d.fusion.geodesy import Datum, LocalFrame
from msd700d.messages import GpsFix


class _Calls:
    n = 0


def break_next_link(monkeypatch: Any, exc: Exception) -> _Calls:
    """The serial port's next link raises ``exc`` where no device error can come from
    (handing over what was read before the port is fed), once; ``.n`` counts the calls."""
    from msd700d.transport import serial as serial_mod

    real = serial_mod._Link.take_queued
    calls = _Calls()

    def take_queued(link: Any) -> list[bytes]:
        calls.n += 1
        if calls.n == 1:
            raise exc
        return real(link)

    monkeypatch.setattr(serial_mod._Link, "take_queued", take_queued)
    return calls


LAT0, LON0 = -6.8915, 107.6107
FRAME = LocalFrame(Datum(LAT0, LON0, 0.0))
POLL_S = 0.01


def make_cfg(**sections: dict[str, Any]) -> config.Config:
    data: dict[str, Any] = {"datum": {"lat": LAT0, "lon": LON0, "alt": 0.0}}
    for sec, kv in sections.items():
        node = data
        for part in sec.split("__"):
            node = node.setdefault(part, {})
        node.update(kv)
    return config.from_dict(data)


def make_fix(t: float, x: float = 0.0, y: float = 0.0, **kw: Any) -> GpsFix:
    """A fix ``x`` m east and ``y`` m north of the datum; ``lat``/``lon`` in ``kw`` win."""
    lat, lon = FRAME.to_geodetic_exact(x, y)
    kw.setdefault("lat", lat)
    kw.setdefault("lon", lon)
    kw.setdefault("alt", 0.0)
    kw.setdefault("quality", 1)
    kw.setdefault("satellites", 9)
    kw.setdefault("hdop", 1.0)
    return GpsFix(t=t, **kw)


def memory_growth(calls: Callable[[int], object], n: int = 20000) -> int:
    """Bytes still allocated after ``calls(n)`` (after a warm-up of ``calls(100)``): a
    reference leak of one float a call shows as ~0.5 MB at the default ``n``."""
    import tracemalloc

    calls(100)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    calls(n)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    return grown


def _deadline(timeout: float) -> Callable[[], bool]:
    end = time.monotonic() + timeout
    return lambda: time.monotonic() > end


async def eventually(pred: Callable[[], object], timeout: float, what: str) -> None:
    """Wait (in the event loop) until ``pred()`` is true; TimeoutError naming ``what``."""
    late = _deadline(timeout)
    while not pred():
        if late():
            raise TimeoutError(f"{what}: not within {timeout} s")
        await asyncio.sleep(POLL_S)


def eventually_blocking(pred: Callable[[], object], timeout: float, what: str) -> None:
    """:func:`eventually` for tests outside an event loop."""
    late = _deadline(timeout)
    while not pred():
        if late():
            raise TimeoutError(f"{what}: not within {timeout} s")
        time.sleep(POLL_S)

"""Shared test builders and the one wait helper.

- :func:`make_cfg` — a config at the test datum, sections as keyword arguments
  (``filter={"max_dt_s": 0.2}``; ``a__b`` nests, for sub-tables);
- :func:`make_fix` — a GPS fix at local east/north metres about the datum;
- :func:`eventually` / :func:`eventually_blocking` — wait for a condition with a timeout,
  instead of a sleep tuned by observation.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

from msd700d import config
from msd700d.fusion.geodesy import Datum, LocalFrame
from msd700d.messages import GpsFix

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

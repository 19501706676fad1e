"""The one clock the daemon reads: receive-time stamps for frames."""

from __future__ import annotations

import time


def stamp() -> float:
    """The monotonic clock rounded to the raw log's 1 µs.

    Rounding at the stamp makes a live run and the replay of its recording see the very
    same floats (the log writes 6 decimals and reads them back exactly), so the poses
    match byte for byte.
    """
    return round(time.monotonic(), 6)

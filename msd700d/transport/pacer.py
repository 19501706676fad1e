"""Pacing a replay by its log times: the only clock a replay reads, kept at the edge."""

from __future__ import annotations

import time


class Pacer:
    """Sleeps so that frame times are reproduced relative to the first one (× speed)."""

    def __init__(self, speed: float = 1.0) -> None:
        self.speed = speed
        self._t0_log: float | None = None
        self._t0_wall = 0.0

    def wait_until(self, t_log: float) -> None:
        now = time.monotonic()
        if self._t0_log is None:
            self._t0_log, self._t0_wall = t_log, now
            return
        due = self._t0_wall + (t_log - self._t0_log) / self.speed
        if due > now:
            time.sleep(due - now)

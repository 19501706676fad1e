"""A short history of filter inputs, so a late measurement is fused at its own time.

A fix arrives ``gps.delay_s`` after its epoch, and its course only when the epoch closes
(with its last sentence once the decoder knows the receiver's cycle, else a GPS period
later). Fusing either "now" puts it where the robot was, not where it is:
at 1 m/s a 0.35 s delay is a 0.35 m bias along the track, and in a turn a heading error.
So every odometry step and measurement is kept for ``history_s`` seconds as an event
with the filter state before it; a late measurement restores the state at its time, is
fused there, and the later events are applied again on top (rewind and re-predict).
Everything is deterministic: the same events in the same order give the same state.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .augmented import PyAugmentedEkf as Filter  # the static type of either core


@dataclass(slots=True)
class Event:
    """One filter input: its time, its kind (the caller's apply reads it), its data and
    the filter state before it (``copy_state``; rewritten when an earlier event is
    inserted, since what follows is re-applied on top). ``turn``: what the caller keeps
    of its application (an odometry step's turn by that state, which the course carries
    forward), set again whenever the event is re-applied."""

    t: float
    kind: str
    data: Any
    snapshot: Any
    turn: float = 0.0


class History:
    __slots__ = ("_events", "_times", "span_s")

    def __init__(self, span_s: float) -> None:
        self.span_s = span_s
        self._events: list[Event] = []
        self._times: list[float] = []

    def __len__(self) -> int:
        return len(self._events)

    def clear(self) -> None:
        """Forget everything (after a jump of the state: nothing may be replayed across)."""
        self._events.clear()
        self._times.clear()

    def oldest(self) -> float | None:
        return self._times[0] if self._times else None

    def append(self, ekf: Filter, t: float, kind: str, data: Any) -> Event:
        """Record an event applied now (the caller applies it after this call)."""
        times = self._times
        if times and t < times[-1]:
            t = times[-1]  # keep the list sorted even if a clock steps back
        e = Event(t, kind, data, ekf.copy_state())
        self._events.append(e)
        times.append(t)
        cut = t - self.span_s
        if times[0] < cut:
            # Once per sample at a steady rate exactly one event falls out: no search.
            n = 1 if times[1] >= cut else bisect_right(times, cut)
            del self._events[:n]
            del times[:n]
        return e

    def event_before(self, t: float, kind: str) -> Event | None:
        """The latest event of ``kind`` at or before ``t``."""
        # Walked by index, not over a slice: the match is nearly always one of the last
        # few events, and a slice would copy the whole history (~200 events) first.
        events = self._events
        for i in range(bisect_right(self._times, t) - 1, -1, -1):
            e = events[i]
            if e.kind == kind:
                return e
        return None

    def events_between(self, t0: float, t1: float) -> list[Event]:
        """The events later than ``t0`` and at or before ``t1``, oldest first."""
        return self._events[bisect_right(self._times, t0) : bisect_right(self._times, t1)]

    def events_after(self, t: float) -> list[Event]:
        """The events later than ``t``, oldest first."""
        return self._events[bisect_right(self._times, t) :]

    def insert(
        self,
        ekf: Filter,
        t: float,
        kind: str,
        data: Any,
        apply: Callable[[Event, bool], Any],
    ) -> bool | None:
        """Fuse an event at time ``t`` in the past (or now) and re-apply what followed.

        ``apply(event, first)`` applies one event to ``ekf``; ``first`` is True only for
        the new event, whose result is returned. The events after it are re-applied by
        ``ekf.reapply``, which predicts odometry events (kind ``"odo"``) itself. Returns
        None without applying anything when ``t`` is older than the history (the caller
        counts it).
        """
        times = self._times
        i = bisect_right(times, t)
        if i == len(times):
            self.append(ekf, t, kind, data)
            first: bool | None = apply(self._events[-1], True)
            return first
        if i == 0:
            return None
        events = self._events
        ekf.restore(events[i].snapshot)
        new = Event(t, kind, data, ekf.copy_state())
        events.insert(i, new)
        times.insert(i, t)
        result: bool | None = apply(new, True)
        # What followed, each with a fresh snapshot (the core steps the odometry itself,
        # ``apply`` the rest): a late fix re-applies tens of events.
        ekf.reapply(events[i + 1 :], apply)
        return result

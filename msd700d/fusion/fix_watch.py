"""Whether the fused track has left the fixes it fuses: the position's safety net.

A filter whose heading is confidently wrong (or whose odometry misleads it) dead-reckons
away from the fixes between them, and the receiver's wander state absorbs what the fixes
say, so the innovations themselves can stay small while the track is metres off. What
the filter can observe without ground truth is the distance between each fix and the
antenna as the filter predicted it at the fix's epoch, *without* the wander estimate:

    d = z − (p + l1·[cos ψ, sin ψ])

If the fused error e_f and the fix's error e_g were independent, E|d|² = E|e_f|² +
E|e_g|²; the fused track follows the receiver's wander, so in practice they are
positively correlated and |d| is smaller. Either way, by the triangle inequality on RMS
values, a track whose RMS distance from the fixes exceeds twice the fixes' own RMS error
is at least as far from the truth as the fixes are. The fixes' expected error per axis
is the receiver model's white + wander variance, or the receiver's own sigma squared
(GST, HDOP) if that is smaller: a model that has learnt a wide wander from a dead
reckoning gone wrong would otherwise excuse the very distance the test is after.

The test is on the median of |d|² / (2 · var_fix) over the fixes of the last
``window_s`` (a median over a full window, so that the few refused epochs of a
multipath jump cannot trigger it): above ``ratio``² the track is judged worse than the
receiver, and the estimator moves the track onto the fixes (as PX4's EKF2 resets
position when its innovations fail for too long) by the window's median distance, less
what the updates since took up of it — a robust mean of the recent fixes, not the one at
hand, which may be a jump — and counts the heading as unknown, for the next fixes (or
the yaw estimator) to set again. After a verdict the window starts afresh, so there is
at most one reset per window.

Pure and deterministic: time arrives with each call.
"""

from __future__ import annotations

import math
from collections import deque
from statistics import median

__all__ = ["FixWatch"]


class FixWatch:
    __slots__ = (
        "_moved",
        "_q",
        "enabled",
        "last_ratio",
        "min_fixes",
        "min_nis",
        "ratio",
        "window_s",
    )

    def __init__(
        self,
        window_s: float,
        min_fixes: int,
        ratio: float,
        enabled: bool = True,
        min_nis: float = 0.0,
    ) -> None:
        self.enabled = enabled
        self.min_nis = min_nis
        self.window_s = window_s
        self.min_fixes = min_fixes
        self.ratio = ratio
        # (t, |d|² / (2 var_fix), dx + moved x, dy + moved y, NIS) of the window's fixes.
        self._q: deque[tuple[float, float, float, float, float]] = deque()
        self._moved = [0.0, 0.0]  # how far the fixes' updates have moved the track since
        self.last_ratio: float | None = None  # the latest median, as an RMS distance ratio

    def clear(self) -> None:
        """Start afresh (after any position reset)."""
        self._q.clear()
        self._moved = [0.0, 0.0]

    def on_fix(
        self,
        t: float,
        dx: float,
        dy: float,
        var_fix: float,
        moved: tuple[float, float],
        nis: float = math.inf,
    ) -> tuple[float, float] | None:
        """A fix ``(dx, dy)`` (m) from the antenna the filter predicted at its epoch,
        with the fix's expected per-axis error variance ``var_fix`` (m²), and how far its
        update then moved the track (``moved``, zero for a refused fix). Returns, when
        the fused track is judged worse than the fixes, the shift that puts it onto
        them: the median of the window's distances, less what the updates since each
        took up (a median, so the fix at hand may be a multipath jump), else None.
        ``nis``: the fix's NIS against the filter with its wander estimate; while the
        window's median is at most ``min_nis`` the wander explains the distance as the
        filter's model allows, and the track is left alone."""
        if not self.enabled or not (math.isfinite(dx) and math.isfinite(dy)):
            return None
        if not var_fix > 0.0 or not (math.isfinite(moved[0]) and math.isfinite(moved[1])):
            return None
        q = self._q
        m = self._moved
        if not math.isfinite(nis):
            nis = math.inf  # not known: no reason to hold back
        q.append((t, (dx * dx + dy * dy) / (2.0 * var_fix), dx + m[0], dy + m[1], nis))
        m[0] += moved[0]
        m[1] += moved[1]
        while q and q[0][0] < t - self.window_s:
            q.popleft()
        n = len(q)
        # A full window (a few refused epochs of a multipath jump are then a minority).
        if n < self.min_fixes or t - q[0][0] < 0.8 * self.window_s:
            return None
        med = median([e[1] for e in q])
        self.last_ratio = math.sqrt(med)
        if med <= self.ratio * self.ratio:
            return None
        if self.min_nis > 0.0 and median([e[4] for e in q]) <= self.min_nis:
            return None
        shift = (median([e[2] for e in q]) - m[0], median([e[3] for e in q]) - m[1])
        self.clear()
        return shift

    def status(self) -> dict[str, object]:
        r = self.last_ratio
        return {
            "distance_ratio": None if r is None else round(r, 2),
            "verdict": "unknown" if r is None else "far" if r > self.ratio else "ok",
        }

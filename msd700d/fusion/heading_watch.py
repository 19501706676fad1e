"""Whether the heading can be trusted, and when it must be reset.

A filter whose heading is wrong but confident explains every heading measurement away
as noise: the gate rejects them one after another, or, inside the gate, they all pull
the same way. Either streak says the heading is wrong, not the measurements (which are
independent of each other, where the heading's error is not), so the heading is then
reset to the latest measurement with that measurement's sigma — PX4's EKF2 resets its
yaw the same way when its innovations fail.

Two streaks over the heading innovations of the course, the chords and the compass:

- *rejected*: ``limit`` consecutive rejections at the gate from one source (each source
  has its own limit: chords are minutes apart, courses a second);
- *one-sided*: the last ``window`` normalised innovations z = y/√S (accepted or not)
  all of one sign with |Σz|/√n above ``one_sided_z``, the latest of them at least
  ``settled_nis`` (a window of one sign that has shrunk to nothing is the heading
  already put right by its updates) — a consistent filter's
  innovations are white, so that is a bias, not bad luck. The window is one of time,
  not of counts: innovations less than ``block_s`` after the first of their block are
  one block, whose z is Σz/√m (still unit variance when they are white), and the test
  runs over the last ``window`` blocks. A course at 1 Hz is one innovation a block, as
  it always was; at 5 Hz ten innovations were 2 s of courses, and an honest sigma's
  white course noise passed the test now and then (a correct heading "reset" to a
  course 2–3° off, and the odometry distrusted for the run). With blocks the chance
  of that per second is the 1 Hz course's at any rate, and a real bias shows sooner
  in a block of several (its mean grows with √m).

The fixes say it too, without any heading measurement: a heading that is off makes the
predicted track veer to one side, so the fixes' innovations across the track lean one
way. Their mean over the last ``lateral_window`` fixes while driving, ``lateral_t``
standard errors away from zero and at least ``lateral_min_m``, says the odometry's
turns are wrong (an unlearnt wheel asymmetry, a skid the yaw-rate scale has not caught
up with).

A third opinion is the Gaussian-sum yaw estimator (``fusion.yaw_gsf``), which needs no
heading to start from. Once it is confident (sigma below ``gsf_confident``) it resets
the heading when the filter knows the heading worse than it does (``gsf_handover`` ×
its sigma), or when the two disagree beyond ``gate`` for ``gsf_disagree_s``.

``trust`` is "reset" for ``hold_s`` after a reset, "suspect" while a streak is building
or the estimator disagrees, "ok" otherwise. Compass rejections are counted but never
impose the compass (next to motors and steel it can be off for good).

Pure and deterministic: time arrives with each call.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

__all__ = ["HeadingWatch", "WatchParams"]


@dataclass(frozen=True, slots=True)
class WatchParams:
    window: int = 10
    one_sided_z: float = 3.5
    block_s: float = 0.0
    gate: float = 16.0
    hold_s: float = 30.0
    gsf_confident: float = math.radians(10.0)
    gsf_handover: float = 2.0
    gsf_disagree_s: float = 10.0
    lateral_window: int = 50
    lateral_t: float = 4.0
    lateral_min_m: float = 0.2
    # The one-sided test fires only on an innovation at least this NIS: one within 1σ
    # says the heading agrees with its measurement now. A heading error that the
    # updates themselves are taking out (a spin that slipped, corrected over a few
    # courses) leaves a one-sided but shrinking window; a reset at its end moved the
    # heading 0.1° and counted as a wrong heading, which distrusted the odometry for
    # the rest of the run (slip, seed 8003: heading 12.7° RMS, 4° of it after).
    settled_nis: float = 1.0


class HeadingWatch:
    __slots__ = (
        "_disagree_since",
        "_last_reason",
        "_last_reset_t",
        "_lat",
        "_lat_sums",
        "_rejects",
        "_z",
        "limits",
        "p",
        "stats",
    )

    def __init__(self, params: WatchParams, limits: dict[str, int]) -> None:
        """``limits``: consecutive rejections that reset the heading, per source; a
        source without one ("compass") never resets it."""
        self.p = params
        self.limits = dict(limits)
        # One entry per block: [t of its first innovation, Σz, count].
        self._z: deque[list[float]] = deque(maxlen=params.window)
        self._rejects: Counter[str] = Counter()
        self._last_reset_t: float | None = None
        self._last_reason = ""
        self._disagree_since: float | None = None
        self._lat: deque[float] = deque(maxlen=params.lateral_window)
        self._lat_sums = [0.0, 0.0]  # running sum and sum of squares of _lat
        self.stats: Counter[str] = Counter()

    def clear(self) -> None:
        """Start afresh (after any heading reset, by hand or by the watch)."""
        self._z.clear()
        self._rejects.clear()
        self._disagree_since = None
        self._lat.clear()
        self._lat_sums = [0.0, 0.0]

    def on_lateral(self, y: float) -> bool:
        """A fix's innovation across the track (m, left positive) while driving; True
        when the recent ones lean to one side beyond chance."""
        if not math.isfinite(y):
            return False
        lat = self._lat
        if len(lat) == lat.maxlen:
            old = lat[0]
            self._lat_sums[0] -= old
            self._lat_sums[1] -= old * old
        lat.append(y)
        sums = self._lat_sums
        sums[0] += y
        sums[1] += y * y
        n = len(lat)
        if n < self.p.lateral_window:
            return False
        mean = sums[0] / n
        var = (sums[1] - n * mean * mean) / (n - 1)
        if abs(mean) < self.p.lateral_min_m:
            return False  # significant, but too small to matter (an RTK receiver's cm)
        return var > 0.0 and mean * mean * n > self.p.lateral_t**2 * var

    def on_innovation(
        self, source: str, y: float, nis: float, accepted: bool, t: float | None = None
    ) -> str | None:
        """One heading innovation ``y`` (rad) with its NIS at time ``t`` (s; None: a
        block of its own); returns the reason when the heading should now be reset to
        this measurement, else None."""
        if not (math.isfinite(y) and math.isfinite(nis)):
            return None
        z = math.copysign(math.sqrt(max(nis, 0.0)), y)
        blocks = self._z
        last = blocks[-1] if blocks else None
        if t is not None and last is not None and 0.0 <= t - last[0] < self.p.block_s:
            last[1] += z
            last[2] += 1.0
        else:
            blocks.append([t if t is not None else -math.inf, z, 1.0])
        if accepted:
            self._rejects[source] = 0
        else:
            self._rejects[source] += 1
            limit = self.limits.get(source)
            if limit is not None and self._rejects[source] >= limit:
                return "rejected"
        if source in self.limits and nis >= self.p.settled_nis and self._one_sided():
            return "one-sided"
        return None

    def _block_z(self) -> list[float]:
        return [b[1] / math.sqrt(b[2]) for b in self._z]

    def _one_sided(self) -> bool:
        zs = self._block_z()
        n = len(zs)
        if n < self.p.window:
            return False
        if not (all(z > 0 for z in zs) or all(z < 0 for z in zs)):
            return False
        return abs(sum(zs)) / math.sqrt(n) > self.p.one_sided_z

    def on_gsf(
        self, t: float, yaw: float, var: float, gsf_yaw: float, gsf_var: float
    ) -> str | None:
        """The filter's heading (yaw, var) against the yaw estimator's; returns the
        reason when the heading should be reset to the estimator's, else None."""
        p = self.p
        if not gsf_var < p.gsf_confident**2:
            self._disagree_since = None
            return None
        if var > (p.gsf_handover**2) * gsf_var:
            return "unknown"
        d = math.remainder(gsf_yaw - yaw, 2.0 * math.pi)
        if d * d > p.gate * (var + gsf_var):
            if self._disagree_since is None:
                self._disagree_since = t
            elif t - self._disagree_since >= p.gsf_disagree_s:
                return "disagrees with the yaw estimator"
        else:
            self._disagree_since = None
        return None

    def reset_done(self, t: float, source: str, reason: str) -> None:
        """Record a reset the estimator carried out."""
        self._last_reset_t = t
        self._last_reason = f"{source}: {reason}"
        self.stats["heading_resets"] += 1
        self.stats[f"heading_resets:{source}"] += 1
        self.clear()

    def trust(self, t: float | None) -> str:
        last = self._last_reset_t
        if last is not None and t is not None and t - last <= self.p.hold_s:
            return "reset"
        if self._disagree_since is not None or any(self._rejects.values()):
            return "suspect"
        zs = self._block_z()
        if len(zs) >= 3 and abs(sum(zs)) / math.sqrt(len(zs)) > 0.5 * self.p.one_sided_z:
            return "suspect"
        return "ok"

    def status(self, t: float | None) -> dict[str, object]:
        return {
            "heading_trust": self.trust(t),
            "last_reset": self._last_reason or None,
            "rejected_streak": max(self._rejects.values(), default=0),
        }

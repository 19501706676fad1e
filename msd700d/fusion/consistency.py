"""Consistency as a measured property: the fixes' NIS against what the filter expects.

A consistent filter's normalised innovation squared (NIS, yᵀS⁻¹y) of a 2-D fix is
chi-square with 2 degrees of freedom: mean 2. Over the last ``window`` fused fixes the
mean NIS per degree of freedom should be 1, inside the two-sided 95 % band of a mean of
that many independent chi-square draws (Wilson–Hilferty's approximation of the
quantiles). Above the band the filter is optimistic (it believes its pose, or the fixes,
more than it should); below it, pessimistic (it throws information away).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

_Z975 = 1.959964


def chi2_quantile(k: float, z: float) -> float:
    """The chi-square(k) quantile at standard-normal score ``z`` (Wilson–Hilferty)."""
    a = 2.0 / (9.0 * k)
    return k * max(1.0 - a + z * math.sqrt(a), 0.0) ** 3


def mean_band(n: int, dof: int) -> tuple[float, float]:
    """The 95 % band of the mean of ``n`` chi-square(dof) draws, divided by dof."""
    k = n * dof
    return chi2_quantile(k, -_Z975) / k, chi2_quantile(k, _Z975) / k


class NisMonitor:
    """The running mean NIS / dof of the last ``window`` fused measurements."""

    def __init__(self, window: int = 100, dof: int = 2) -> None:
        self.dof = dof
        self._nis: deque[float] = deque(maxlen=window)
        self.count = 0

    def add(self, nis: float) -> None:
        if not math.isfinite(nis) or nis < 0:
            return
        self._nis.append(nis)
        self.count += 1

    def clear(self) -> None:
        self._nis.clear()

    def status(self) -> dict[str, Any]:
        n = len(self._nis)
        if n < 10:
            return {"fixes": n, "nis_per_dof": None, "band_95": None, "verdict": "unknown"}
        mean = math.fsum(self._nis) / n / self.dof
        lo, hi = mean_band(n, self.dof)
        verdict = "optimistic" if mean > hi else "pessimistic" if mean < lo else "ok"
        return {
            "fixes": n,
            "nis_per_dof": round(mean, 3),
            "band_95": [round(lo, 3), round(hi, 3)],
            "verdict": verdict,
        }

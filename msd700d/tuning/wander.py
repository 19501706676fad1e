"""The receiver's wander time constant: the one noise parameter a log hardly determines.

Fixes show the wander only through its changes. Over a few minutes, a wander of
stationary sigma σ_b and time constant τ changes like a random walk of diffusion
D = 2σ_b²/τ, so the likelihood pins D (and the white part) and leaves a ridge along τ:
on a 7-minute simulated log with τ = 120 s the likelihood varied by less than 2 nats
from τ = 60 s to 1000 s, and its maximum fell at 21 s. The fused track, though, does
depend on τ along that ridge (a short τ makes the filter follow the wander), so the
maximum of a flat ridge — noise — must not choose it.

After the search, :func:`ridge` moves τ along the ridge (white variance and D kept, so
``gps.uere_m`` / ``noise.after.gps_sigma_m`` and ``gps.bias_fraction`` follow), the
command scores each point, and :func:`profile_median` takes the median of the
likelihood over log τ (a flat prior between the key's bounds): where the data do decide
τ the likelihood is peaked and the median is its peak; where they do not, the median
stays in the middle of what they allow instead of at an end of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .keys import TUNABLE, round_sig

TAU = "gps.bias_tau_s"
FRACTION = "gps.bias_fraction"
SIGMA_KEYS = ("gps.uere_m", "noise.after.gps_sigma_m")


def ridge_key(values: dict[str, float]) -> str | None:
    """The fix sigma key the ridge moves with τ, or None when the tune cannot follow the
    ridge (τ, the fraction or the sigma key not among the tuned keys)."""
    if TAU not in values or FRACTION not in values:
        return None
    for k in SIGMA_KEYS:
        if k in values:
            return k
    return None


def ridge(values: dict[str, float], sigma_key: str, tau: float) -> dict[str, float] | None:
    """``values`` with τ set to ``tau`` and the sigma and fraction moved so that the
    white variance (1 − f)·σ² and the diffusion f·σ²/τ stay; None outside the bounds."""
    s2, f, tau0 = values[sigma_key] ** 2, values[FRACTION], values[TAU]
    white = (1.0 - f) * s2
    wander = f * s2 * tau / tau0
    s2_new = white + wander
    out = dict(values)
    out[TAU] = round_sig(tau)
    out[sigma_key] = round_sig(math.sqrt(s2_new))
    out[FRACTION] = round_sig(wander / s2_new)
    for k in (TAU, sigma_key, FRACTION):
        key = TUNABLE[k]
        if not key.lo <= out[k] <= key.hi:
            return None
    return out


def tau_grid(step: float = 1.5) -> list[float]:
    """τ values spanning the key's bounds, a factor ``step`` apart."""
    key = TUNABLE[TAU]
    n = int(math.log(key.hi / key.lo) / math.log(step))
    return [key.lo * step**i for i in range(n + 1)]


def profile_median(taus: Sequence[float], nll: Sequence[float]) -> float:
    """The median over log τ of the likelihood exp(−nll) (total nats, not per fix),
    given on a log-spaced grid; infinite values weigh nothing."""
    pts = sorted((t, v) for t, v in zip(taus, nll, strict=True) if math.isfinite(v))
    if not pts:
        raise ValueError("no finite point on the profile")
    best = min(v for _, v in pts)
    w = [math.exp(-(v - best)) for _, v in pts]
    half = 0.5 * sum(w)
    acc = 0.0
    for (t, _), wi in zip(pts, w, strict=True):
        acc += wi
        if acc >= half:
            return t
    return pts[-1][0]  # pragma: no cover - the loop always reaches half

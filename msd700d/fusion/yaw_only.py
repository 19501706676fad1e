"""A heading measurement that moves the heading alone (a Schmidt, or "consider", update).

The yaw estimator (``fusion.yaw_gsf``) draws its heading from the same fixes the filter
fuses as positions. Its yaw fused as an ordinary measurement would move the position and
the receiver's wander through their correlation with the heading — by what the fixes
already said — and, when the filter's heading is far more uncertain than the
estimator's, by metres at once through a linearisation that does not hold at tens of
degrees. Here the gain is zero for every state but the heading; the covariance is the
Joseph form of that suboptimal gain, so it stays honest.
"""

from __future__ import annotations

import math

from .augmented import IYAW, N
from .motion import wrap_angle


def update_yaw_only(ekf: object, yaw: float, r_var: float, gate: float = math.inf) -> bool:
    """Fuse ``yaw`` (rad, variance ``r_var``) into the heading of ``ekf`` alone; refused
    (False, state untouched) when its NIS is above ``gate``."""
    s = ekf.s  # type: ignore[attr-defined]
    p = ekf.p_flat  # type: ignore[attr-defined]
    pyy = p[IYAW * (N + 1)]
    innov = wrap_angle(yaw - s[IYAW])
    total = pyy + r_var
    if not (total > 0.0 and math.isfinite(total)):
        return False
    if innov * innov / total > gate:
        return False
    g = pyy / total
    s[IYAW] = wrap_angle(s[IYAW] + g * innov)
    ekf.s = s  # type: ignore[attr-defined]
    # P' = (I − g e eᵀ) P (I − g e eᵀ)ᵀ + g² r e eᵀ: the heading's row and column scale
    # by (1 − g), its variance becomes (1 − g)² P_yy + g² r.
    f = 1.0 - g
    for j in range(N):
        p[IYAW * N + j] *= f
        p[j * N + IYAW] *= f
    p[IYAW * (N + 1)] = f * f * pyy + g * g * r_var
    ekf.p_flat = p  # type: ignore[attr-defined]
    return True

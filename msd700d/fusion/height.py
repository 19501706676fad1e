"""The robot's height: the fixes' heights smoothed into one that does not jump.

The EKF is planar; the height is only reported (GGA altitude, GBS/GST σ alt, the
LocationFix altitude). Each raw fix's height carries the receiver's vertical noise
(~1.5× the horizontal), so passing it on makes the altitude, and any climb rate a
consumer differences from it (gpsd does), jump at every fix.

Two stages, both exact in continuous time between fixes (time comes with the calls):

1. a scalar Kalman filter on the height, a random walk (the ground's slope under a slow
   robot) measured by each fix; only the white share of a fix's error averages out, the
   slowly wandering share (``gps.bias_fraction`` of the variance) stays in the σ;
2. the reported height follows the filter's estimate through a first-order lag of
   ``tau_s``, so a correction at a fix becomes a ramp instead of a step.

A fix whose height is more than ``gate_sigma`` standard deviations off is not used
(multipath); ``reset_after`` of them in a row restart the filter at the fix, since
then it is the filter that is wrong (a lift, a ramp driven fast).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..config import Config
from ..messages import GpsFix


@dataclass(frozen=True, slots=True)
class HeightParams:
    # Random-walk density of the true height: 0.03 m/√s wanders 0.3 m in 100 s, a
    # robot at 1 m/s on a 0.3 % grade; steeper ground shows as a lag, not as noise.
    # Larger values follow the receiver's slow vertical wander (measured with a 3 m
    # fix, 70 % of it slow: climb rms 0.04 m/s at 0.03, 0.06 m/s at 0.05).
    walk_mps: float = 0.03
    # Share of a fix's height variance that wanders slowly (does not average out).
    slow_fraction: float = 0.7
    tau_s: float = 5.0
    gate_sigma: float = 5.0
    reset_after: int = 5


class HeightFilter:
    def __init__(self, params: HeightParams | None = None) -> None:
        self.p = params or HeightParams()
        self._h: float | None = None  # Kalman estimate
        self._var = 0.0  # its variance against the white share of the fix error
        self._slow = 0.0  # the slow share of the last fix's variance
        self._t = 0.0  # time of the estimate
        self._out = 0.0  # lagged output at _t
        self._misses = 0
        self.rejected = 0

    @property
    def ready(self) -> bool:
        return self._h is not None

    def update(self, t: float, h: float, sigma_m: float) -> bool:
        """Fuse one fix's height (m, 1-sigma ``sigma_m``) at time ``t`` (s); False if
        not used."""
        if not (math.isfinite(h) and sigma_m > 0 and math.isfinite(sigma_m)):
            self.rejected += 1
            return False
        r = sigma_m * sigma_m
        slow = self.p.slow_fraction * r
        r_white = r - slow
        if self._h is None:
            self._start(t, h, r_white, slow)
            return True
        out = self.at(t)[0]
        var = self._var + self.p.walk_mps**2 * max(t - self._t, 0.0)
        innov = h - self._h
        if innov * innov > self.p.gate_sigma**2 * (var + r):
            self._misses += 1
            self.rejected += 1
            if self._misses >= self.p.reset_after:
                self._start(t, h, r_white, slow)
                self._out = out  # ramp to the new height too
            return False
        k = var / (var + r_white)
        self._h += k * innov
        self._var = (1.0 - k) * var
        self._slow = slow
        self._t = max(t, self._t)
        self._out = out
        self._misses = 0
        return True

    def at(self, t: float) -> tuple[float, float]:
        """(smoothed height m, its 1-sigma m) at time ``t``; needs one fix first."""
        if self._h is None:
            raise ValueError("no height yet")
        dt = max(t - self._t, 0.0)
        out = self._h + (self._out - self._h) * math.exp(-dt / self.p.tau_s)
        return out, math.sqrt(self._var + self._slow + self.p.walk_mps**2 * dt)

    def _start(self, t: float, h: float, var: float, slow: float) -> None:
        self._h = self._out = h
        self._var = var
        self._slow = slow
        self._t = t
        self._misses = 0


# A fix's vertical sigma is this times its horizontal one where the receiver sends no
# GST σ alt (autonomous GNSS geometry is weaker vertically).
VERTICAL_FACTOR = 1.5


class FixHeight:
    """The smoothed height of a run, fed the estimator's last used fix as it changes."""

    def __init__(self, cfg: Config) -> None:
        g = cfg.gps
        self._uere = g.uere_m
        self._floor = g.sigma_floor_m
        self._default = cfg.noise.after.gps_sigma_m
        self.filter = HeightFilter(HeightParams(slow_fraction=g.bias_fraction))
        self._fix: GpsFix | None = None

    def at(self, t: float, fix: GpsFix | None) -> tuple[float, float] | None:
        """(height m, 1-sigma m) at ``t``, or None before the first fix with a height."""
        if fix is not None and fix is not self._fix and fix.alt is not None:
            self._fix = fix
            sigma = fix.sigma_alt
            if not sigma:
                h = self._uere * fix.hdop if fix.hdop else self._default
                sigma = VERTICAL_FACTOR * max(h, self._floor)
            self.filter.update(fix.t, fix.alt, sigma)
        return self.filter.at(t) if self.filter.ready else None

"""A→B heading calibration (the research document's modes 2–4), as a state machine.

The operator (or ``msd700ctl calibrate guided``) parks the robot at A and sends ``a``;
fixes are collected while it stands. ``move``: it drives roughly straight to B while the
yaw change Δψ is integrated from odometry. ``b``: it stands at B, fixes are collected.
``finish``: the heading at B is the chord direction plus half the arc's turn,

    ψ_B = atan2(ΔN, ΔE) + Δψ/2          (document eq. 12; atan2 instead of its slope-and-
                                         sign logic, which is wrong in two quadrants)

corrected for an antenna L1 ahead of the axle: on an arc, the antenna chord is the axle
chord plus 2·L1·sin(Δψ/2) sideways, which tilts it by atan2(2 L1 sin(Δψ/2), D).
``abort`` returns to idle from anywhere. Refusals leave the state unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from .motion import wrap_angle


class CalState(Enum):
    IDLE = "idle"
    AT_A = "at_a"
    MOVING = "moving"
    AT_B = "at_b"


class CalibrationError(Exception):
    """A calibration step was refused; the message says why."""


@dataclass(frozen=True, slots=True)
class CalibrationResult:
    yaw: float  # rad, CCW from east, at B
    sigma_yaw: float  # rad, 1-sigma of yaw
    baseline_m: float
    chord_yaw: float  # rad, direction A→B of the axle chord
    dyaw: float  # rad, turn from A to B integrated from odometry
    n_a: int
    n_b: int
    sigma_a_m: float  # spread (1-sigma per axis) of the fixes at A
    sigma_b_m: float

    def as_dict(self) -> dict[str, float | int]:
        heading = (90.0 - math.degrees(self.yaw)) % 360.0
        return {
            "yaw": round(self.yaw, 6),
            "heading_deg": round(heading, 3),
            "sigma_deg": round(math.degrees(self.sigma_yaw), 3),
            "baseline_m": round(self.baseline_m, 3),
            "dyaw_deg": round(math.degrees(self.dyaw), 3),
            "n_a": self.n_a,
            "n_b": self.n_b,
            "sigma_a_m": round(self.sigma_a_m, 3),
            "sigma_b_m": round(self.sigma_b_m, 3),
        }


@dataclass(slots=True)
class _Points:
    """Running sums of fixes (east, north) for a mean and a spread without a list."""

    n: int = 0
    sx: float = 0.0
    sy: float = 0.0
    sxx: float = 0.0
    syy: float = 0.0

    def add(self, x: float, y: float) -> None:
        self.n += 1
        self.sx += x
        self.sy += y
        self.sxx += x * x
        self.syy += y * y

    def mean(self) -> tuple[float, float]:
        return self.sx / self.n, self.sy / self.n

    def spread(self) -> float:
        """Per-axis 1-sigma of the fixes (sample standard deviation, pooled over axes)."""
        if self.n < 2:
            return 0.0
        mx, my = self.mean()
        var = (self.sxx - self.n * mx * mx + self.syy - self.n * my * my) / (2 * (self.n - 1))
        return math.sqrt(max(var, 0.0))


@dataclass(slots=True)
class Calibration:
    """Collects fixes at A and B and the odometry turn in between."""

    min_fixes: int = 5
    min_baseline_m: float = 5.0
    gps_offset_m: float = 0.0
    gps_sigma_m: float = 2.0  # floor for the fixes' error when their spread looks too small
    odo_dyaw_frac: float = 0.1  # 1-sigma of Δψ as a fraction of |Δψ| (skid, scale)
    state: CalState = CalState.IDLE
    dyaw: float = 0.0
    dyaw_since_b: float = 0.0
    distance_m: float = 0.0
    a: _Points = field(default_factory=_Points)
    b: _Points = field(default_factory=_Points)
    result: CalibrationResult | None = None

    # -- commands -------------------------------------------------------------------------

    def step(self, name: str) -> None:
        """Apply ``a`` / ``move`` / ``b`` / ``abort``; ``finish`` is :meth:`finish`."""
        s = self.state
        if name == "abort":
            self._restart(CalState.IDLE)
        elif name == "a":
            # "a" restarts from anywhere: an operator re-parking at A must not need abort.
            self._restart(CalState.AT_A)
        elif name == "move":
            if s is not CalState.AT_A:
                raise CalibrationError(f"'move' needs state at_a (now {s.value}): send 'a' first")
            self._need_fixes(self.a, "A")
            self.state = CalState.MOVING
        elif name == "b":
            if s is not CalState.MOVING:
                raise CalibrationError(f"'b' needs state moving (now {s.value}): send 'move' first")
            self.state = CalState.AT_B
        else:
            raise CalibrationError(f"unknown calibration step {name!r}")

    def finish(self) -> CalibrationResult:
        """Compute the heading at B (refusing with a reason); the state returns to idle."""
        if self.state is not CalState.AT_B:
            raise CalibrationError(f"'finish' needs state at_b (now {self.state.value})")
        self._need_fixes(self.a, "A")
        self._need_fixes(self.b, "B")
        ax, ay = self.a.mean()
        bx, by = self.b.mean()
        de, dn = bx - ax, by - ay
        chord_len = math.hypot(de, dn)
        if chord_len < self.min_baseline_m:
            raise CalibrationError(
                f"baseline A→B is {chord_len:.2f} m, below the minimum "
                f"{self.min_baseline_m:g} m: drive further before 'b'"
            )
        dyaw = self.dyaw
        side = 2.0 * self.gps_offset_m * math.sin(0.5 * dyaw)
        axle_len = math.sqrt(max(chord_len * chord_len - side * side, 1e-9))
        chord_yaw = math.atan2(dn, de) - math.atan2(side, axle_len)
        yaw = chord_yaw + 0.5 * dyaw

        # Uncertainty: the means' errors across the chord tilt it; Δψ's error enters half.
        sa = max(self.a.spread(), 0.0)
        sb = max(self.b.spread(), 0.0)
        # The fixes' spread underestimates a wandering GPS error (it is correlated over
        # tens of seconds), so a mean is never trusted beyond gps_sigma_m/√2.
        floor = self.gps_sigma_m / math.sqrt(2.0)
        var_a = max(sa * sa / self.a.n, floor * floor)
        var_b = max(sb * sb / self.b.n, floor * floor)
        var_chord = (var_a + var_b) / (chord_len * chord_len)
        var_dyaw = (self.odo_dyaw_frac * dyaw) ** 2
        sigma = math.sqrt(var_chord + 0.25 * var_dyaw)
        result = CalibrationResult(
            yaw=wrap_angle(yaw),
            sigma_yaw=sigma,
            baseline_m=chord_len,
            chord_yaw=wrap_angle(chord_yaw),
            dyaw=dyaw,
            n_a=self.a.n,
            n_b=self.b.n,
            sigma_a_m=sa,
            sigma_b_m=sb,
        )
        self.result = result
        self.state = CalState.IDLE
        return result

    # -- inputs ---------------------------------------------------------------------------

    def on_fix(self, x: float, y: float) -> None:
        if self.state is CalState.AT_A:
            self.a.add(x, y)
        elif self.state is CalState.AT_B:
            self.b.add(x, y)

    def on_motion(self, dyaw: float, distance: float) -> None:
        if self.state is CalState.MOVING:
            self.dyaw += dyaw
            self.distance_m += distance
        elif self.state is CalState.AT_B:
            # The robot may creep after 'b'; the heading now differs from ψ_B by this.
            self.dyaw_since_b += dyaw

    def status(self) -> dict[str, object]:
        return {
            "state": self.state.value,
            "fixes_a": self.a.n,
            "fixes_b": self.b.n,
            "distance_m": round(self.distance_m, 3),
            "dyaw_deg": round(math.degrees(self.dyaw), 3),
            "result": self.result.as_dict() if self.result else None,
        }

    # -- helpers --------------------------------------------------------------------------

    def _need_fixes(self, pts: _Points, name: str) -> None:
        if pts.n < self.min_fixes:
            raise CalibrationError(
                f"only {pts.n} fixes at {name}, need at least {self.min_fixes}: "
                f"wait at {name} for more fixes"
            )

    def _restart(self, state: CalState) -> None:
        self.state = state
        self.a = _Points()
        self.b = _Points()
        self.dyaw = 0.0
        self.dyaw_since_b = 0.0
        self.distance_m = 0.0

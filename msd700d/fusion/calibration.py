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

The turn Δψ is not taken from the odometry on trust. The fixes collected while moving
say whether the robot drove straight or on an arc: an arc turning Δψ over a chord D
lies −(D·Δψ/2)·s(1−s) to the left of the chord at the fraction s along it, so a least-
squares fit of those lateral offsets (each fix ``gps_sigma_m``) gives the track's own
turn with its sigma. The odometry's turn has the sigma ``odo_dyaw_frac``·|Δψ| plus what
an unknown left/right wheel asymmetry (``asymmetry_sigma``, a fraction of the speed,
ω error = a·v/L2) adds over the distance. When the two agree within 3 sigma they are
fused; when they do not, the odometry is wrong (a softer tyre, a worn track): the
track's turn is used, and the asymmetry that explains the difference is reported
(``implied_asymmetry``) so the filter can start from it. When the track's turn alone
is too uncertain (the result's sigma above ``max_sigma_deg``) the calibration is
refused with the reason.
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
    dyaw_used: float = 0.0  # rad, the turn the result uses (odometry, track or both)
    dyaw_source: str = "odometry"  # "odometry", "odometry+track" or "track"
    track_dyaw: float | None = None  # rad, the turn fitted to the fixes while moving
    track_dyaw_sigma: float | None = None
    implied_asymmetry: float | None = None  # left/right scale difference (fraction)
    implied_asymmetry_sigma: float | None = None

    def as_dict(self) -> dict[str, float | int | str | None]:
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
            "dyaw_used_deg": round(math.degrees(self.dyaw_used), 3),
            "dyaw_source": self.dyaw_source,
            "track_dyaw_deg": _deg(self.track_dyaw),
            "track_dyaw_sigma_deg": _deg(self.track_dyaw_sigma),
            "implied_asymmetry": _round(self.implied_asymmetry, 5),
            "implied_asymmetry_sigma": _round(self.implied_asymmetry_sigma, 5),
        }


def _deg(v: float | None) -> float | None:
    return None if v is None else round(math.degrees(v), 3)


def _round(v: float | None, n: int) -> float | None:
    return None if v is None else round(v, n)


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
    wheel_base_m: float = 0.325  # L2, for the asymmetry's effect on the turn
    asymmetry_sigma: float = 0.02  # prior 1-sigma of the left/right scale difference
    max_sigma_deg: float = 15.0  # refuse a result less certain than this
    state: CalState = CalState.IDLE
    dyaw: float = 0.0
    dyaw_since_b: float = 0.0
    distance_m: float = 0.0
    a: _Points = field(default_factory=_Points)
    b: _Points = field(default_factory=_Points)
    moving: list[tuple[float, float]] = field(default_factory=list)
    result: CalibrationResult | None = None
    # The largest sigma of the fixes collected, when every one came with its own (an
    # RTK receiver's GST); None once one came without.
    fix_sigma_m: float | None = 0.0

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
        dyaw, var_dyaw, source, track, asym = self._turn(ax, ay, de, dn, chord_len)
        side = 2.0 * self.gps_offset_m * math.sin(0.5 * dyaw)
        axle_len = math.sqrt(max(chord_len * chord_len - side * side, 1e-9))
        chord_yaw = math.atan2(dn, de) - math.atan2(side, axle_len)
        yaw = chord_yaw + 0.5 * dyaw

        # Uncertainty: the means' errors across the chord tilt it; Δψ's error enters half.
        sa = max(self.a.spread(), 0.0)
        sb = max(self.b.spread(), 0.0)
        # The fixes' spread underestimates a wandering GPS error (it is correlated over
        # tens of seconds), so a mean is never trusted beyond gps_sigma_m/√2.
        floor = self._gps_sigma() / math.sqrt(2.0)
        var_a = max(sa * sa / self.a.n, floor * floor)
        var_b = max(sb * sb / self.b.n, floor * floor)
        var_chord = (var_a + var_b) / (chord_len * chord_len)
        sigma = math.sqrt(var_chord + 0.25 * var_dyaw)
        if source == "track" and sigma > math.radians(self.max_sigma_deg):
            why = (
                f"the odometry's turn {math.degrees(self.dyaw):.0f}° disagrees with the fix "
                f"track's {math.degrees(track[0]):.0f}° ± {math.degrees(track[1]):.0f}°, and "
                if track is not None
                else ""
            )
            raise CalibrationError(
                f"{why}the heading would be ± {math.degrees(sigma):.1f}°, above "
                f"{self.max_sigma_deg:g}°: drive a longer, straighter baseline"
            )
        result = CalibrationResult(
            yaw=wrap_angle(yaw),
            sigma_yaw=sigma,
            baseline_m=chord_len,
            chord_yaw=wrap_angle(chord_yaw),
            dyaw=self.dyaw,
            n_a=self.a.n,
            n_b=self.b.n,
            sigma_a_m=sa,
            sigma_b_m=sb,
            dyaw_used=dyaw,
            dyaw_source=source,
            track_dyaw=None if track is None else track[0],
            track_dyaw_sigma=None if track is None else track[1],
            implied_asymmetry=None if asym is None else asym[0],
            implied_asymmetry_sigma=None if asym is None else asym[1],
        )
        self.result = result
        self.state = CalState.IDLE
        return result

    def _turn(
        self, ax: float, ay: float, de: float, dn: float, d: float
    ) -> tuple[float, float, str, tuple[float, float] | None, tuple[float, float] | None]:
        """The turn A→B to use: (Δψ, its variance, its source, the track's (Δψ, σ) or
        None, the implied asymmetry (value, σ) or None)."""
        odo = self.dyaw
        per_turn = self.distance_m / self.wheel_base_m  # Δψ error per unit asymmetry
        var_odo = (self.odo_dyaw_frac * odo) ** 2 + (self.asymmetry_sigma * per_turn) ** 2
        track = self._track_turn(ax, ay, de, dn, d)
        if track is None:
            return odo, var_odo, "odometry", None, None
        tz, tvar = track
        diff = odo - tz
        trk = (tz, math.sqrt(tvar))
        if diff * diff <= 9.0 * (var_odo + tvar):
            w = tvar / (tvar + var_odo)
            return (
                w * odo + (1.0 - w) * tz,
                var_odo * tvar / (var_odo + tvar),
                "odometry+track",
                trk,
                None,
            )
        # The odometry turned where the robot did not (or the other way): an asymmetry.
        asym = None
        if per_turn > 0:
            asym = (diff / per_turn, math.sqrt(tvar + (self.odo_dyaw_frac * odo) ** 2) / per_turn)
        return tz, tvar, "track", trk, asym

    def _track_turn(
        self, ax: float, ay: float, de: float, dn: float, d: float
    ) -> tuple[float, float] | None:
        """The turn (rad, variance) of a circular arc from A to B fitted to the fixes
        taken while moving, or None with fewer than 3 fixes well inside the chord."""
        ux, uy = de / d, dn / d
        sgg = sge = sg = 0.0
        n = 0
        for x, y in self.moving:
            px, py = x - ax, y - ay
            s = (px * ux + py * uy) / d
            if not 0.05 < s < 0.95:
                continue
            lateral = ux * py - uy * px  # left of the chord, m
            g = -0.5 * d * s * (1.0 - s)
            sgg += g * g
            sge += g * lateral
            sg += g
            n += 1
        if n < 3 or sgg <= 0.0:
            return None
        # The white part of the fixes' error averages out over the fit; their wander, a
        # metre or two over the drive, does not: it bends the track as a whole, taken
        # here as a common lateral error of half gps_sigma_m (so a 20 m baseline knows
        # its turn to ~±35° on a consumer receiver, and only a large disagreement counts).
        gps_sigma = self._gps_sigma()
        corr = 0.5 * gps_sigma * sg / sgg
        return sge / sgg, gps_sigma**2 / sgg + corr * corr

    # -- inputs ---------------------------------------------------------------------------

    def on_fix(self, x: float, y: float, sigma_m: float | None = None) -> None:
        """A fix, with its own per-axis sigma when the receiver says it trustworthily
        (RTK: GST); without one the fixes count as ``gps_sigma_m``."""
        if self.state is CalState.IDLE:
            return
        if sigma_m is None or not math.isfinite(sigma_m) or self.fix_sigma_m is None:
            self.fix_sigma_m = None
        else:
            self.fix_sigma_m = max(self.fix_sigma_m, sigma_m)
        if self.state is CalState.AT_A:
            self.a.add(x, y)
        elif self.state is CalState.AT_B:
            self.b.add(x, y)
        elif self.state is CalState.MOVING:
            self.moving.append((x, y))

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

    def _gps_sigma(self) -> float:
        """The fixes' error scale: ``gps_sigma_m``, or the largest sigma the fixes came
        with if every one did and it is smaller, so that centimetre fixes give a
        calibration of their own precision (a mean of RTK fixes is good to the
        centimetre, wander included) rather than a consumer receiver's."""
        s = self.fix_sigma_m
        return min(s, self.gps_sigma_m) if s is not None and s > 0 else self.gps_sigma_m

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
        self.moving = []
        self.fix_sigma_m = 0.0
        self.dyaw = 0.0
        self.dyaw_since_b = 0.0
        self.distance_m = 0.0

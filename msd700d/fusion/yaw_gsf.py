"""Heading from motion alone: a Gaussian-sum yaw estimator (a bank of small EKFs).

Without a course over ground, a compass or an A→B manoeuvre, the heading is only seen
through the shape of the fix track against the odometry's: drive anywhere — arcs
included — and exactly one rotation of the odometry's path lines up with the fixes. A
single EKF started from a guess cannot find it (its linearisation is meaningless 90°
off), so, as PX4's EKF2 does for a vehicle without a magnetometer (``EKFGSF_yaw``), a
bank of ``n_models`` EKFs starts from yaws spread evenly round the circle, each fusing
the same fixes, and each is weighted by how well it predicted them (the Gaussian
density of its innovation). The composite yaw is the weighted circular mean and its
variance the weighted spread plus the weighted variances, so it is small only once
one hypothesis (or a tight cluster) has won.

Each model's state is the axle position and the yaw, [x, y, ψ]. It is moved by the
odometry's displacement between two fixes, taken in the odometry's own frame
(``fusion.chord``'s dead reckoning, so nothing runs per odometry sample) and rotated by
the model's yaw. The receiver's slow wander is not a state here: the position takes a
random walk of the wander's diffusion rate (2·b/τ per second), so a model follows the
wander and is judged on the track's shape, while the white part is the fix's noise.
Unknown scale and skid errors enter as yaw noise proportional to the turn and to the
distance driven.

Pure and deterministic: no clock, no I/O; time and data arrive with each call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from .motion import wrap_angle

__all__ = ["GsfParams", "MotionYaw", "YawGsf"]

_TWO_PI = 2.0 * math.pi
# Below this a model's weight is clipped (PX4 does the same): a model that lost once
# can win again if the drive later shows it was right (a wrong yaw-rate scale, say).
_MIN_WEIGHT = 1e-5
# Innovations beyond this many sigma are shrunk to it: one multipath jump must not
# decide between the hypotheses.
_CLIP_NIS = 25.0


@dataclass(frozen=True, slots=True)
class GsfParams:
    """The bank's settings (see ``[heading]`` in the configuration).

    ``yaw_noise_frac``: 1-sigma of the odometry turn as a fraction of it (scale, skid);
    ``yaw_noise_per_m``: yaw random walk per metre driven (rad/√m: a left/right wheel
    asymmetry or slip the odometry cannot know about); ``lever_arm``: antenna ahead of
    the axle (m).
    """

    n_models: int = 8
    yaw_noise_frac: float = 0.1
    yaw_noise_per_m: float = math.radians(1.0)
    lever_arm: float = 0.0


class _Model:
    __slots__ = ("p00", "p01", "p02", "p11", "p12", "p22", "psi", "w", "x", "y")

    def __init__(self, x: float, y: float, psi: float, var_xy: float, var_psi: float, w: float):
        self.x, self.y, self.psi, self.w = x, y, psi, w
        self.p00 = self.p11 = var_xy
        self.p22 = var_psi
        self.p01 = self.p02 = self.p12 = 0.0


class YawGsf:
    """The bank. ``start`` at a fix, then per fix ``predict`` (the odometry's motion
    since the previous one) and ``update`` (the fix). ``yaw`` / ``var`` are the
    composite; ``distance_m`` the odometry distance since the start."""

    __slots__ = ("_models", "distance_m", "p", "started", "updates", "var", "yaw")

    def __init__(self, params: GsfParams) -> None:
        if params.n_models < 2:
            raise ValueError(f"n_models must be at least 2, got {params.n_models}")
        self.p = params
        self._models: list[_Model] = []
        self.started = False
        self.yaw = 0.0
        self.var = math.pi**2
        self.distance_m = 0.0
        self.updates = 0

    def start(self, zx: float, zy: float, var_xy: float) -> None:
        """Restart all hypotheses at a fix (antenna position, its per-axis variance)."""
        n = self.p.n_models
        inc = _TWO_PI / n
        l1 = self.p.lever_arm
        self._models = []
        for i in range(n):
            psi = wrap_angle(-math.pi + (i + 0.5) * inc)
            x = zx - l1 * math.cos(psi)
            y = zy - l1 * math.sin(psi)
            self._models.append(_Model(x, y, psi, var_xy, (0.5 * inc) ** 2, 1.0 / n))
        self.started = True
        self.distance_m = 0.0
        self.updates = 0
        self._composite()

    def stop(self) -> None:
        """Forget everything (the motion since the last fix is unknown)."""
        self.started = False
        self._models = []
        self.var = math.pi**2

    @property
    def sigma(self) -> float:
        return math.sqrt(self.var)

    @property
    def weights(self) -> list[float]:
        return [m.w for m in self._models]

    @property
    def yaws(self) -> list[float]:
        return [m.psi for m in self._models]

    def predict(
        self,
        dx: float,
        dy: float,
        dpsi: float,
        distance: float,
        dt: float,
        q_xy: float,
        turn_var_frac: float = 0.0,
    ) -> None:
        """Move every model by the odometry's displacement (dx, dy) of the axle, given in
        a frame whose x axis is the heading at the previous fix, and its turn ``dpsi``;
        ``distance`` (m) driven and ``dt`` (s) elapsed set the noise; ``q_xy`` (m²) is
        the position's random-walk variance over the step (the wander's change);
        ``turn_var_frac`` the relative variance of the turn's scale (the yaw-rate scale
        the odometry was integrated with is itself uncertain)."""
        if not self.started:
            return
        p = self.p
        var_psi = (p.yaw_noise_frac**2 + turn_var_frac) * dpsi * dpsi
        var_psi += p.yaw_noise_per_m**2 * abs(distance)
        for m in self._models:
            c = math.cos(m.psi)
            s = math.sin(m.psi)
            ex = c * dx - s * dy
            ey = s * dx + c * dy
            m.x += ex
            m.y += ey
            m.psi = wrap_angle(m.psi + dpsi)
            # F = [[1, 0, −ey], [0, 1, ex], [0, 0, 1]]: P ← F P Fᵀ + Q.
            p02 = m.p02 - ey * m.p22
            p12 = m.p12 + ex * m.p22
            m.p00 += -2.0 * ey * m.p02 + ey * ey * m.p22 + q_xy
            m.p01 += -ey * m.p12 + ex * m.p02 - ex * ey * m.p22
            m.p11 += 2.0 * ex * m.p12 + ex * ex * m.p22 + q_xy
            m.p02 = p02
            m.p12 = p12
            m.p22 += var_psi
        self.distance_m += abs(distance)

    def update(self, zx: float, zy: float, r_var: float) -> None:
        """Fuse an antenna fix (east, north; per-axis white variance ``r_var``) in every
        model and reweight the models by its likelihood."""
        if not self.started:
            return
        l1 = self.p.lever_arm
        dens: list[float] = []
        for m in self._models:
            c = math.cos(m.psi)
            s = math.sin(m.psi)
            y0 = zx - (m.x + l1 * c)
            y1 = zy - (m.y + l1 * s)
            # H = [[1, 0, −l1 s], [0, 1, l1 c]]; PHᵀ columns and S = H P Hᵀ + R.
            h2x, h2y = -l1 * s, l1 * c
            a0 = m.p00 + m.p02 * h2x
            a1 = m.p01 + m.p12 * h2x
            a2 = m.p02 + m.p22 * h2x
            b0 = m.p01 + m.p02 * h2y
            b1 = m.p11 + m.p12 * h2y
            b2 = m.p12 + m.p22 * h2y
            s00 = a0 + h2x * a2 + r_var
            s01 = b0 + h2x * b2
            s11 = b1 + h2y * b2 + r_var
            det = s00 * s11 - s01 * s01
            if not (det > 0.0 and math.isfinite(det)):
                dens.append(0.0)
                continue
            i00, i01, i11 = s11 / det, -s01 / det, s00 / det
            nis = y0 * (i00 * y0 + i01 * y1) + y1 * (i01 * y0 + i11 * y1)
            dens.append(math.exp(-0.5 * min(nis, 50.0)) / math.sqrt(det))
            scale = math.sqrt(_CLIP_NIS / nis) if nis > _CLIP_NIS else 1.0
            u0 = (i00 * y0 + i01 * y1) * scale  # S⁻¹ y
            u1 = (i01 * y0 + i11 * y1) * scale
            m.x += a0 * u0 + b0 * u1
            m.y += a1 * u0 + b1 * u1
            m.psi = wrap_angle(m.psi + a2 * u0 + b2 * u1)
            # P ← P − K S Kᵀ = P − [a b] S⁻¹ [a b]ᵀ.
            ka0 = i00 * a0 + i01 * b0
            kb0 = i01 * a0 + i11 * b0
            ka1 = i00 * a1 + i01 * b1
            kb1 = i01 * a1 + i11 * b1
            ka2 = i00 * a2 + i01 * b2
            kb2 = i01 * a2 + i11 * b2
            m.p00 = max(m.p00 - (a0 * ka0 + b0 * kb0), 1e-6)
            m.p01 -= a0 * ka1 + b0 * kb1
            m.p02 -= a0 * ka2 + b0 * kb2
            m.p11 = max(m.p11 - (a1 * ka1 + b1 * kb1), 1e-6)
            m.p12 -= a1 * ka2 + b1 * kb2
            m.p22 = max(m.p22 - (a2 * ka2 + b2 * kb2), 1e-8)
        total = 0.0
        clipped = 0
        for m, d in zip(self._models, dens, strict=True):
            m.w *= d
            if m.w < _MIN_WEIGHT:
                m.w = _MIN_WEIGHT
                clipped += 1
            total += m.w
        if clipped == len(self._models):
            # Every model failed to explain the fix: start again from it.
            self.start(zx, zy, r_var)
            return
        for m in self._models:
            m.w /= total
        self.updates += 1
        self._composite()

    def _composite(self) -> None:
        sc = sum(m.w * math.cos(m.psi) for m in self._models)
        ss = sum(m.w * math.sin(m.psi) for m in self._models)
        yaw = math.atan2(ss, sc)
        var = 0.0
        for m in self._models:
            d = wrap_angle(m.psi - yaw)
            var += m.w * (m.p22 + d * d)
        self.yaw = yaw
        self.var = var

    def status(self) -> dict[str, float | int | bool]:
        return {
            "running": self.started,
            "yaw_deg": round(math.degrees(self.yaw), 2),
            "sigma_deg": round(math.degrees(self.sigma), 2),
            "distance_m": round(self.distance_m, 1),
            "updates": self.updates,
        }


class PathLike(Protocol):
    """What the driver needs of a dead-reckoned path (``fusion.chord.ChordTracker``)."""

    def pose_at(self, t: float) -> tuple[float, float, float] | None: ...

    def turn_since(self, psi: float) -> float: ...


class MotionYaw:
    """Drives the bank from fixes and a dead-reckoned odometry path: at each fix (at
    most one per ``min_interval_s``) the path's motion since the previous one is the
    prediction and the fix the update. A fix the path does not cover (an odometry gap,
    the tracker restarted) restarts the bank."""

    __slots__ = ("_anchor_t", "bank", "min_interval_s", "restarts", "tau_s")

    def __init__(self, params: GsfParams, min_interval_s: float, tau_s: float) -> None:
        self.bank = YawGsf(params)
        self.min_interval_s = min_interval_s
        self.tau_s = tau_s
        self._anchor_t: float | None = None
        self.restarts = 0

    def stop(self) -> None:
        self.bank.stop()
        self._anchor_t = None

    def on_fix(
        self,
        t: float,
        path: PathLike,
        zx: float,
        zy: float,
        white_var: float,
        bias_var: float,
        turn_var_frac: float = 0.0,
    ) -> float | None:
        """A fix at its epoch ``t``; returns the composite yaw carried to the path's
        latest sample when the bank was updated, else None. ``turn_var_frac``: the
        relative variance of the path's turns (its yaw-rate scale's)."""
        here = path.pose_at(t)
        bank = self.bank
        a = self._anchor_t
        prev = None if a is None else path.pose_at(a)
        if here is None or prev is None or not bank.started:
            if here is None:
                self.stop()
                return None
            if bank.started:
                self.restarts += 1
            bank.start(zx, zy, white_var + bias_var)
            self._anchor_t = t
            return None
        assert a is not None
        dt = t - a
        if dt < self.min_interval_s:
            return None
        c, s = math.cos(prev[2]), math.sin(prev[2])
        ex, ey = here[0] - prev[0], here[1] - prev[1]
        dx, dy = c * ex + s * ey, -s * ex + c * ey
        q_xy = 2.0 * bias_var * dt / self.tau_s if self.tau_s > 0 else 0.0
        bank.predict(dx, dy, here[2] - prev[2], math.hypot(dx, dy), dt, q_xy, turn_var_frac)
        bank.update(zx, zy, white_var)
        self._anchor_t = t
        return wrap_angle(bank.yaw + path.turn_since(here[2]))

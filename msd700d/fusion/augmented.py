"""The estimator's filter: an EKF over the pose plus what the research document assumed
away.

State s = [x, y, yaw, k, c, bx, by] (see ``fusion.motion``, "the augmented model"):

- x, y, yaw: the axle centre, metres east/north of the datum, yaw CCW from east;
- k: yaw-rate scale, ω = k·ω_odo. A skid-steer's effective track is wider than its
  wheel spacing (L2/k), so odometry overstates turns by tens of percent; k is learnt
  from GPS (position and course) with a small random walk of its own;
- c: speed scale, v = c·v_odo (tyre wear, pressure, slip on the straight);
- bx, by: the receiver's slowly wandering error, first-order Gauss–Markov with time
  constant τ and stationary variance set from the current fix sigma, so consecutive
  fixes are not treated as independent.

Prediction uses the arc motion with (c·v_odo, k·ω_odo); its Jacobians F = ∂f/∂s and
G = ∂f/∂(v_odo, ω_odo) are written out by hand below and checked against the readable
``motion.augmented_jacobians`` and finite differences in the tests; the FilterPy oracle
test drives ``filterpy.kalman.ExtendedKalmanFilter`` with the same model.

Two cores carry the same algebra behind one interface: the compiled ``_ekf7.Core``
(``_ekf7.c``, ~0.3 µs a predict) and :class:`PyCore` below, plain floats on a flat
row-major covariance for the prediction and numpy for the updates (~20 µs a predict),
used where the extension could not be built. :class:`AugmentedEkf` is the filter on the
compiled core when there is one; ``IMPLEMENTATION`` says which. The tests hold both cores
to the readable model, to FilterPy and to each other. docs/decisions.md has the costs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .motion import wrap_angle

try:
    from . import _ekf7  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover - built without a compiler
    _ekf7 = None

N = 7
IX, IY, IYAW, IK, IC, IBX, IBY = range(N)

_sin = math.sin
_cos = math.cos
_exp = math.exp
_isfinite = math.isfinite
_PI = math.pi

# The scales are physical: a track more than 5× the wheel spacing or a speed off by 50 %
# is a broken sensor, not something to learn; clamping keeps a bad stretch of data from
# taking the filter somewhere it cannot come back from.
K_RANGE = (0.2, 1.5)
C_RANGE = (0.5, 1.5)


@dataclass(slots=True)
class AugmentedNoise:
    """Process noise of one noise set (before / after calibration).

    Wheel speed error σ = floor + frac·|v| per wheel (1-s averaged, m/s); extra yaw-rate
    noise ``yaw_rate_density`` (rad²/s) and ``yaw_rate_frac`` of |ω_odo| (1-s averaged);
    ``document_sigma`` replaces all of it when the document's Q is selected.
    """

    wheel_sigma_mps: float
    wheel_sigma_frac: float
    yaw_rate_density: float
    yaw_rate_frac: float
    document_sigma: float


class PyCore:
    """The filter core in Python: the state, the covariance and the hot paths.

    The same interface as the compiled ``_ekf7.Core``: ``s`` (state), ``p_flat`` (the
    covariance, row-major), the model parameters as attributes, ``predict``, the updates,
    ``copy_state`` / ``restore`` snapshots.
    """

    __slots__ = (
        "_I",
        "_noise",
        "_p",
        "bias_var",
        "c_density",
        "c_range",
        "document_noise",
        "innovation",
        "k_density",
        "k_range",
        "l1",
        "l2",
        "nis",
        "s",
        "tau_b",
    )

    def __init__(self) -> None:
        self.l2 = 0.325
        self.l1 = 0.0
        self.tau_b = 30.0
        self.k_density = 0.0
        self.c_density = 0.0
        self.bias_var = 0.0
        self.document_noise = False
        self.k_range = (-math.inf, math.inf)
        self.c_range = (-math.inf, math.inf)
        self._noise = (0.0, 0.0, 0.0, 0.0, 0.0)
        self.s = [0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]
        self._p = np.eye(N).ravel().tolist()
        self._I = np.eye(N)
        self.innovation: tuple[float, ...] = ()
        self.nis = 0.0

    def set_noise(
        self,
        wheel_sigma_mps: float,
        wheel_sigma_frac: float,
        yaw_rate_density: float,
        yaw_rate_frac: float,
        document_sigma: float,
    ) -> None:
        self._noise = (
            wheel_sigma_mps,
            wheel_sigma_frac,
            yaw_rate_density,
            yaw_rate_frac,
            document_sigma,
        )

    @property
    def x(self) -> float:
        return self.s[IX]

    @property
    def y(self) -> float:
        return self.s[IY]

    @property
    def yaw(self) -> float:
        return self.s[IYAW]

    @property
    def p_flat(self) -> list[float]:
        return list(self._p)

    @p_flat.setter
    def p_flat(self, value: list[float]) -> None:
        self._p = [float(v) for v in value]

    def cov3(self) -> tuple[float, float, float, float, float, float, float, float, float]:
        """The 3×3 covariance of (x, y, yaw), row-major."""
        p = self._p
        return (p[0], p[1], p[2], p[7], p[8], p[9], p[14], p[15], p[16])

    def copy_state(self) -> tuple[list[float], list[float]]:
        return list(self.s), list(self._p)

    def restore(self, snap: tuple[list[float], list[float]]) -> None:
        self.s = list(snap[0])
        self._p = list(snap[1])

    def snapshot_value(self, snap: tuple[list[float], list[float]], i: int) -> float:
        """State entry ``i`` as it was in a snapshot from :meth:`copy_state`."""
        return snap[0][i]

    # -- predict ------------------------------------------------------------------------

    def predict(self, v_odo: float, w_odo: float, dt: float, v_left: float, v_right: float) -> None:
        """Move along the arc at (c·v_odo, k·ω_odo) for dt s; the wheels set the noise.
        No time (dt ≤ 0) or a non-finite input is no motion: nothing changes."""
        if not (dt > 0.0 and _isfinite(dt) and _isfinite(v_odo + w_odo + v_left + v_right)):
            return
        s = self.s
        yaw, k, c = s[IYAW], s[IK], s[IC]
        w = k * w_odo
        half = 0.5 * w * dt
        if half != 0.0:
            sn_h = _sin(half)
            sc = sn_h / half
        else:
            sn_h = 0.0
            sc = 1.0
        base = v_odo * dt * sc  # the chord per unit speed scale
        chord = c * base
        phi = yaw + half
        cp = _cos(phi)
        sp = _sin(phi)
        dx = chord * cp
        dy = chord * sp
        s[IX] += dx
        s[IY] += dy
        yaw += w * dt
        if yaw > _PI or yaw <= -_PI:
            yaw = wrap_angle(yaw)
        s[IYAW] = yaw
        fb = _exp(-dt / self.tau_b)
        s[IBX] *= fb
        s[IBY] *= fb

        # ∂chord/∂ω (through sinc) and the Jacobian columns for yaw, k, c.
        if -1e-2 < half < 1e-2:
            h2 = half * half
            dsc = half * (-1.0 / 3.0 + h2 * (1.0 / 30.0 - h2 / 840.0))
        else:
            dsc = (half * _cos(half) - sn_h) / (half * half)
        hdt = 0.5 * dt
        dchord_dw = c * v_odo * dt * dsc * hdt
        gw0 = cp * dchord_dw - dy * hdt  # ∂(x, y)/∂ω
        gw1 = sp * dchord_dw + dx * hdt
        f02 = -dy
        f12 = dx
        f03 = gw0 * w_odo
        f13 = gw1 * w_odo
        f23 = dt * w_odo
        f04 = base * cp
        f14 = base * sp
        # P ← F P Fᵀ on the flat row-major list: F is the identity but for the yaw, k and
        # c columns of the first three rows and the wander's decay, so A = F P is three
        # row combinations and two scalings, and A Fᵀ the same on columns.
        p = self._p
        r2 = p[14:21]
        r3 = p[21:28]
        r4 = p[28:35]
        a0 = [
            x0 + f02 * x2 + f03 * x3 + f04 * x4
            for x0, x2, x3, x4 in zip(p[0:7], r2, r3, r4, strict=True)
        ]
        a1 = [
            x1 + f12 * x2 + f13 * x3 + f14 * x4
            for x1, x2, x3, x4 in zip(p[7:14], r2, r3, r4, strict=True)
        ]
        a2 = [x2 + f23 * x3 for x2, x3 in zip(r2, r3, strict=True)]
        a5 = [fb * x for x in p[35:42]]
        a6 = [fb * x for x in p[42:49]]
        P: list[float] = []
        ext = P.extend
        for b0, b1, b2, b3, b4, b5, b6 in (a0, a1, a2, r3, r4, a5, a6):
            ext(
                (
                    b0 + f02 * b2 + f03 * b3 + f04 * b4,
                    b1 + f12 * b2 + f13 * b3 + f14 * b4,
                    b2 + f23 * b3,
                    b3,
                    b4,
                    fb * b5,
                    fb * b6,
                )
            )

        wheel_mps, wheel_frac, yaw_density, yaw_frac, document_sigma = self._noise
        if self.document_noise:
            q = document_sigma * dt
            hq = document_sigma / self.l2
            P[0] += q * q
            P[8] += q * q
            P[16] += hq * hq
        else:
            sl = wheel_mps + wheel_frac * abs(v_left)
            sr = wheel_mps + wheel_frac * abs(v_right)
            inv_dt = 1.0 / dt
            ql = sl * sl * inv_dt
            qr = sr * sr * inv_dt
            inv_l2 = 1.0 / self.l2
            sv = 0.25 * (ql + qr)
            svw = 0.5 * (qr - ql) * inv_l2
            wk = yaw_frac * (v_right - v_left) * inv_l2
            sw = (ql + qr) * inv_l2 * inv_l2 + (yaw_density + wk * wk) * inv_dt
            # G = ∂f/∂(v_odo, ω_odo): the (v, ω) columns scaled by c and k.
            g00 = cp * dt * sc * c
            g10 = sp * dt * sc * c
            g01 = gw0 * k
            g11 = gw1 * k
            g21 = dt * k
            m00 = sv * g00 + svw * g01
            m01 = svw * g00 + sw * g01
            m10 = sv * g10 + svw * g11
            m11 = svw * g10 + sw * g11
            q01 = g10 * m00 + g11 * m01
            q02 = g21 * m01
            q12 = g21 * m11
            P[0] += g00 * m00 + g01 * m01
            P[1] += q01
            P[7] += q01
            P[8] += g10 * m10 + g11 * m11
            P[2] += q02
            P[14] += q02
            P[9] += q12
            P[15] += q12
            P[16] += g21 * g21 * sw
        qb = self.bias_var * (1.0 - fb * fb)
        P[24] += self.k_density * dt
        P[32] += self.c_density * dt
        P[40] += qb
        P[48] += qb
        self._p = P

    # -- updates ------------------------------------------------------------------------

    def _update(
        self,
        y: np.ndarray,
        H: np.ndarray,
        R: np.ndarray,
        gate: float,
        frozen: tuple[int, ...] = (),
    ) -> bool:
        """The EKF update for innovation y, Jacobian H and noise R (Joseph form).

        The innovation and its NIS y'S⁻¹y are kept; a NIS above ``gate`` leaves the
        state untouched and returns False.
        """
        P = np.array(self._p).reshape(N, N)
        PHt = P @ H.T
        S = H @ PHt + R
        # S is 1×1 or 2×2: its inverse in closed form (np.linalg.inv costs ~20 µs). A
        # singular S (no uncertainty at all) gives an infinite NIS: never fused.
        if len(S) == 1:
            det = float(S[0, 0])
            Si = np.array([[1.0 / det]]) if det != 0.0 else None
        else:
            a, b, c, d = S.ravel().tolist()
            det = a * d - b * c
            Si = np.array([[d / det, -b / det], [-c / det, a / det]]) if det != 0.0 else None
        nis = float(y @ Si @ y) if Si is not None else math.inf
        self.nis = nis
        self.innovation = tuple(y.tolist())
        if not (nis <= gate and _isfinite(nis)):  # a NaN or infinite NIS is never fused
            return False
        K = PHt @ Si
        if frozen:
            # Schmidt ("consider") update: these states keep their value; the Joseph form
            # below gives the right covariance for this suboptimal gain.
            K[list(frozen), :] = 0.0
        dx = (K @ y).tolist()
        s = self.s
        for i in range(N):
            s[i] += dx[i]
        s[IYAW] = wrap_angle(s[IYAW])
        s[IK] = min(max(s[IK], self.k_range[0]), self.k_range[1])
        s[IC] = min(max(s[IC], self.c_range[0]), self.c_range[1])
        IKH = self._I - K @ H
        P = IKH @ P @ IKH.T + K @ R @ K.T
        self._p = (0.5 * (P + P.T)).ravel().tolist()
        return True

    def update_position(
        self,
        zx: float,
        zy: float,
        r_var: float,
        gate: float = math.inf,
        heading_from_position: bool = True,
    ) -> bool:
        """Fuse an antenna fix (east, north) whose white error has variance r_var (m²)
        per axis; h = position of the antenna L1 ahead of the axle + the wander."""
        s = self.s
        l1 = self.l1
        cy = _cos(s[IYAW])
        sy = _sin(s[IYAW])
        y = np.array([zx - (s[IX] + l1 * cy + s[IBX]), zy - (s[IY] + l1 * sy + s[IBY])])
        H = np.array(
            [
                [1.0, 0.0, -l1 * sy, 0.0, 0.0, 1.0, 0.0],
                [0.0, 1.0, l1 * cy, 0.0, 0.0, 0.0, 1.0],
            ]
        )
        frozen = () if heading_from_position else (IYAW, IK)
        return self._update(y, H, np.array([[r_var, 0.0], [0.0, r_var]]), gate, frozen)

    def course_prediction(self, v_odo: float, w_odo: float) -> tuple[float, list[float]]:
        """(h, H row) of the antenna's course over ground; see motion.course_measurement."""
        s = self.s
        a = s[IK] * w_odo * self.l1
        b = s[IC] * v_odo
        d = a * a + b * b
        h = wrap_angle(s[IYAW] + math.atan2(a, b))
        dk = (w_odo * self.l1 * b) / d if d > 0 else 0.0
        dc = (-a * v_odo) / d if d > 0 else 0.0
        return h, [0.0, 0.0, 1.0, dk, dc, 0.0, 0.0]

    def update_course(
        self, course: float, r_var: float, v_odo: float, w_odo: float, gate: float = math.inf
    ) -> bool:
        """Fuse a course over ground (rad, CCW from east) with variance r_var (rad²)."""
        h, row = self.course_prediction(v_odo, w_odo)
        y = np.array([wrap_angle(course - h)])
        return self._update(y, np.array([row]), np.array([[r_var]]), gate)

    def speed_prediction(self, v_odo: float, w_odo: float) -> tuple[float, list[float]]:
        """(h, H row) of the antenna's speed over ground; see motion.speed_measurement."""
        s = self.s
        a = s[IK] * w_odo * self.l1
        b = s[IC] * v_odo
        h = math.hypot(a, b)
        dk = (a * w_odo * self.l1) / h if h > 0 else 0.0
        dc = (b * v_odo) / h if h > 0 else 0.0
        return h, [0.0, 0.0, 0.0, dk, dc, 0.0, 0.0]

    def update_speed(
        self, speed: float, r_var: float, v_odo: float, w_odo: float, gate: float = math.inf
    ) -> bool:
        """Fuse a speed over ground (m/s) with variance r_var (m²/s²): it observes the
        speed scale c (and, turning with a lever arm, k)."""
        h, row = self.speed_prediction(v_odo, w_odo)
        return self._update(np.array([speed - h]), np.array([row]), np.array([[r_var]]), gate)

    def update_yaw(self, yaw: float, r_var: float, gate: float = math.inf) -> bool:
        """Fuse a direct heading measurement (the A→B calibration's result)."""
        y = np.array([wrap_angle(yaw - self.s[IYAW])])
        row = np.zeros((1, N))
        row[0, IYAW] = 1.0
        return self._update(y, row, np.array([[r_var]]), gate)


class _Filter:
    """What both cores share: construction from the model's parameters, the noise set,
    the covariance as a matrix and the rare state surgery (resets, heading by hand)."""

    __slots__ = ()

    # Provided by the core (declared for the type checker).
    s: list[float]
    p_flat: list[float]
    l1: float
    l2: float
    tau_b: float
    k_density: float
    c_density: float
    document_noise: bool
    k_range: tuple[float, float]
    c_range: tuple[float, float]
    set_noise: Callable[..., None]

    def __init__(
        self,
        wheel_base: float,
        gps_offset: float,
        noise: AugmentedNoise,
        *,
        document_noise: bool = False,
        tau_b: float = 30.0,
        k_density: float = 0.0,
        c_density: float = 0.0,
    ) -> None:
        super().__init__()
        self.l2 = wheel_base
        self.l1 = gps_offset
        self.noise = noise
        self.document_noise = document_noise
        self.tau_b = tau_b
        self.k_density = k_density
        self.c_density = c_density
        self.k_range = K_RANGE
        self.c_range = C_RANGE

    @property
    def noise(self) -> AugmentedNoise:
        return self._noise_set  # type: ignore[attr-defined]

    @noise.setter
    def noise(self, n: AugmentedNoise) -> None:
        self._noise_set = n  # type: ignore[attr-defined]
        self.set_noise(
            n.wheel_sigma_mps,
            n.wheel_sigma_frac,
            n.yaw_rate_density,
            n.yaw_rate_frac,
            n.document_sigma,
        )

    @property
    def P(self) -> np.ndarray:
        """The 7×7 covariance (a copy: assign it back to change it)."""
        return np.array(self.p_flat).reshape(N, N)

    @P.setter
    def P(self, value: np.ndarray) -> None:
        self.p_flat = np.asarray(value, dtype=float).ravel().tolist()

    def reset(self, s: list[float], variances: list[float]) -> None:
        """Start from state ``s`` with a diagonal covariance."""
        state = [float(v) for v in s]
        state[IYAW] = wrap_angle(state[IYAW])
        self.s = state
        self.P = np.diag(np.asarray(variances, dtype=float))

    def reset_position(self, x: float, y: float, var_xy: float, bias_var: float) -> None:
        """Jump the position (the glitch recovery): the wander restarts from zero and the
        position forgets its correlations; heading and scales are kept."""
        s = self.s
        s[IX], s[IY], s[IBX], s[IBY] = x, y, 0.0, 0.0
        self.s = s
        P = self.P
        for i in (IX, IY, IBX, IBY):
            P[i, :] = 0.0
            P[:, i] = 0.0
        P[IX, IX] = P[IY, IY] = var_xy
        P[IBX, IBX] = P[IBY, IBY] = bias_var
        self.P = P

    def restart_wander(self, bias_var: float) -> None:
        """The receiver's error changed kind (RTK float ↔ fixed): its new wander owes
        nothing to the old one. The wander restarts from zero with its own variance and
        no correlations; the position keeps its estimate and variance, so the next fixes
        move it by what the regime change moved them."""
        s = self.s
        s[IBX], s[IBY] = 0.0, 0.0
        self.s = s
        P = self.P
        for i in (IBX, IBY):
            P[i, :] = 0.0
            P[:, i] = 0.0
        P[IBX, IBX] = P[IBY, IBY] = bias_var
        self.P = P

    def set_yaw(self, yaw: float, var_yaw: float) -> None:
        """Replace the heading (set by hand): its correlations are dropped."""
        s = self.s
        s[IYAW] = wrap_angle(yaw)
        self.s = s
        P = self.P
        P[IYAW, :] = 0.0
        P[:, IYAW] = 0.0
        P[IYAW, IYAW] = var_yaw
        self.P = P


class PyAugmentedEkf(_Filter, PyCore):
    """The 7-state EKF on the pure-Python core."""

    __slots__ = ("_noise_set",)


if _ekf7 is not None:

    class CAugmentedEkf(_Filter, _ekf7.Core):
        """The 7-state EKF on the compiled core."""

        __slots__ = ("_noise_set",)

    AugmentedEkf: type[PyAugmentedEkf] | type[CAugmentedEkf] = CAugmentedEkf
    IMPLEMENTATION = "c"
else:  # pragma: no cover - the build without a compiler
    AugmentedEkf = PyAugmentedEkf
    IMPLEMENTATION = "python"

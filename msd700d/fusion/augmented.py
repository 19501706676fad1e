"""The estimator's filter: an EKF over the pose plus what the research document assumed
away.

State s = [x, y, yaw, k, c, bx, by, asym] (derived in ``tools/derive_ekf.py``):

- x, y, yaw: the axle centre, metres east/north of the datum, yaw CCW from east;
- k: yaw-rate scale, ω = k·ω_odo. A skid-steer's effective track is wider than its
  wheel spacing (L2/k), so odometry overstates turns by tens of percent; k is learnt
  from GPS (position and course) with a small random walk of its own;
- c: speed scale, v = c·v_odo (tyre wear, pressure, slip on the straight);
- bx, by: the receiver's slowly wandering error, first-order Gauss–Markov with time
  constant τ and stationary variance set from the current fix sigma, so consecutive
  fixes are not treated as independent;
- asym: the left/right wheel difference, ω = k·(ω_odo − asym·v_odo/L2): the right wheel
  reads (1 + asym/2), the left (1 − asym/2) times its true speed, so a straight drive
  looks like a turn to the odometry; learnt from the course, chords and fixes with a
  small random walk of its own.

Prediction uses the arc motion with (c·v_odo, k·(ω_odo − asym·v_odo/L2)). The model is
written once, in ``tools/derive_ekf.py``: sympy derives its Jacobians F = ∂f/∂s and
G = ∂f/∂(v_odo, ω_odo), the covariance prediction and the measurement functions with
their Jacobians, and prints them as ``_generated.py`` (used here) and ``_ekf_generated.h``
(compiled into the C core). The tests check the generated Jacobians against finite
differences, the motion against ``motion.predict_state``, and drive
``filterpy.kalman.ExtendedKalmanFilter`` with the same model as an oracle for the filter's
algebra.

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
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _generated as _gen
from ._generated import IASYM, IBX, IBY, IC, IK, IX, IY, IYAW, N
from .motion import wrap_angle
from .scale_regressor import regressor_turn

try:
    from . import _ekf7  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover - built without a compiler
    _ekf7 = None

__all__ = ["IASYM", "IBX", "IBY", "IC", "IK", "IX", "IY", "IYAW", "N"]

_predict = _gen.predict
_wheel_input_covariance = _gen.wheel_input_covariance
_document_noise = _gen.document_noise
_isfinite = math.isfinite
_PI = math.pi

# The scales are physical: a track more than 5× the wheel spacing or a speed off by 50 %
# is a broken sensor, not something to learn; clamping keeps a bad stretch of data from
# taking the filter somewhere it cannot come back from.
K_RANGE = (0.2, 1.5)
C_RANGE = (0.5, 1.5)
# The wheel asymmetry's default bound (``filter.wheel_asymmetry_max``): a tyre or track a
# few percent off is wear; beyond 6 % the odometry is broken, not miscalibrated.
ASYM_MAX = 0.06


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
        "asym_density",
        "asym_range",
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
        self.asym_density = 0.0
        self.document_noise = False
        self.k_range = (-math.inf, math.inf)
        self.c_range = (-math.inf, math.inf)
        self.asym_range = (-math.inf, math.inf)
        self._noise = (0.0, 0.0, 0.0, 0.0, 0.0)
        self.s = [0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]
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
        return (p[0], p[1], p[2], p[N], p[N + 1], p[N + 2], p[2 * N], p[2 * N + 1], p[2 * N + 2])

    def copy_state(self) -> tuple[list[float], list[float]]:
        return list(self.s), list(self._p)

    def restore(self, snap: tuple[list[float], list[float]]) -> None:
        self.s = list(snap[0])
        self._p = list(snap[1])

    def snapshot_value(self, snap: tuple[list[float], list[float]], i: int) -> float:
        """State entry ``i`` as it was in a snapshot from :meth:`copy_state`."""
        return snap[0][i]

    # -- predict ------------------------------------------------------------------------

    def predict(
        self,
        v_odo: float,
        w_odo: float,
        dt: float,
        v_left: float,
        v_right: float,
        w_reg: float | None = None,
    ) -> None:
        """Move along the arc at (c·v_odo, k·ω_odo) for dt s; the wheels set the noise.
        The yaw-rate scale's Jacobian is taken at ``w_reg``, the noise-free turn
        ω_odo − asym·v_odo/L2 as the caller knows it (default: that of this sample,
        the plain EKF; ``tools/derive_ekf.py``, transition_jacobians).
        No time (dt ≤ 0) or a non-finite input is no motion: nothing changes."""
        if w_reg is None:
            w_reg = w_odo - self.s[IASYM] * v_odo / self.l2
        if not (dt > 0.0 and _isfinite(dt) and _isfinite(v_odo + w_odo + v_left + v_right + w_reg)):
            return
        wheel_mps, wheel_frac, yaw_density, yaw_frac, document_sigma = self._noise
        if self.document_noise:
            sv = svw = sw = 0.0
            qx, qy, qyaw = _document_noise(document_sigma, self.l2, dt)
        else:
            sv, svw, sw = _wheel_input_covariance(
                v_left, v_right, dt, self.l2, wheel_mps, wheel_frac, yaw_density, yaw_frac
            )
            qx = qy = qyaw = 0.0
        s, self._p = _predict(
            self.s,
            self._p,
            v_odo,
            w_odo,
            w_reg,
            dt,
            self.tau_b,
            self.l2,
            sv,
            svw,
            sw,
            qx,
            qy,
            qyaw,
            self.k_density,
            self.c_density,
            self.bias_var,
            self.asym_density,
        )
        yaw = s[IYAW]
        if yaw > _PI or yaw <= -_PI:
            s[IYAW] = wrap_angle(yaw)
        self.s = s

    def reapply(self, events: list[Any], apply: Callable[[Any, bool], Any]) -> None:
        """The history's events (``fusion.history.Event``, oldest first) applied again on
        top of the state, each with a fresh snapshot first: an odometry step (kind
        ``"odo"``, data :meth:`predict_averaged`'s arguments) here, with its turn kept,
        any other through ``apply(event, False)``."""
        for e in events:
            e.snapshot = self.copy_state()
            if e.kind == "odo":
                e.turn = self.predict_averaged(*e.data)
            else:
                apply(e, False)

    def yaw_rate_var(self, v_left: float, v_right: float, dt: float) -> float:
        """The odometry's yaw-rate variance over a step of ``dt`` (rad²/s², dt > 0) by the
        noise set in use (``wheel_yaw_rate_var``)."""
        n = self._noise
        return _gen.wheel_yaw_rate_var(v_left, v_right, dt, self.l2, n[0], n[1], n[2], n[3])

    def predict_averaged(
        self,
        v_odo: float,
        w_odo: float,
        dt: float,
        v_left: float,
        v_right: float,
        w_avg: float,
        w_var: float,
    ) -> float:
        """:meth:`predict` with k's Jacobian at the averaged turn ``w_avg`` (of noise
        variance ``w_var``) less the asymmetry's share now: ``regressor_turn``
        (``fusion.scale_regressor``), the step as it is made and as a rewind re-applies it.
        Returns the step's odometry turn by the state before it, k·(ω − asym·v/L2)·dt."""
        s = self.s
        l2 = self.l2
        step_turn = _gen.body_rates(s[IK], 1.0, s[IASYM], v_odo, w_odo, l2)[1] * dt
        self.predict(
            v_odo, w_odo, dt, v_left, v_right, regressor_turn(w_avg, w_var, s[IASYM], v_odo, l2)
        )
        return step_turn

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
        s[IASYM] = min(max(s[IASYM], self.asym_range[0]), self.asym_range[1])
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
        h, H = _gen.gps_position(self.s, self.l1)
        y = np.array([zx - h[0], zy - h[1]])
        frozen = () if heading_from_position else (IYAW, IK, IASYM)
        return self._update(y, np.array(H), np.array([[r_var, 0.0], [0.0, r_var]]), gate, frozen)

    def course_prediction(self, v_odo: float, w_odo: float) -> tuple[float, list[float]]:
        """(h, H row) of the antenna's course over ground (rad, CCW from east): the
        direction of the antenna's velocity, yaw itself driving straight."""
        h, row = _gen.course(self.s, self.l1, self.l2, v_odo, w_odo)
        return wrap_angle(h), row

    def update_course(
        self, course: float, r_var: float, v_odo: float, w_odo: float, gate: float = math.inf
    ) -> bool:
        """Fuse a course over ground (rad, CCW from east) with variance r_var (rad²)."""
        h, row = self.course_prediction(v_odo, w_odo)
        y = np.array([wrap_angle(course - h)])
        return self._update(y, np.array([row]), np.array([[r_var]]), gate)

    def speed_prediction(self, v_odo: float, w_odo: float) -> tuple[float, list[float]]:
        """(h, H row) of the antenna's speed over ground (m/s): GPS measures it from the
        carrier's Doppler shift, free of the wander, so it observes the speed scale c."""
        return _gen.speed(self.s, self.l1, self.l2, v_odo, w_odo)

    def update_speed(
        self, speed: float, r_var: float, v_odo: float, w_odo: float, gate: float = math.inf
    ) -> bool:
        """Fuse a speed over ground (m/s) with variance r_var (m²/s²): it observes the
        speed scale c (and, turning with a lever arm, k)."""
        h, row = self.speed_prediction(v_odo, w_odo)
        return self._update(np.array([speed - h]), np.array([row]), np.array([[r_var]]), gate)

    def update_yaw(self, yaw: float, r_var: float, gate: float = math.inf) -> bool:
        """Fuse a direct heading measurement (the A→B calibration's result)."""
        h, row = _gen.heading(self.s)
        y = np.array([wrap_angle(yaw - h)])
        return self._update(y, np.array([row]), np.array([[r_var]]), gate)


class _Filter:
    """What both cores share: construction from the model's parameters, the noise set,
    the covariance as a matrix and the rare state surgery (resets, heading by hand)."""

    if not TYPE_CHECKING:
        # No instance dict on the filters; hidden from the type checker, which would
        # otherwise refuse the attributes the cores provide (declared below).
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
    asym_density: float
    k_range: tuple[float, float]
    c_range: tuple[float, float]
    asym_range: tuple[float, float]
    set_noise: Callable[..., None]
    _noise_set: AugmentedNoise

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
        asym_density: float = 0.0,
        asym_max: float = ASYM_MAX,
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
        self.asym_density = asym_density
        self.asym_range = (-asym_max, asym_max)

    @property
    def noise(self) -> AugmentedNoise:
        return self._noise_set

    @noise.setter
    def noise(self, n: AugmentedNoise) -> None:
        self._noise_set = n
        self.set_noise(
            n.wheel_sigma_mps,
            n.wheel_sigma_frac,
            n.yaw_rate_density,
            n.yaw_rate_frac,
            n.document_sigma,
        )

    @property
    def P(self) -> np.ndarray:
        """The N×N covariance (a copy: assign it back to change it)."""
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

    def pin_wander(self, bias_var: float) -> None:
        """One fix pins position + wander, not each alone: make them anti-correlated by
        the wander's variance ``bias_var`` (after a start or a reset from a fix)."""
        P = self.P
        P[IX, IBX] = P[IBX, IX] = -bias_var
        P[IY, IBY] = P[IBY, IY] = -bias_var
        self.P = P

    def update_state(self, i: int, z: float, r_var: float) -> None:
        """Fuse a direct measurement z (variance r_var) of state entry ``i`` — e.g. the
        wheel asymmetry the A→B calibration implies when the odometry's turn disagrees
        with the fix track. Rare, so done here on the covariance matrix (Joseph form)."""
        P = self.P
        s = np.asarray(self.s, dtype=float)
        k = P[:, i] / (P[i, i] + r_var)
        s = s + k * (z - s[i])
        ikh = np.eye(N)
        ikh[:, i] -= k
        self.s = s.tolist()
        self.P = ikh @ P @ ikh.T + r_var * np.outer(k, k)

    def update_linear(
        self, idx: tuple[int, ...], h: tuple[float, ...], z: float, r_var: float, gate: float
    ) -> bool:
        """Fuse z = Σ h[j]·s[idx[j]] (variance r_var), a linear measurement of a few states
        (the odometry's scales from a fit of the fix track); refused beyond ``gate``.
        Rare, so done here on the covariance matrix (Joseph form), the scales clamped to
        their bounds as in every update."""
        P = self.P
        row = np.zeros(N)
        for i, hj in zip(idx, h, strict=True):
            row[i] = hj
        s = np.asarray(self.s, dtype=float)
        ph = P @ row
        var = float(row @ ph) + r_var
        y = z - float(row @ s)
        if not (var > 0.0 and y * y <= gate * var):
            return False
        k = ph / var
        s = s + k * y
        s[IK] = min(max(s[IK], self.k_range[0]), self.k_range[1])
        s[IC] = min(max(s[IC], self.c_range[0]), self.c_range[1])
        s[IASYM] = min(max(s[IASYM], self.asym_range[0]), self.asym_range[1])
        s[IYAW] = wrap_angle(s[IYAW])
        ikh = np.eye(N) - np.outer(k, row)
        self.s = s.tolist()
        P = ikh @ P @ ikh.T + r_var * np.outer(k, k)
        self.P = 0.5 * (P + P.T)
        return True

    def update_yaw_consider(self, yaw: float, r_var: float, gate: float) -> bool:
        """Fuse a direct heading measurement (rad, variance r_var) with the position and
        the wander kept where they are (a Schmidt "consider" update, Joseph form): for a
        correction of tens of degrees, where the linearised correlation between heading
        and position would move the position by a straight-line guess of the drive
        under the wrong heading (skid_2_0, seed 7000: 0.8 m). The heading, the scales
        and the asymmetry take their share; refused beyond ``gate``."""
        P = self.P
        s = np.asarray(self.s, dtype=float)
        y = wrap_angle(yaw - s[IYAW])
        var = float(P[IYAW, IYAW]) + r_var
        if not (var > 0.0 and y * y <= gate * var):
            return False
        k = P[:, IYAW] / var
        k[[IX, IY, IBX, IBY]] = 0.0
        s = s + k * y
        s[IK] = min(max(s[IK], self.k_range[0]), self.k_range[1])
        s[IC] = min(max(s[IC], self.c_range[0]), self.c_range[1])
        s[IASYM] = min(max(s[IASYM], self.asym_range[0]), self.asym_range[1])
        s[IYAW] = wrap_angle(s[IYAW])
        ikh = np.eye(N)
        ikh[:, IYAW] -= k
        self.s = s.tolist()
        P = ikh @ P @ ikh.T + r_var * np.outer(k, k)
        self.P = 0.5 * (P + P.T)
        return True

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

    def add_yaw_variance(self, q: float) -> None:
        """Widen the heading by ``q`` (rad²), its correlations kept: process noise the
        odometry's own model does not have (a spin's slide, ``fusion.spin_turn``)."""
        P = self.P
        P[IYAW, IYAW] += q
        self.P = P

    def set_yaw(self, yaw: float, var_yaw: float) -> None:
        """Replace the heading (by hand, or a reset of a heading found wrong): its
        correlations are dropped. The wheel asymmetry keeps what it learnt: a heading
        found wrong is often one an asymmetry not yet learnt turned away (resetting it
        too changed nothing measurable on the simulator, and would relearn it after each
        reset)."""
        s = self.s
        s[IYAW] = wrap_angle(yaw)
        self.s = s
        P = self.P
        P[IYAW, :] = 0.0
        P[:, IYAW] = 0.0
        P[IYAW, IYAW] = var_yaw
        self.P = P


class PyAugmentedEkf(_Filter, PyCore):
    """The EKF on the pure-Python core."""

    __slots__ = ("_noise_set",)


if _ekf7 is not None:

    class CAugmentedEkf(_Filter, _ekf7.Core):  # type: ignore[misc]  # no stubs for the C core
        """The EKF on the compiled core."""

        __slots__ = ("_noise_set",)

    AugmentedEkf: type[PyAugmentedEkf] | type[CAugmentedEkf] = CAugmentedEkf
    IMPLEMENTATION = "c"
else:  # pragma: no cover - the build without a compiler
    AugmentedEkf = PyAugmentedEkf
    IMPLEMENTATION = "python"

"""Skid-steer (differential-drive) kinematics: the research document's arc motion.

The document moves the robot along an arc of radius R = v/ω in its local frame
(Δx_l = R sin Δθ, Δy_l = R (1 − cos Δθ)) and rotates that into the global frame. The same
displacement is a chord of length ℓ = v·dt·sinc(Δθ/2) at direction θ + Δθ/2; written
that way it is continuous through ω = 0 (sinc(0) = 1 is the document's straight-line
case), needs no division by a tiny ω, and costs one sin and one cos fewer.

Noise model (the default, ``process_noise = "wheel"``): each wheel's speed error is
white with a one-second-averaged standard deviation σ_i = floor + frac·|v_i| (m/s), plus
a white yaw-rate error of density q_ω (rad²/s) and one proportional to |ω| for skid.
Over a step of dt the mean speed error then has variance σ²·(1 s)/dt, and propagating
it through the motion's Jacobian G = ∂f/∂(v, ω) (∝ dt) gives a Q that grows linearly
with dt, as a random walk must — unlike the document's Q, whose heading term (σ/L2)² is
added per step whatever dt is.

This is the pose's kinematics written readably, for tools and as the tests' reference. The
filter's model (these kinematics with the learnt scales, the receiver's wander and the
measurement functions) is derived symbolically once, in ``tools/derive_ekf.py``, which
generates the code both filter cores run (``fusion._generated``, ``_ekf_generated.h``).
"""

from __future__ import annotations

import math

TAU = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Wrap to (−π, π]."""
    r = math.remainder(a, TAU)
    return math.pi if r == -math.pi else r


_HALF_PI = 0.5 * math.pi


def heading_to_yaw(deg: float) -> float:
    """Degrees clockwise from north → radians CCW from east, in (−π, π]."""
    return wrap_angle(_HALF_PI - math.radians(deg))


def yaw_to_heading(yaw: float) -> float:
    """Radians CCW from east → degrees clockwise from north, in [0, 360)."""
    h = (90.0 - math.degrees(yaw)) % 360.0
    return 0.0 if h >= 360.0 else h


def body_rates(v_left: float, v_right: float, wheel_base: float) -> tuple[float, float]:
    """(v, ω): forward speed m/s and yaw rate rad/s (CCW positive) from wheel speeds."""
    return 0.5 * (v_right + v_left), (v_right - v_left) / wheel_base


def bandpass_yaw_rate(w: float, low: float, high: float, gain: float) -> float:
    """The document's pseudo band-pass: |ω| below ``low`` or above ``high`` is scaled.

    Below ``low`` it holds the heading on a straight line against wheel-speed jitter; above
    ``high`` it damps the overshoot of fast spins (skid makes the wheels overstate ω).
    """
    a = abs(w)
    return w * gain if (a < low or a > high) else w


def sinc(u: float) -> float:
    """sin(u)/u, 1 at 0; accurate for tiny u (no cancellation in sin(u)/u)."""
    return math.sin(u) / u if u != 0.0 else 1.0


def dsinc(u: float) -> float:
    """d/du sinc(u); the closed form cancels badly near 0, so use the series there."""
    if abs(u) < 1e-2:
        u2 = u * u
        return u * (-1.0 / 3.0 + u2 * (1.0 / 30.0 - u2 / 840.0))
    return (u * math.cos(u) - math.sin(u)) / (u * u)


def predict_state(
    x: float, y: float, yaw: float, v: float, w: float, dt: float
) -> tuple[float, float, float]:
    """The state after moving at (v, ω) for dt seconds (exact arc)."""
    half = 0.5 * w * dt
    chord = v * dt * sinc(half)
    phi = yaw + half
    return x + chord * math.cos(phi), y + chord * math.sin(phi), wrap_angle(yaw + w * dt)


def state_jacobian(yaw: float, v: float, w: float, dt: float) -> list[list[float]]:
    """F = ∂f/∂(x, y, yaw): identity but for the yaw column."""
    half = 0.5 * w * dt
    chord = v * dt * sinc(half)
    phi = yaw + half
    return [
        [1.0, 0.0, -chord * math.sin(phi)],
        [0.0, 1.0, chord * math.cos(phi)],
        [0.0, 0.0, 1.0],
    ]


def input_jacobian(yaw: float, v: float, w: float, dt: float) -> list[list[float]]:
    """G = ∂f/∂(v, ω), 3×2."""
    half = 0.5 * w * dt
    s = sinc(half)
    chord = v * dt * s
    phi = yaw + half
    c, sn = math.cos(phi), math.sin(phi)
    dchord_dw = v * dt * dsinc(half) * 0.5 * dt
    return [
        [c * dt * s, c * dchord_dw - chord * sn * 0.5 * dt],
        [sn * dt * s, sn * dchord_dw + chord * c * 0.5 * dt],
        [0.0, dt],
    ]


def wheel_input_covariance(
    v_left: float,
    v_right: float,
    wheel_base: float,
    dt: float,
    sigma_floor: float,
    sigma_frac: float,
    yaw_rate_density: float,
    yaw_rate_frac: float = 0.0,
) -> tuple[float, float, float]:
    """Covariance (var_v, cov_vω, var_ω) of the mean (v, ω) over a step of dt.

    σ_i (m/s) is the wheel speed error averaged over one second; over dt the mean's
    variance is σ_i²·(1 s)/dt. v = (vR+vL)/2 and ω = (vR−vL)/L2 mix the two wheels.
    """
    sl = sigma_floor + sigma_frac * abs(v_left)
    sr = sigma_floor + sigma_frac * abs(v_right)
    ql = sl * sl / dt
    qr = sr * sr / dt
    inv_l2 = 1.0 / wheel_base
    var_v = 0.25 * (ql + qr)
    cov_vw = 0.5 * (qr - ql) * inv_l2
    # Skid: an error proportional to the yaw rate itself, 1-s averaged like the wheels'.
    wk = yaw_rate_frac * (v_right - v_left) * inv_l2
    var_w = (ql + qr) * inv_l2 * inv_l2 + (yaw_rate_density + wk * wk) / dt
    return var_v, cov_vw, var_w


def document_process_noise(sigma_odo: float, wheel_base: float, dt: float) -> list[float]:
    """The research document's Q diagonal (eq. 6): positions scale with dt, heading does not.

    Kept as an option (``process_noise = "document"``) for comparison with the lab's
    original tuning; at 50 Hz its heading variance grows by (σ/L2)² every step.
    """
    q = sigma_odo * dt
    h = sigma_odo / wheel_base
    return [q * q, q * q, h * h]

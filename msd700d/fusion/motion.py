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
"""

from __future__ import annotations

import math

TAU = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Wrap to (−π, π]."""
    r = math.remainder(a, TAU)
    return math.pi if r == -math.pi else r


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


# -- the augmented model (msd700d.fusion.augmented), written readably ----------------------
#
# State s = [x, y, yaw, k, c, bx, by]: k scales the odometry yaw rate (ω = k·ω_odo; a
# skid-steer's effective track is L2/k), c scales its speed (v = c·v_odo), (bx, by) is the
# GPS receiver's slowly wandering error, a first-order Gauss–Markov process with time
# constant τ: b ← e^(−dt/τ)·b.

N_AUG = 7


def predict_augmented(
    s: list[float], v_odo: float, w_odo: float, dt: float, tau_b: float
) -> list[float]:
    """The augmented state after one odometry step."""
    x, y, yaw, k, c, bx, by = s
    x, y, yaw = predict_state(x, y, yaw, c * v_odo, k * w_odo, dt)
    phi = math.exp(-dt / tau_b)
    return [x, y, yaw, k, c, phi * bx, phi * by]


def augmented_jacobians(
    s: list[float], v_odo: float, w_odo: float, dt: float, tau_b: float
) -> tuple[list[list[float]], list[list[float]]]:
    """(F, G): ∂f/∂s (7×7) and ∂f/∂(v_odo, ω_odo) (7×2) of :func:`predict_augmented`."""
    _x, _y, yaw, k, c, _bx, _by = s
    v, w = c * v_odo, k * w_odo
    f3 = state_jacobian(yaw, v, w, dt)
    g3 = input_jacobian(yaw, v, w, dt)  # ∂/∂(v, ω); chain rule to k, c and the odometry
    phi = math.exp(-dt / tau_b)
    f = [[1.0 if i == j else 0.0 for j in range(N_AUG)] for i in range(N_AUG)]
    for i in range(3):
        f[i][2] = f3[i][2]
        f[i][3] = g3[i][1] * w_odo
        f[i][4] = g3[i][0] * v_odo
    f[5][5] = f[6][6] = phi
    g = [[0.0, 0.0] for _ in range(N_AUG)]
    for i in range(3):
        g[i][0] = g3[i][0] * c
        g[i][1] = g3[i][1] * k
    return f, g


def gps_measurement(s: list[float], l1: float) -> tuple[list[float], list[list[float]]]:
    """(h, H): the antenna position with the receiver's wander, and its Jacobian."""
    x, y, yaw, _k, _c, bx, by = s
    cy, sy = math.cos(yaw), math.sin(yaw)
    h = [x + l1 * cy + bx, y + l1 * sy + by]
    hj = [
        [1.0, 0.0, -l1 * sy, 0.0, 0.0, 1.0, 0.0],
        [0.0, 1.0, l1 * cy, 0.0, 0.0, 0.0, 1.0],
    ]
    return h, hj


def course_measurement(
    s: list[float], l1: float, v_odo: float, w_odo: float
) -> tuple[float, list[float]]:
    """(h, H): the direction of the antenna's velocity (rad, CCW from east).

    The antenna L1 ahead of the axle moves at (c·v, k·ω·L1) in the body frame, so its
    course is yaw + atan2(k·ω·L1, c·v) — yaw itself when driving straight, yaw + π in
    reverse.
    """
    _x, _y, yaw, k, c, _bx, _by = s
    a = k * w_odo * l1
    b = c * v_odo
    d = a * a + b * b
    h = wrap_angle(yaw + math.atan2(a, b))
    dk = (w_odo * l1 * b) / d if d > 0 else 0.0
    dc = (-a * v_odo) / d if d > 0 else 0.0
    return h, [0.0, 0.0, 1.0, dk, dc, 0.0, 0.0]


def speed_measurement(
    s: list[float], l1: float, v_odo: float, w_odo: float
) -> tuple[float, list[float]]:
    """(h, H): the antenna's speed over ground (m/s), |(c·v, k·ω·L1)|.

    GPS measures it from the carrier's Doppler shift, free of the slowly wandering
    position error, so it observes the odometry's speed scale c directly.
    """
    _x, _y, _yaw, k, c, _bx, _by = s
    a = k * w_odo * l1
    b = c * v_odo
    h = math.hypot(a, b)
    dk = (a * w_odo * l1) / h if h > 0 else 0.0
    dc = (b * v_odo) / h if h > 0 else 0.0
    return h, [0.0, 0.0, 0.0, dk, dc, 0.0, 0.0]

#!/usr/bin/env python3
"""The estimator's filter model, written once, and the code both filter cores run.

    python tools/derive_ekf.py [--out DIR]

Derives symbolically (sympy) the prediction f of the augmented state, its Jacobians
F = ∂f/∂s and G = ∂f/∂(v_odo, ω_odo), the covariance prediction P ← F P Fᵀ + G Σ Gᵀ + Q
(Σ the odometry's input covariance from the wheel noise model, Q the random walks of the
scales and the wander's Gauss–Markov driving noise), and the measurement functions h with
their Jacobians H (the GPS antenna position with its lever arm and the receiver's wander,
the course and the speed over ground, a direct heading). Common subexpressions are
eliminated and the result is printed twice:

- ``msd700d/fusion/_ekf_generated.h``, included by the compiled core ``_ekf7.c``;
- ``msd700d/fusion/_generated.py``, used by the pure-Python core (and the tests).

Both files are committed; ``tests/test_derivation.py`` regenerates them into a temporary
directory and fails on any difference, so an edit here must be followed by running this
script (and rebuilding the extension: ``pip install -e .``). Both printers emit the same
expression trees in the same operand order, so the two cores compute the same floating
point operations.

Special cases are functions with hand-written bodies (in the templates below), never
divisions in the generated code: ``sinc(u) = sin(u)/u`` is 1 at u = 0 (the arc's chord
through ω = 0, the straight line) and its derivative uses a series near 0; ``atan2`` and
``hypot`` differentiate into ``inv_pos(d)``, 1/d for d > 0 and 0 otherwise, so at zero
speed the course and speed rows carry no information instead of a NaN.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import sympy as sp
from sympy.printing.c import C99CodePrinter
from sympy.printing.pycode import PythonCodePrinter

ROOT = Path(__file__).resolve().parents[1]
C_NAME = "_ekf_generated.h"
PY_NAME = "_generated.py"

# -- the state ------------------------------------------------------------------------------

STATES = ("x", "y", "yaw", "k", "c", "bx", "by", "asym")
N = len(STATES)
INDEX = {name: i for i, name in enumerate(STATES)}


# -- functions with hand-written bodies -----------------------------------------------------


class Sinc(sp.Function):
    """sin(u)/u, 1 at 0: the chord of an arc per unit of arc length."""

    nargs = 1

    def fdiff(self, argindex=1):
        return DSinc(self.args[0])


class DSinc(sp.Function):
    """d/du sinc(u) (a series near 0, where the closed form cancels)."""

    nargs = 1


class InvPos(sp.Function):
    """1/u for u > 0, else 0."""

    nargs = 1


class Atan2(sp.Function):
    """atan2(y, x), differentiated without a division by zero at the origin."""

    nargs = 2

    def fdiff(self, argindex=1):
        y, x = self.args
        inv = InvPos(x * x + y * y)
        return x * inv if argindex == 1 else -y * inv


class Hypot(sp.Function):
    """hypot(a, b) = |(a, b)|, differentiated without a division by zero at 0."""

    nargs = 2

    def fdiff(self, argindex=1):
        return self.args[argindex - 1] * InvPos(Hypot(*self.args))


# -- the model ------------------------------------------------------------------------------


def sym(names: str) -> tuple[sp.Symbol, ...]:
    return sp.symbols(names, real=True)


S = sp.Matrix(sym(" ".join(STATES)))
x, y, yaw, k, c, bx, by, asym = S
v_odo, w_odo, dt, tau_b, l1, l2 = sym("v_odo w_odo dt tau_b l1 l2")
# The body rates as symbols of their own, for the chain rule (transition_jacobians), and
# the yaw rate the yaw-rate scale's Jacobian is taken at.
v_b, w_b, w_reg = sym("v_b w_b w_reg")


def body_rates() -> tuple[sp.Expr, sp.Expr]:
    """(v, ω): the true speed and yaw rate from the odometry's (v_odo, ω_odo).

    c scales the speed (tyre wear, pressure); k the yaw rate: a skid-steer turns less than
    its wheels say (its effective track is L2/k).

    asym is the left/right wheel difference: the right wheel reads (1 + asym/2) and the
    left (1 − asym/2) times its true speed (a softer or worn tyre, a track under other
    tension). Then vR − vL = (vR_odo − vL_odo) − asym·v_odo to first order, i.e. the
    odometry's yaw rate carries an error asym·v_odo/L2 proportional to the speed: on a
    straight at 0.7 m/s a 2 % asymmetry reads as a 2.5 °/s turn. A yaw-rate error
    proportional to speed is what a scale difference does and what the fixes, chords and
    course see as a heading drift that grows with distance, not time; it is a state, learnt
    with a small random walk. Its effect on the speed, −asym·ω_odo·L2/4, is second order
    (≤ 0.3 % of the wheel speed at the 6 % bound and a 1 rad/s turn, inside the wheels'
    noise and c's uncertainty) and left out. A constant yaw-rate offset (a turn reported at
    standstill) is a broken sensor, not this: it is counted, not learnt (fusion.odometry_check)."""
    return c * v_odo, k * (w_odo - asym * v_odo / l2)


def transition_in_rates() -> sp.Matrix:
    """f(s; v, ω): the research document's arc motion as a chord, at body rates (v, ω).

    Moving at (v, ω) for dt along an arc, the robot advances by the chord
    v·dt·sinc(ω·dt/2) at the direction yaw + ω·dt/2; the scales stay (their random walk is
    in Q) and the receiver's wander decays with its time constant."""
    half = w_b * dt / 2
    chord = v_b * dt * Sinc(half)
    phi = yaw + half
    decay = sp.exp(-dt / tau_b)
    return sp.Matrix(
        [
            x + chord * sp.cos(phi),
            y + chord * sp.sin(phi),
            yaw + w_b * dt,
            k,
            c,
            decay * bx,
            decay * by,
            asym,
        ]
    )


def _at_rates(e: sp.Matrix) -> sp.Matrix:
    v, w = body_rates()
    return e.subs({v_b: v, w_b: w}, simultaneous=True)


def transition() -> sp.Matrix:
    """f(s, v_odo, ω_odo): :func:`transition_in_rates` at the odometry's body rates."""
    return _at_rates(transition_in_rates())


def transition_jacobians() -> tuple[sp.Matrix, sp.Matrix]:
    """(F = ∂f/∂s, G = ∂f/∂(v_odo, ω_odo)) by the chain rule through the body rates, with
    the yaw-rate scale's derivative ∂ω/∂k taken as ``w_reg``: the caller's estimate of
    the noise-free turn k scales, ω_odo − asym·v_odo/L2 (the exact derivative) without
    the wheel noise.

    Taken at the sample, ∂ω/∂k carries the wheel noise that also turns the predicted
    heading. Driving straight, the heading's correlation with k grows by that noise, a
    course or a fix corrects the heading, and the correction moves k by
    −P_kk·(∫noise·dt)²/S: always towards 0 (errors in variables; k drifted 1.0 → 0.86
    on the straights of the simulator's rtk preset, fusion.scale_regressor). With
    ``w_reg`` 0 where the turn cannot be told from the noise, k is learnt in real turns
    only, without that bias."""
    f = transition_in_rates()
    v, w = body_rates()
    rates = sp.Matrix([v, w])
    k_held = sp.Symbol("k_held", real=True)  # k where only its value counts
    regressed = sp.Matrix([v, k * w_reg - k_held * asym * v_odo / l2])
    d_rates = f.jacobian([v_b, w_b])
    F = (f.jacobian(S) + d_rates * regressed.jacobian(S)).subs(k_held, k)
    G = d_rates * rates.jacobian([v_odo, w_odo])
    return _at_rates(F), _at_rates(G)


def wheel_input_covariance() -> tuple[list[sp.Symbol], list[sp.Expr]]:
    """Σ = Cov(v_odo, ω_odo) over a step of dt from the per-wheel noise model.

    Each wheel's speed error is white with a one-second-averaged sigma floor + frac·|v|,
    so the step's mean has variance sigma²·(1 s)/dt; v = (vR+vL)/2 and ω = (vR−vL)/L2 mix
    the two wheels; the yaw rate has its own white error (density) and one proportional to
    itself (skid)."""
    v_left, v_right, floor, frac, density, yaw_frac = args = list(
        sym("v_left v_right sigma_floor sigma_frac yaw_rate_density yaw_rate_frac")
    )
    sl = floor + frac * sp.Abs(v_left)
    sr = floor + frac * sp.Abs(v_right)
    ql = sl * sl / dt
    qr = sr * sr / dt
    wk = yaw_frac * (v_right - v_left) / l2
    var_v = (ql + qr) / 4
    cov_vw = (qr - ql) / (2 * l2)
    var_w = (ql + qr) / (l2 * l2) + (density + wk * wk) / dt
    return [*args[:2], dt, l2, *args[2:]], [var_v, cov_vw, var_w]


def document_noise() -> tuple[list[sp.Symbol], list[sp.Expr]]:
    """The research document's Q diagonal on (x, y, yaw): positions scale with dt, heading
    does not (kept as ``process_noise = "document"`` for comparison)."""
    sigma = sp.Symbol("sigma", real=True)
    q = sigma * dt
    h = sigma / l2
    return [sigma, l2, dt], [q * q, q * q, h * h]


def gps_position() -> sp.Matrix:
    """The antenna, L1 ahead of the axle centre, plus the receiver's wander."""
    return sp.Matrix([x + l1 * sp.cos(yaw) + bx, y + l1 * sp.sin(yaw) + by])


def antenna_velocity() -> tuple[sp.Expr, sp.Expr]:
    """The antenna's velocity in the body frame: (v, ω·L1)."""
    v, w = body_rates()
    return v, w * l1


def course() -> sp.Expr:
    """Direction of the antenna's velocity: yaw itself driving straight, yaw + π in
    reverse, yaw + atan2(ω·L1, v) turning (unwrapped: the core wraps it)."""
    forward, lateral = antenna_velocity()
    return yaw + Atan2(lateral, forward)


def speed() -> sp.Expr:
    """The antenna's speed over ground (the receiver's Doppler: free of the wander)."""
    forward, lateral = antenna_velocity()
    return Hypot(lateral, forward)


# -- code: assignments ----------------------------------------------------------------------


class Block:
    """Named outputs computed from named inputs, as a list of assignments."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.temps: list[tuple[sp.Symbol, sp.Expr]] = []
        self.outputs: list[sp.Expr] = []

    def cse(self, exprs: list[sp.Expr]) -> list[sp.Expr]:
        temps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols(self.prefix))
        self.temps += temps
        return reduced


def _sparse(m: sp.Matrix, name: str) -> tuple[sp.Matrix, list[tuple[sp.Symbol, sp.Expr]]]:
    """m with each non-constant entry replaced by a symbol ``name{i}_{j}``."""
    out = sp.zeros(*m.shape)
    defs = []
    for i in range(m.rows):
        for j in range(m.cols):
            e = m[i, j]
            if e.is_number:
                out[i, j] = e
            else:
                s = sp.Symbol(f"{name}{i}_{j}", real=True)
                out[i, j] = s
                defs.append((s, e))
    return out, defs


def covariance_symbols() -> sp.Matrix:
    """The symmetric covariance as symbols ``p{i}_{j}`` (i ≤ j)."""
    return sp.Matrix(N, N, lambda i, j: sp.Symbol(f"p{min(i, j)}_{max(i, j)}", real=True))


def predict_code() -> tuple[list, list[sp.Symbol], list[sp.Expr], list[sp.Expr]]:
    """The prediction as (assignments, inputs, state outputs, covariance outputs).

    In three stages, so that F's and G's sparsity does the work the hand-written cores
    did: the model (f, F, G, Q entries) from the inputs; A = F P; P' = A Fᵀ + G Σ Gᵀ + Q.
    """
    f = transition()
    F_full, G_full = transition_jacobians()
    F, f_defs = _sparse(F_full, "f")
    G, g_defs = _sparse(G_full, "g")
    sv, svw, sw = sym("sv svw sw")
    q_x, q_y, q_yaw, k_density, c_density, bias_var, asym_density = sym(
        "q_x q_y q_yaw k_density c_density bias_var asym_density"
    )
    q_syms = [sp.Symbol(f"q{i}", real=True) for i in range(N)]

    model = Block("m")
    defs = f_defs + g_defs
    reduced = model.cse(list(f) + [e for _s, e in defs])
    s_out = reduced[:N]
    assigns: list[tuple[sp.Symbol, sp.Expr]] = list(model.temps)
    assigns += [(s, r) for (s, _e), r in zip(defs, reduced[N:], strict=True)]
    # The wander's driving noise keeps its stationary variance: bias_var·(1 − decay²), the
    # decay being F's own entry (one exp a step).
    decay = F[INDEX["bx"], INDEX["bx"]]
    q_bias = bias_var * (1 - decay * decay)
    q_diag = [q_x, q_y, q_yaw, k_density * dt, c_density * dt, q_bias, q_bias, asym_density * dt]
    noise = Block("n")
    q_reduced = noise.cse(q_diag)
    assigns += noise.temps
    assigns += list(zip(q_syms, q_reduced, strict=True))

    P = covariance_symbols()
    FP = F * P
    A = sp.zeros(N, N)
    for i in range(N):
        for j in range(N):
            e = sp.expand(FP[i, j])
            if isinstance(e, sp.Add):
                s = sp.Symbol(f"fp{i}_{j}", real=True)
                assigns.append((s, e))
                A[i, j] = s
            else:
                A[i, j] = e
    sigma = sp.Matrix([[sv, svw], [svw, sw]])
    new_p = A * F.T + G * sigma * G.T + sp.diag(*q_syms)
    upper = [sp.expand(new_p[i, j]) for i in range(N) for j in range(i, N)]
    cov = Block("u")
    p_out = cov.cse(upper)
    assigns += cov.temps
    inputs = [v_odo, w_odo, w_reg, dt, tau_b, l2, sv, svw, sw, q_x, q_y, q_yaw]
    inputs += [k_density, c_density, bias_var, asym_density]
    return assigns, inputs, s_out, p_out


def measurement_code(h: list[sp.Expr]) -> tuple[list, list[sp.Expr], list[sp.Expr]]:
    """(assignments, h outputs, H outputs row-major) of a measurement function."""
    hm = sp.Matrix(h)
    exprs = list(hm) + list(hm.jacobian(S))
    b = Block("m")
    reduced = b.cse(exprs)
    return b.temps, reduced[: len(h)], reduced[len(h) :]


def plain_code(exprs: list[sp.Expr]) -> tuple[list, list[sp.Expr]]:
    b = Block("m")
    reduced = b.cse(exprs)
    return b.temps, reduced


# -- printers -------------------------------------------------------------------------------

HELPERS = {
    "Sinc": "sinc",
    "DSinc": "dsinc",
    "InvPos": "inv_pos",
    "Atan2": "atan2",
    "Hypot": "hypot",
}


class _Common:
    """What both printers do alike: powers as products, rationals as float literals, and
    every sum and product in the expression tree's own order (so both languages round
    the same way)."""

    def _print_Pow(self, expr):  # type: ignore[no-untyped-def]
        base, e = expr.args
        if e.is_Integer and 1 < int(e) <= 4:
            b = self.parenthesize(base, sp.printing.precedence.PRECEDENCE["Mul"])
            return "(" + "*".join([b] * int(e)) + ")"
        if e.is_Integer and -4 <= int(e) <= -1:
            b = self.parenthesize(base, sp.printing.precedence.PRECEDENCE["Mul"])
            return f"1.0/({'*'.join([b] * -int(e))})"
        raise ValueError(f"unexpected power in generated code: {expr}")

    def _print_Rational(self, expr):  # type: ignore[no-untyped-def]
        return repr(float(expr.p) / float(expr.q))

    def _print_Half(self, expr):  # type: ignore[no-untyped-def]
        return "0.5"

    def _print_Integer(self, expr):  # type: ignore[no-untyped-def]
        return f"{int(expr)}.0"

    _print_Zero = _print_One = _print_NegativeOne = _print_Integer


class CPrinter(_Common, C99CodePrinter):
    def __init__(self) -> None:
        super().__init__(
            {
                "order": "none",
                "user_functions": {
                    k: f"ekf_{v}" if v in ("sinc", "dsinc", "inv_pos") else v
                    for k, v in HELPERS.items()
                },
            }
        )

    def _print_Abs(self, expr):  # type: ignore[no-untyped-def]
        return f"fabs({self._print(expr.args[0])})"


class PyPrinter(_Common, PythonCodePrinter):
    def __init__(self) -> None:
        super().__init__(
            {
                "order": "none",
                "fully_qualified_modules": False,
                "user_functions": {
                    k: f"_{v}" if v in ("sinc", "dsinc", "inv_pos") else v
                    for k, v in HELPERS.items()
                },
            }
        )

    def _print_Abs(self, expr):  # type: ignore[no-untyped-def]
        return f"abs({self._print(expr.args[0])})"

    def _print_Function(self, expr):  # type: ignore[no-untyped-def]
        name = self._settings["user_functions"].get(type(expr).__name__)
        if name is None:
            return super()._print_Function(expr)
        return f"{name}({', '.join(self._print(a) for a in expr.args)})"


CP = CPrinter()
PP = PyPrinter()


def _used(exprs: list[sp.Expr], assigns: list) -> set[sp.Symbol]:
    free: set[sp.Symbol] = set()
    for e in exprs:
        free |= e.free_symbols
    for _s, e in assigns:
        free |= e.free_symbols
    return free


def _c_state(used: set[sp.Symbol]) -> list[str]:
    return [f"    const double {n} = s[{i}];" for i, n in enumerate(STATES) if S[i] in used]


def _c_assigns(assigns: list) -> list[str]:
    return [f"    const double {s} = {CP.doprint(e)};" for s, e in assigns]


def _py_state(used: set[sp.Symbol]) -> str:
    names = [n if S[i] in used else "_" for i, n in enumerate(STATES)]
    return f"    {', '.join(names)} = s"


def _py_assigns(assigns: list) -> list[str]:
    return [f"    {s} = {PP.doprint(e)}" for s, e in assigns]


# -- the C header ---------------------------------------------------------------------------

C_HEAD = """\
/* GENERATED by tools/derive_ekf.py from the filter's symbolic model: do not edit.
 * Regenerate with `python tools/derive_ekf.py` (tests/test_derivation.py fails while this
 * file differs from what the script writes), then rebuild the extension.
 *
 * State s = [{states}], covariance p ({n}×{n}, row-major).
 */
#ifndef MSD700D_EKF_GENERATED_H
#define MSD700D_EKF_GENERATED_H

#include <math.h>

#define EKF_N {n}
enum {{ {enum} }};

/* sin(u)/u, 1 at 0: the straight line is the arc with ω = 0, no division by ω. */
static inline double ekf_sinc(double u)
{{
    return u != 0.0 ? sin(u) / u : 1.0;
}}

/* d/du sinc(u); the closed form cancels badly near 0, so the series is used there. */
static inline double ekf_dsinc(double u)
{{
    if (-1e-2 < u && u < 1e-2) {{
        double u2 = u * u;
        return u * (-1.0 / 3.0 + u2 * (1.0 / 30.0 - u2 / 840.0));
    }}
    return (u * cos(u) - sin(u)) / (u * u);
}}

/* 1/u for u > 0, else 0: a derivative that does not exist at zero motion counts as 0. */
static inline double ekf_inv_pos(double u)
{{
    return u > 0.0 ? 1.0 / u : 0.0;
}}
"""


def c_function(name: str, doc: str, params: list[str], body: list[str]) -> str:
    sig = f"static inline void {name}({', '.join(params)})"
    return f"\n/* {doc} */\n{sig}\n{{\n" + "\n".join(body) + "\n}\n"


def c_measurement(name: str, doc: str, extra: list[sp.Symbol], h: list[sp.Expr]) -> str:
    assigns, hs, Hs = measurement_code(h)
    used = _used(hs + Hs, assigns)
    body = _c_state(used) + _c_assigns(assigns)
    body += [f"    h[{i}] = {CP.doprint(e)};" for i, e in enumerate(hs)]
    body += [f"    H[{i}] = {CP.doprint(e)};" for i, e in enumerate(Hs)]
    params = ["const double *s", *[f"double {p}" for p in extra], "double *h", "double *H"]
    return c_function(name, doc, params, body)


def c_plain(name: str, doc: str, params: list[sp.Symbol], exprs: list[sp.Expr]) -> str:
    assigns, out = plain_code(exprs)
    body = _c_assigns(assigns) + [f"    out[{i}] = {CP.doprint(e)};" for i, e in enumerate(out)]
    return c_function(name, doc, [*[f"double {p}" for p in params], "double *out"], body)


def generate_c() -> str:
    parts = [
        C_HEAD.format(
            states=", ".join(STATES),
            n=N,
            enum=", ".join(f"I{n.upper()}" for n in STATES),
        )
    ]
    assigns, inputs, s_out, p_out = predict_code()
    used = _used(s_out + p_out, assigns)
    body = _c_state(used)
    body += [
        f"    const double p{i}_{j} = p[{i * N + j}];"
        for i in range(N)
        for j in range(i, N)
        if sp.Symbol(f"p{i}_{j}", real=True) in used
    ]
    body += _c_assigns(assigns)
    body += [f"    s_out[{i}] = {CP.doprint(e)};" for i, e in enumerate(s_out)]
    pos = 0
    for i in range(N):
        for j in range(i, N):
            e = CP.doprint(p_out[pos])
            pos += 1
            if i == j:
                body.append(f"    p_out[{i * N + j}] = {e};")
            else:
                body.append(f"    p_out[{i * N + j}] = p_out[{j * N + i}] = {e};")
    params = (
        ["const double *s", "const double *p"]
        + [f"double {p}" for p in inputs]
        + ["double *s_out", "double *p_out"]
    )
    parts.append(
        c_function(
            "ekf_predict",
            "One odometry step: s_out = f(s), p_out = F p Fᵀ + G Σ Gᵀ + Q, Σ = [[sv, svw], "
            "[svw, sw]], Q's\n * diagonal q_x, q_y, q_yaw (the document's noise), the "
            "scales' random walks and the wander's\n * driving noise. s and p are read "
            "before anything is written: s_out and p_out may be them. */",
            params,
            body,
        ).replace("*/ */", "*/")
    )
    wargs, wexprs = wheel_input_covariance()
    parts.append(
        c_plain(
            "ekf_wheel_input_covariance",
            "out = (var_v, cov_vw, var_w) of the odometry over a step of dt.",
            wargs,
            wexprs,
        )
    )
    # var_w alone, as _generated.wheel_yaw_rate_var: the estimator's scale regressor
    # needs it for every odometry sample, before the predict.
    parts.append(
        c_plain(
            "ekf_wheel_yaw_rate_var",
            "out[0] = var_w of the odometry over a step of dt (wheel_input_covariance's third).",
            wargs,
            [wexprs[2]],
        )
    )
    dargs, dexprs = document_noise()
    parts.append(
        c_plain(
            "ekf_document_noise", "out = the document's Q diagonal on (x, y, yaw).", dargs, dexprs
        )
    )
    parts.append(
        c_measurement(
            "ekf_gps_position",
            "h (2) = the antenna position with the wander, H (2×N row-major).",
            [l1],
            list(gps_position()),
        )
    )
    parts.append(
        c_measurement(
            "ekf_course",
            "h = the antenna's course over ground (unwrapped), H its row.",
            [l1, l2, v_odo, w_odo],
            [course()],
        )
    )
    parts.append(
        c_measurement(
            "ekf_speed",
            "h = the antenna's speed over ground, H its row.",
            [l1, l2, v_odo, w_odo],
            [speed()],
        )
    )
    parts.append(c_measurement("ekf_heading", "h = the heading (unwrapped), H its row.", [], [yaw]))
    parts.append("\n#endif\n")
    return "".join(parts)


# -- the Python module ----------------------------------------------------------------------

PY_HEAD = '''\
"""GENERATED by tools/derive_ekf.py from the filter's symbolic model: do not edit.

Regenerate with ``python tools/derive_ekf.py`` (tests/test_derivation.py fails while this
file differs from what the script writes). The compiled core runs the same expressions
from ``_ekf_generated.h``.

State s = [{states}]; covariance p ({n}×{n}, a flat row-major list).
"""

# ruff: noqa: E501, E741, RUF005
from math import atan2, cos, exp, hypot, sin

N = {n}
STATES = {state_tuple}
{index}


def _sinc(u: float) -> float:
    """sin(u)/u, 1 at 0: the straight line is the arc with ω = 0, no division by ω."""
    return sin(u) / u if u != 0.0 else 1.0


def _dsinc(u: float) -> float:
    """d/du sinc(u); the closed form cancels badly near 0, so the series is used there."""
    if -1e-2 < u < 1e-2:
        u2 = u * u
        return u * (-1.0 / 3.0 + u2 * (1.0 / 30.0 - u2 / 840.0))
    return (u * cos(u) - sin(u)) / (u * u)


def _inv_pos(u: float) -> float:
    """1/u for u > 0, else 0: a derivative that does not exist at zero motion counts as 0."""
    return 1.0 / u if u > 0.0 else 0.0
'''


def py_function(name: str, params: list[str], ret: str, doc: str, body: list[str]) -> str:
    return (
        f'\n\ndef {name}({", ".join(params)}) -> {ret}:\n    """{doc}"""\n' + "\n".join(body) + "\n"
    )


def _py_list(exprs: list[sp.Expr]) -> str:
    return "[" + ", ".join(PP.doprint(e) for e in exprs) + "]"


def _py_rows(exprs: list[sp.Expr], cols: int) -> str:
    rows = [exprs[i : i + cols] for i in range(0, len(exprs), cols)]
    return "[" + ", ".join(_py_list(r) for r in rows) + "]"


def py_measurement(name: str, doc: str, extra: list[sp.Symbol], h: list[sp.Expr]) -> str:
    assigns, hs, Hs = measurement_code(h)
    used = _used(hs + Hs, assigns)
    body = [_py_state(used), *_py_assigns(assigns)]
    if len(hs) == 1:
        body.append(f"    return {PP.doprint(hs[0])}, {_py_list(Hs)}")
        ret = "tuple[float, list[float]]"
    else:
        body.append(f"    return {_py_list(hs)}, {_py_rows(Hs, N)}")
        ret = "tuple[list[float], list[list[float]]]"
    params = ["s: list[float]", *[f"{p}: float" for p in extra]]
    return py_function(name, params, ret, doc, body)


def py_plain(name: str, doc: str, params: list[sp.Symbol], exprs: list[sp.Expr]) -> str:
    assigns, out = plain_code(exprs)
    body = [*_py_assigns(assigns), f"    return ({', '.join(PP.doprint(e) for e in out)})"]
    ret = f"tuple[{', '.join(['float'] * len(out))}]"
    return py_function(name, [f"{p}: float" for p in params], ret, doc, body)


def py_scalar(name: str, doc: str, params: list[sp.Symbol], expr: sp.Expr) -> str:
    """One expression as a function returning a float (no tuple built per call)."""
    assigns, out = plain_code([expr])
    body = [*_py_assigns(assigns), f"    return {PP.doprint(out[0])}"]
    return py_function(name, [f"{p}: float" for p in params], "float", doc, body)


def generate_py() -> str:
    parts = [
        PY_HEAD.format(
            states=", ".join(STATES),
            n=N,
            state_tuple=repr(STATES),
            index=f"{', '.join(f'I{n.upper()}' for n in STATES)} = range(N)",
        )
    ]
    assigns, inputs, s_out, p_out = predict_code()
    used = _used(s_out + p_out, assigns)
    names = [
        f"p{i}_{j}" if j >= i and sp.Symbol(f"p{i}_{j}", real=True) in used else "_"
        for i in range(N)
        for j in range(N)
    ]
    body = [_py_state(used), f"    ({', '.join(names)},) = p", *_py_assigns(assigns)]
    flat = []
    pos = {}
    k_ = 0
    for i in range(N):
        for j in range(i, N):
            pos[(i, j)] = k_
            k_ += 1
    for i in range(N):
        for j in range(N):
            flat.append(p_out[pos[(min(i, j), max(i, j))]])
    body.append(f"    return {_py_list(s_out)}, {_py_list(flat)}")
    params = ["s: list[float]", "p: list[float]", *[f"{p}: float" for p in inputs]]
    parts.append(
        py_function(
            "predict",
            params,
            "tuple[list[float], list[float]]",
            "One odometry step: (f(s), F p Fᵀ + G Σ Gᵀ + Q) with Σ = [[sv, svw], [svw, sw]], "
            "Q's\n    diagonal q_x, q_y, q_yaw (the document's noise), the scales' random "
            "walks and the wander's\n    driving noise. The yaw is not wrapped.",
            body,
        )
    )
    f = transition()
    F_full, G_full = transition_jacobians()
    texprs = list(f) + list(F_full) + list(G_full)
    tassigns, tout = plain_code(texprs)
    tused = _used(tout, tassigns)
    tbody = [_py_state(tused), "    if w_reg is None:", "        w_reg = w_odo - asym * v_odo / l2"]
    tbody += _py_assigns(tassigns)
    tbody.append(
        f"    return {_py_list(tout[:N])}, {_py_rows(tout[N : N + N * N], N)}, "
        f"{_py_rows(tout[N + N * N :], 2)}"
    )
    parts.append(
        py_function(
            "transition",
            [
                "s: list[float]",
                *[f"{p}: float" for p in (v_odo, w_odo, dt, tau_b, l2)],
                "w_reg: float | None = None",
            ],
            "tuple[list[float], list[list[float]], list[list[float]]]",
            "(f(s), F = ∂f/∂s, G = ∂f/∂(v_odo, ω_odo)), unwrapped: the model the tests read;\n"
            "    k's Jacobian at ``w_reg`` (None: the exact ω_odo − asym·v_odo/L2).",
            tbody,
        )
    )
    rassigns, rout = plain_code(list(body_rates()))
    rbody = [*_py_assigns(rassigns), f"    return {PP.doprint(rout[0])}, {PP.doprint(rout[1])}"]
    parts.append(
        py_function(
            "body_rates",
            [f"{p}: float" for p in (k, c, asym, v_odo, w_odo, l2)],
            "tuple[float, float]",
            "(v, ω): the true speed and yaw rate the scales make of the odometry's.",
            rbody,
        )
    )
    wargs, wexprs = wheel_input_covariance()
    parts.append(
        py_plain(
            "wheel_input_covariance",
            "(var_v, cov_vw, var_w) of the odometry over a step of dt.",
            wargs,
            wexprs,
        )
    )
    # The estimator needs var_w alone for every odometry sample (the scale regressor's
    # shrinkage), also when the compiled core does the predict: the same expression.
    parts.append(
        py_scalar(
            "wheel_yaw_rate_var",
            "var_w of the odometry over a step of dt (wheel_input_covariance's third).",
            wargs,
            wexprs[2],
        )
    )
    dargs, dexprs = document_noise()
    parts.append(
        py_plain("document_noise", "The document's Q diagonal on (x, y, yaw).", dargs, dexprs)
    )
    parts.append(
        py_measurement(
            "gps_position",
            "(h, H): the antenna position with the wander, and its Jacobian.",
            [l1],
            list(gps_position()),
        )
    )
    parts.append(
        py_measurement(
            "course",
            "(h, H row): the antenna's course over ground (unwrapped).",
            [l1, l2, v_odo, w_odo],
            [course()],
        )
    )
    parts.append(
        py_measurement(
            "speed",
            "(h, H row): the antenna's speed over ground.",
            [l1, l2, v_odo, w_odo],
            [speed()],
        )
    )
    parts.append(
        py_measurement("heading", "(h, H row): the heading itself (unwrapped).", [], [yaw])
    )
    return "".join(parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--out",
        type=Path,
        default=ROOT / "msd700d" / "fusion",
        help="directory for the two files (default: the package)",
    )
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / C_NAME).write_text(generate_c(), encoding="utf-8")
    (args.out / PY_NAME).write_text(generate_py(), encoding="utf-8")
    print(f"wrote {args.out / C_NAME} and {args.out / PY_NAME}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

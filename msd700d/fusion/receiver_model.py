"""The receiver's error model, learnt from its own fixes: white part, wander, time constant.

The filter models a fix's error per axis as white noise plus a first-order Gauss–Markov
wander (``fusion.augmented``: states bx, by). Its split of the fix variance σ² (from GST,
HDOP × UERE or the config) into white ``qw·σ²`` and wander ``qb·σ²`` and the wander's
time constant τ come from the config (``gps.bias_fraction``, ``gps.bias_tau_s``) and were
chosen on one receiver; a receiver with more white noise, or a slower wander, is then
fused below what its fixes allow. This module estimates (qw, qb, τ) online.

What it looks at is the fixes against the filter's own dead reckoning: between two fixes
the filter moves the antenna by what the odometry says; summing those moves (and not the
corrections the fixes make) gives a track ``D`` whose error grows only with the odometry's
(a fraction of the distance driven), so ``r = z − D`` is the receiver's error plus a slow
offset. For every hypothesis (qw, qb, τ) on a log-spaced grid a two-state Kalman filter
per axis — the wander and a random-walk offset whose noise grows with the distance driven
(``drift_frac``) — scores how likely the residual sequence is; the log-likelihoods are
summed with exponential forgetting over ``window_s``. The estimate is the posterior
mean (in log space) with a Gaussian prior around the configured values, so a short run
keeps the configured model; it is not applied before ``min_time_s`` of fixes. This is
maximum-likelihood estimation of the error model's parameters (the "innovation-based"
adaptive filters' idea, done on a residual that the filter's own corrections do not
colour, so the learnt model does not feed back into what it learns from); the grid
bounds the parameters physically and says when an estimate sits at a bound.

A dead reckoning that is itself wrong (a heading calibrated tens of degrees off) would
pass for a huge slow wander; :class:`_DeadReckoningCheck` watches the same residuals for
an error that turns with the robot and, while it sees one, keeps the configured model.

Pure and cheap: numpy over 729 hypotheses, at most once a second of fixes (~0.3 ms on
the development machine; the estimate itself every 5 s).
"""

from __future__ import annotations

import math
from array import array
from typing import Any

import numpy as np

# Grid steps (ratio between neighbours) and extents around the configured values, in
# grid steps below and above: white and wander amplitude (as a share of the fix sigma,
# which is what GST/HDOP scale) from ~1/6 to ~3× the configured, τ from 4.6 to 200 s
# at the default 30 s — a consumer receiver's range (issue: white 0.3–2.5 m, wander
# 0.5–3 m, τ 10–150 s at σ ≈ 2 m).
_AMP_STEP = 1.45
_AMP_RANGE = (-5, 3)
_TAU_STEP = 1.6
_TAU_RANGE = (-4, 4)
_FLOOR = 1e-6
# The dead reckoning's own errors, watched by a separate filter on the same residuals: a
# speed-scale and a heading error (start sigma 10 % and 30°, slow random walks). Beyond
# _DR_*_MAX the dead reckoning is broken (a heading calibrated wrong, a wrong wheel
# radius) and its difference with the fixes says nothing about the receiver.
_SCALE_VAR = 0.1**2
_HEADING_VAR = math.radians(30.0) ** 2
_SCALE_DENSITY = 1e-5  # 1/s
_HEADING_DENSITY = math.radians(0.5) ** 2  # rad²/s
_DR_SCALE_MAX = 0.05
_DR_HEADING_MAX = math.radians(5.0)
_BIG = 1e8  # the dead-reckoned track's unknown start (m²)
_MIN_INTERVAL_S = 0.9  # fixes closer than this to the last one learnt from only move D
_ESTIMATE_EVERY_S = 5.0  # the model moves over minutes: no need to re-estimate per fix
_CAP = 25.0  # a residual beyond 5 sigma counts as 5 sigma: one outlier must not decide


def _grid(center: float, step: float, lo: int, hi: int) -> np.ndarray:
    return center * step ** np.arange(lo, hi + 1, dtype=float)


def grid_predict_py(
    st: np.ndarray,
    pbb: np.ndarray,
    pba: np.ndarray,
    paa: np.ndarray,
    qb: np.ndarray,
    phi: np.ndarray | None,
    var: float,
    qa: float,
) -> None:
    """Carry every hypothesis's wander ``st[0]``, ``st[2]`` and covariances over one fix
    interval (``phi`` = exp(−dt/τ) per hypothesis, ``qa`` the offset's added variance),
    in place; ``phi`` None: the first fix after a restart, the wander at its stationary
    variance (``qb``·``var``)."""
    if phi is None:
        pbb[:] = qb * var
        return
    phi2 = phi * phi
    st[0] *= phi
    st[2] *= phi
    pbb *= phi2
    pbb += qb * var * (1.0 - phi2)
    pba *= phi
    paa += qa


def grid_innovation_py(
    s: np.ndarray, pbb: np.ndarray, pba: np.ndarray, paa: np.ndarray, qw: np.ndarray, var: float
) -> None:
    """Every hypothesis's residual variance (wander + offset + white) into ``s``."""
    s[:] = pbb + 2.0 * pba + paa + qw * var


def grid_update_py(
    st: np.ndarray,
    pbb: np.ndarray,
    pba: np.ndarray,
    paa: np.ndarray,
    s: np.ndarray,
    log_s: np.ndarray | None,
    loglik: np.ndarray,
    rx: float,
    ry: float,
    score: bool,
    cap: float,
) -> None:
    """The residual (``rx``, ``ry``) scored into ``loglik`` (``log_s`` = log ``s``; each
    NIS capped at ``cap``), unless ``score`` is false, then fused, all in place."""
    ex = rx - st[0] - st[1]
    ey = ry - st[2] - st[3]
    if score:
        nx = np.minimum(ex * ex / s, cap)
        ny = np.minimum(ey * ey / s, cap)
        loglik -= log_s + 0.5 * (nx + ny)
    b_sum = pbb + pba
    a_sum = pba + paa
    kb = b_sum / s
    ka = a_sum / s
    st[0] += kb * ex
    st[1] += ka * ex
    st[2] += kb * ey
    st[3] += ka * ey
    bb, ba, aa = pbb - kb * b_sum, pba - kb * a_sum, paa - ka * a_sum
    pbb[:], pba[:], paa[:] = bb, ba, aa


try:  # the same in C (fusion/_receiver_grid.c), held to these bit for bit by the tests
    from ._receiver_grid import grid_innovation, grid_predict, grid_update
except ImportError:  # pragma: no cover - no compiler at install
    grid_predict, grid_innovation, grid_update = grid_predict_py, grid_innovation_py, grid_update_py


def dr_check_step_py(
    st: array[float],
    predict: bool,
    phi: float,
    dx: float,
    dy: float,
    grow: float,
    qa: float,
    d_scale: float,
    d_heading: float,
    w: float,
    rx: float,
    ry: float,
) -> None:
    """One step of :class:`_DeadReckoningCheck` on its state ``st`` (x: 6, then P: 6×6
    row-major), in place: with ``predict``, x ← F x and P ← F P Fᵀ + Q (F the identity
    but for F00 = F11 = ``phi``, F24 = F35 = ``dx``, F25 = −``dy``, F34 = ``dy``; Q's
    diagonal ``grow``, ``grow``, ``qa``, ``qa``, ``d_scale``, ``d_heading``), then the
    update by the residual (``rx``, ``ry``) of H = [1 0 1 0 0 0; 0 1 0 1 0 0] with white
    variance ``w``, P symmetrised. Written out in scalars, in the order the C twin
    (fusion/_receiver_grid.c) computes them, so the two give the same doubles."""
    x0, x1, x2, x3, x4, x5 = st[0:6]
    p = st[6:42].tolist()
    if predict:
        x0 = x0 * phi
        x1 = x1 * phi
        x2, x3 = x2 + dx * x4 - dy * x5, x3 + dy * x4 + dx * x5
        # F P: rows 0, 1 scaled, rows 2, 3 mixed with rows 4, 5.
        for j in range(6):
            p4, p5 = p[24 + j], p[30 + j]
            p[j] = phi * p[j]
            p[6 + j] = phi * p[6 + j]
            p[12 + j] = p[12 + j] + dx * p4 - dy * p5
            p[18 + j] = p[18 + j] + dy * p4 + dx * p5
        # (F P) Fᵀ: the same on the columns.
        for i in range(0, 36, 6):
            a4, a5 = p[i + 4], p[i + 5]
            p[i] = phi * p[i]
            p[i + 1] = phi * p[i + 1]
            p[i + 2] = p[i + 2] + dx * a4 - dy * a5
            p[i + 3] = p[i + 3] + dy * a4 + dx * a5
        p[0] += grow
        p[7] += grow
        p[14] += qa
        p[21] += qa
        p[28] += d_scale
        p[35] += d_heading
    # P Hᵀ: two sums of columns.
    g = [p[i] + p[i + 2] for i in range(0, 36, 6)]
    h = [p[i + 1] + p[i + 3] for i in range(0, 36, 6)]
    s00 = g[0] + g[2] + w
    s01 = h[0] + h[2]
    s10 = g[1] + g[3]
    s11 = h[1] + h[3] + w
    det = s00 * s11 - s01 * s10
    xs = (x0, x1, x2, x3, x4, x5)
    if det == 0.0:
        # Singular (only a broken state gets here; with the 1e8 m² start a rounded det
        # may well be negative, and is used): no update, as in C, where the division
        # would fill the state with inf and NaN instead of raising.
        st[0:6] = array("d", xs)
        st[6:42] = array("d", p)
        return
    i00 = s11 / det
    i01 = -s01 / det
    i10 = -s10 / det
    i11 = s00 / det
    k0 = [g[i] * i00 + h[i] * i10 for i in range(6)]
    k1 = [g[i] * i01 + h[i] * i11 for i in range(6)]
    y0 = rx - (x0 + x2)
    y1 = ry - (x1 + x3)
    for i in range(6):
        st[i] = xs[i] + k0[i] * y0 + k1[i] * y1
    # P − K (P Hᵀ)ᵀ, symmetrised.
    q = [p[6 * i + j] - (k0[i] * g[j] + k1[i] * h[j]) for i in range(6) for j in range(6)]
    for i in range(6):
        for j in range(6):
            st[6 + 6 * i + j] = 0.5 * (q[6 * i + j] + q[6 * j + i])


try:  # the same in C (fusion/_receiver_grid.c), held to it bit for bit by the tests
    from ._receiver_grid import dr_check_step
except ImportError:  # pragma: no cover - no compiler at install
    dr_check_step = dr_check_step_py


class _DeadReckoningCheck:
    """One Kalman filter over the residuals with the current receiver model and two
    more states, the dead reckoning's speed-scale error ε and heading error δ: the
    residual's offset grows by [ε −δ; δ ε] · (the move), so an error that turns with
    the robot's direction is told apart from the receiver's wander.

    Its six states and 6×6 covariance are scalars in one flat array (``st``: x, then P
    row-major), stepped by :func:`dr_check_step`: in numpy (6×6 and 2×2 arrays, an
    ``inv``) a step cost ~100 µs here, a tenth of a replay, for ~300 flops."""

    __slots__ = ("st",)

    def __init__(self) -> None:
        st = array("d", bytes(8 * 42))
        for i, v in enumerate((0.0, 0.0, _BIG, _BIG, _SCALE_VAR, _HEADING_VAR)):
            st[6 + 7 * i] = v
        self.st = st  # bx, by, ax, ay, ε, δ; then P

    @property
    def x(self) -> tuple[float, ...]:
        return tuple(self.st[0:6])

    def step(
        self,
        dt: float | None,
        move: tuple[float, float],
        r: tuple[float, float],
        model: tuple[float, float, float],
        var: float,
        drift_frac: float,
    ) -> None:
        qw, qb, tau = model
        st = self.st
        if dt is None:
            st[6] = st[13] = qb * var
            dr_check_step(st, False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, qw * var, r[0], r[1])
            return
        dx, dy = move
        phi = math.exp(-dt / tau)
        dr_check_step(
            st,
            True,
            phi,
            dx,
            dy,
            qb * var * (1.0 - phi * phi),
            (drift_frac * math.hypot(dx, dy)) ** 2 + _FLOOR,
            _SCALE_DENSITY * dt,
            _HEADING_DENSITY * dt,
            qw * var,
            r[0],
            r[1],
        )


class ReceiverModel:
    """Learns (white share qw, wander share qb, wander τ) of the fix variance."""

    def __init__(
        self,
        bias_fraction: float,
        tau_s: float,
        *,
        enabled: bool = True,
        window_s: float = 900.0,
        min_time_s: float = 180.0,
        prior_sd: float = 1.0,
        drift_frac: float = 0.03,
    ) -> None:
        self.enabled = enabled
        self.window_s = window_s
        self.min_time_s = min_time_s
        self._learnt_s = 0.0  # fix time seen, summed over restarts
        self.drift_frac = drift_frac
        self.prior = (max(1.0 - bias_fraction, 1e-3), max(bias_fraction, 1e-3), tau_s)
        mw0 = math.sqrt(self.prior[0])
        mb0 = math.sqrt(self.prior[1])
        aw = _grid(mw0, _AMP_STEP, *_AMP_RANGE)
        ab = _grid(mb0, _AMP_STEP, *_AMP_RANGE)
        at = _grid(tau_s, _TAU_STEP, *_TAU_RANGE)
        w, b, t = np.meshgrid(aw, ab, at, indexing="ij")
        self._qw = (w * w).ravel()
        self._qb = (b * b).ravel()
        self._tau = t.ravel()
        self._axes = (aw * aw, ab * ab, at)
        ln = (np.log(self._qw), np.log(self._qb), np.log(self._tau))
        self._ln = np.stack(ln)
        self._prior_sd = prior_sd
        self._log_prior = self._make_prior(self.prior)
        self.value = self.prior
        self._start = self.prior  # what is used while nothing can be learnt
        self.dr_error = (0.0, 0.0)  # the dead reckoning's scale and heading error
        self.learnt_from: dict[str, float] | None = None
        self.fixes = 0
        self._loglik = np.zeros_like(self._qw)
        self._restart()

    def _restart(self) -> None:
        """Forget the residual track (after a position reset or a long gap)."""
        n = len(self._qw)
        self._st = np.zeros((4, n))  # bx, ax, by, ay
        self._pbb = np.zeros(n)
        self._pba = np.zeros(n)
        self._paa = np.full(n, _BIG)
        self._s = np.empty(n)  # the innovation variances and their logs, per fix
        self._log_s = np.empty(n)
        self._t: float | None = None
        self._estimated_t = -math.inf
        self._check = _DeadReckoningCheck()
        self._jump = (0.0, 0.0)  # the fixes' corrections so far, summed
        self._last_dr: tuple[float, float] | None = None  # at the last fix learnt from

    def restart(self) -> None:
        """The filter's position jumped (a reset): the dead-reckoned track starts anew."""
        self._restart()

    # -- learning ---------------------------------------------------------------------------

    def on_fix(
        self,
        t: float,
        z: tuple[float, float],
        sigma: float,
        at_epoch: tuple[float, float],
        pre: tuple[float, float],
        post: tuple[float, float],
        learn: bool = True,
    ) -> None:
        """A fused fix ``z`` (local metres) of per-axis sigma ``sigma``: ``at_epoch`` is
        the filter's antenna position at the fix's epoch before the update, ``pre`` and
        ``post`` the antenna position now before and after it (their difference is the
        correction the fix made, left out of the dead-reckoned track). ``learn`` false:
        the residual track follows the fix, but its likelihood is not counted (the
        filter's heading is too uncertain for the residual to be the receiver's)."""
        if not self.enabled:
            return
        if not (sigma > 0 and math.isfinite(sigma + z[0] + z[1] + post[0] + post[1])):
            return
        jx, jy = self._jump
        rx = z[0] - at_epoch[0] + jx
        ry = z[1] - at_epoch[1] + jy
        dr = (pre[0] - jx, pre[1] - jy)  # the dead-reckoned antenna now
        self._jump = (jx + post[0] - pre[0], jy + post[1] - pre[1])
        if self._t is not None and t - self._t < _MIN_INTERVAL_S:
            return  # a fast receiver: its wander shows as well at 1 Hz, at a tenth the cost
        var = sigma * sigma
        last = self._last_dr
        move = (0.0, 0.0) if last is None else (dr[0] - last[0], dr[1] - last[1])
        moved = math.hypot(*move)
        self._last_dr = dr
        prev_t = self._t
        first = prev_t is None
        if prev_t is not None:
            dt = t - prev_t
            if not dt > 0:
                return
            phi = np.exp(-dt / self._tau)
            qa = (self.drift_frac * moved) ** 2 + _FLOOR
            grid_predict(self._st, self._pbb, self._pba, self._paa, self._qb, phi, var, qa)
            if learn:
                self._learnt_s += dt
            self._loglik *= math.exp(-dt / self.window_s)
        else:
            grid_predict(self._st, self._pbb, self._pba, self._paa, self._qb, None, var, 0.0)
        self._check.step(
            None if prev_t is None else t - prev_t,
            move,
            (rx, ry),
            self.value,
            var,
            self.drift_frac,
        )
        self._t = t
        s = self._s
        grid_innovation(s, self._pbb, self._pba, self._paa, self._qw, var)
        # The first residual after a restart only places the offset, and one of a fix
        # fused with the heading unknown is followed too: neither is scored.
        score = learn and not first
        log_s = np.log(s, out=self._log_s) if score else None
        grid_update(
            self._st,
            self._pbb,
            self._pba,
            self._paa,
            s,
            log_s,
            self._loglik,
            rx,
            ry,
            score,
            _CAP,
        )
        if score:
            self.fixes += 1
        if self.learning_done and t - self._estimated_t >= _ESTIMATE_EVERY_S:
            self._estimated_t = t
            st = self._check.st
            self.dr_error = (st[4], st[5])
            if self.dead_reckoning_ok:
                self.value = self._estimate()
            else:
                # The odometry's track and the fixes disagree beyond what a receiver
                # does: what the residuals show is the heading, not the receiver.
                self.value = self._start

    def _make_prior(self, center: tuple[float, ...]) -> np.ndarray:
        """Log prior over the grid: Gaussian in log amplitude (sd ``prior_sd``; the shares
        are squared amplitudes, hence twice that in log share) and in log τ."""
        ln0 = np.log(np.array(center))[:, None]
        sd = np.array([2.0, 2.0, 1.0])[:, None] * self._prior_sd
        prior: np.ndarray = -0.5 * (((self._ln - ln0) / sd) ** 2).sum(axis=0)
        return prior

    def _posterior(self) -> np.ndarray:
        lp = self._loglik + self._log_prior
        w: np.ndarray = np.exp(lp - lp.max())
        posterior: np.ndarray = w / w.sum()
        return posterior

    @property
    def learning_done(self) -> bool:
        """Whether enough fix time has been seen for the learnt model to be used."""
        return self._learnt_s >= self.min_time_s

    @property
    def dead_reckoning_ok(self) -> bool:
        """Whether the filter's dead reckoning agrees with the fixes' track closely
        enough to learn the receiver from their difference."""
        e = self.dr_error
        return abs(e[0]) <= _DR_SCALE_MAX and abs(e[1]) <= _DR_HEADING_MAX

    def _estimate(self) -> tuple[float, float, float]:
        m = self._ln @ self._posterior()
        # exp(log(x)) can land an ulp outside the grid when the mass sits at a bound
        # (it does with some numpy builds): clamp, so the estimate stays in its range.
        e = [
            min(max(math.exp(v), float(a[0])), float(a[-1]))
            for v, a in zip(m, self._axes, strict=True)
        ]
        return (e[0], e[1], e[2])

    # -- what the filter uses -----------------------------------------------------------

    def variances(self, var: float, floor_m: float) -> tuple[float, float]:
        """(white variance, wander variance) for a fix of total variance ``var``; the
        white part floored at ``floor_m``²."""
        qw, qb, _ = self.value
        return max(qw * var, floor_m * floor_m), qb * var

    @property
    def tau_s(self) -> float:
        return self.value[2]

    def at_bound(self) -> list[str]:
        """The parameters whose estimate sits at the edge of their physical range."""
        out = []
        for name, v, axis in zip(("white", "wander", "tau"), self.value, self._axes, strict=True):
            lo, hi = float(axis[0]), float(axis[-1])
            step = math.sqrt(float(axis[1] / axis[0]))  # half a grid step (log)
            if v <= lo * step or v >= hi / step:
                out.append(name)
        return out

    def status(self, sigma: float | None = None) -> dict[str, Any]:
        qw, qb, tau = self.value
        st: dict[str, Any] = {
            "learning": self.enabled,
            "fixes": self.fixes,
            "applied": self.learning_done or self.learnt_from is not None,
            "white_share": round(qw, 4),
            "wander_share": round(qb, 4),
            "wander_tau_s": round(tau, 2),
            "at_bound": self.at_bound(),
            # The fixes' track against the filter's dead reckoning: speed-scale error and
            # heading error (fixes CCW of the dead reckoning). Large means the heading or
            # the odometry is off, and the receiver model is not learnt meanwhile.
            "dead_reckoning_scale_error": round(self.dr_error[0], 4),
            "dead_reckoning_heading_error_deg": round(math.degrees(self.dr_error[1]), 2),
            "dead_reckoning_ok": self.dead_reckoning_ok,
        }
        if sigma is not None:
            st["white_sigma_m"] = round(math.sqrt(qw) * sigma, 3)
            st["wander_sigma_m"] = round(math.sqrt(qb) * sigma, 3)
        return st

    # -- what outlives a restart ------------------------------------------------------------

    def learned(self) -> dict[str, float] | None:
        """The learnt model for the learnt-state file, once it is learnt (else None)."""
        if not self.enabled or not self.learning_done:
            return None
        qw, qb, tau = self.value
        return {"gps_white_share": qw, "gps_wander_share": qb, "gps_wander_tau_s": tau}

    def start_from(self, learned: dict[str, float]) -> None:
        """Start from an earlier run's model: used at once, and the prior moves there
        (with the same width), so the new run refines it rather than starting over."""
        if not self.enabled:
            return
        v: tuple[float, ...] = (
            learned["gps_white_share"],
            learned["gps_wander_share"],
            learned["gps_wander_tau_s"],
        )
        lo = (self._axes[0][0], self._axes[1][0], self._axes[2][0])
        hi = (self._axes[0][-1], self._axes[1][-1], self._axes[2][-1])
        v = tuple(min(max(x, float(a)), float(b)) for x, a, b in zip(v, lo, hi, strict=True))
        self._log_prior = self._make_prior(v)
        self.value = self._start = (float(v[0]), float(v[1]), float(v[2]))
        self.learnt_from = dict(learned)

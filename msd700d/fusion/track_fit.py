"""The odometry's scales from the shape of the fix track: a batch fit over a window.

Without a course over ground the filter learns the yaw-rate scale k, the speed scale c
and the wheel asymmetry from the fixes alone, through a heading it does not yet know
well. Its linearisation then biases them: a fix whose direction from the last one is
δ off the predicted heading shows the robot c·d·cos δ along the track, so every update
pulls c down by ~δ²/2 (the GGA-only presets end with c 2–5 % low on every seed), and a
turn seen through a noisy heading pulls k towards zero likewise.

The shape of a track does not depend on its heading. So, once per ``window_s`` of
accepted fixes, the odometry's path over the window is fitted to them by Gauss–Newton:
its start (x0, y0) and heading θ free (nuisance parameters, started from several
headings round the circle, the best kept), and

    ψ(t) = θ + k·(Ψ(t) − a·S(t)/L2),   p(t) = (x0, y0) + c·∫ (cos ψ, sin ψ) dS,

Ψ and S the raw odometry's turn and distance since the window's start; the antenna is
``lever_arm`` ahead of p. The fixes' errors are the receiver's model (white plus a
Gauss–Markov wander of its time constant), so their covariance over the window is full
and the fit is generalised least squares; the priors on k, c and a are the filter's
start values and sigmas. What the window's fixes say about (k, c, a) — the fit's
information less the prior's, marginal over x0, y0, θ — is returned as up to three
linear measurements (along the eigenvectors of that information) for the filter to fuse.

Windows do not overlap (consecutive ones share their boundary fix), so no stretch of
fixes is used by two fits. The filter has seen the same
fixes, so the estimator fuses these measurements with their variance inflated.

Pure and deterministic: numpy, no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["FitParams", "ScaleFit", "ScaleMeasurement", "TrackFit"]

_BIN_S = 0.2  # odometry summed into bins of this length (a 1 m/s robot moves 0.2 m)
_ITERATIONS = 8
_STARTS = 8  # headings round the circle the fit starts from
_SCREEN_ITERATIONS = 2  # Gauss–Newton steps from each before the best is carried on


def _cum0(steps: np.ndarray) -> np.ndarray:
    """The running sum of ``steps`` from zero: the value at each bin end, the start's first."""
    out: np.ndarray = np.concatenate(([0.0], np.cumsum(steps)))
    return out


@dataclass(frozen=True, slots=True)
class FitParams:
    """The fit's settings (``[heading_aiding]`` track_fit_* keys).

    ``window_s``: the span of fixes per fit; ``min_distance_m``: the odometry distance a
    window needs; ``l2``: the wheel spacing (m); ``lever_arm``: antenna ahead of the axle
    (m); ``prior``: (k, c, a) start values and ``prior_sigma`` their sigmas;
    ``max_nis``: the fit's normalised residual (χ² per degree of freedom) above which the
    window is refused (the odometry and the fixes do not fit: a slip, a bad stretch);
    ``max_gap_s``: a longer gap between two fixes starts the window afresh.
    """

    window_s: float = 90.0
    min_distance_m: float = 15.0
    l2: float = 0.325
    lever_arm: float = 0.0
    prior: tuple[float, float, float] = (1.0, 1.0, 0.0)
    prior_sigma: tuple[float, float, float] = (0.25, 0.04, 0.005)
    max_nis: float = 4.0
    # Fixes further apart than this (an outage) end the window: across the gap the
    # track's shape is the odometry's alone, whose turn noise the fit does not model,
    # and over 30 s it reads as a scale or an asymmetry (gga_outages, seed 8016: a
    # window across a 32 s outage saw an asymmetry of -0.012 at 3.7 sigma on a robot
    # without one; learnt, it turned the heading 1°/s through the next outage).
    max_gap_s: float = 10.0


@dataclass(frozen=True, slots=True)
class ScaleMeasurement:
    """One linear measurement of the scales: ``h`` · (k, c, a) = ``z`` with variance
    ``var``."""

    h: tuple[float, float, float]
    z: float
    var: float


@dataclass(frozen=True, slots=True)
class ScaleFit:
    """A window's result: the fitted (k, c, a) and their marginal covariance (prior
    included), the heading θ at the window's start, the residual per degree of freedom,
    and the measurements (the prior taken out)."""

    t_start: float
    t_end: float
    scales: tuple[float, float, float]
    cov: tuple[tuple[float, float, float], ...]
    theta: float
    nis: float
    fixes: int
    measurements: tuple[ScaleMeasurement, ...]


class TrackFit:
    """Collects the raw odometry (in bins) and the accepted fixes; ``on_fix`` returns a
    :class:`ScaleFit` when a window closes and its fit succeeds."""

    __slots__ = (
        "_bin_dpsi",
        "_bin_ds",
        "_bin_t",
        "_cur",
        "_fixes",
        "fits",
        "last",
        "p",
        "refused",
    )

    def __init__(self, params: FitParams) -> None:
        self.p = params
        self._bin_t: list[float] = []  # bin end times
        self._bin_ds: list[float] = []
        self._bin_dpsi: list[float] = []
        self._cur: list[float] | None = None  # [t_start, t_end, ds, dpsi] of the open bin
        self._fixes: list[tuple[float, float, float, float, float, float]] = []
        self.fits = 0
        self.refused = 0
        self.last: ScaleFit | None = None

    def clear(self) -> None:
        """Forget the window (an odometry gap, a broken wheel, a course in use)."""
        self._bin_t.clear()
        self._bin_ds.clear()
        self._bin_dpsi.clear()
        self._cur = None
        self._fixes.clear()

    def on_odometry(self, t: float, v: float, w: float, dt: float) -> None:
        """One raw odometry step ending at ``t``: speed ``v`` (m/s) and yaw rate ``w``
        (rad/s) as the wheels report them (no scale applied)."""
        if not (dt > 0.0 and math.isfinite(v) and math.isfinite(w)):
            return
        cur = self._cur
        if cur is None:
            cur = self._cur = [t - dt, t, 0.0, 0.0]
        cur[1] = max(cur[1], t)
        cur[2] += v * dt
        cur[3] += w * dt
        if cur[1] - cur[0] >= _BIN_S:
            self._bin_t.append(cur[1])
            self._bin_ds.append(cur[2])
            self._bin_dpsi.append(cur[3])
            self._cur = [cur[1], cur[1], 0.0, 0.0]
            fixes = self._fixes
            if fixes and cur[1] - fixes[0][0] > 2.0 * self.p.window_s:
                fixes.clear()  # no fixes for long (an outage): the window is stale
            if not fixes:
                self._trim(cur[1])

    def on_fix(
        self, t: float, zx: float, zy: float, white_var: float, bias_var: float, tau_s: float
    ) -> ScaleFit | None:
        """An accepted fix at its epoch ``t``; a fit when its window is complete."""
        if not self._bin_t or t > self._bin_t[-1] + 0.5 or t < self._bin_t[0]:
            return None  # not covered by the odometry (yet)
        fix = (t, zx, zy, white_var, bias_var, tau_s)
        if self._fixes and t - self._fixes[-1][0] > self.p.max_gap_s:
            # The window ends at the gap: fitted if it spans half a window, and the next
            # starts afresh at this fix.
            fixes = self._fixes
            self._fixes = [fix]
            if fixes[-1][0] - fixes[0][0] < 0.5 * self.p.window_s:
                self._trim(t)
                return None
            out = self._fit(fixes)
            self._trim(t)
        else:
            self._fixes.append(fix)
            if t - self._fixes[0][0] < self.p.window_s:
                return None
            fixes = self._fixes
            self._fixes = [fixes[-1]]  # the next window starts at this fix
            out = self._fit(fixes)
            self._trim(fixes[-1][0])
        if out is None:
            self.refused += 1
        else:
            self.fits += 1
            self.last = out
        return out

    def status(self) -> dict[str, object]:
        """The windows fitted and refused, and the last fit's scales with their sigmas."""
        last = self.last
        return {
            "fits": self.fits,
            "refused": self.refused,
            "last": None
            if last is None
            else {
                "yaw_rate_scale": round(last.scales[0], 4),
                "speed_scale": round(last.scales[1], 4),
                "wheel_asymmetry": round(last.scales[2], 5),
                "sigmas": [round(math.sqrt(max(last.cov[i][i], 0.0)), 5) for i in range(3)],
                "residual": round(last.nis, 3),
            },
        }

    def _trim(self, t: float) -> None:
        n = 0
        ts = self._bin_t
        while n < len(ts) - 1 and ts[n + 1] <= t - 1.0:
            n += 1
        if n:
            del self._bin_t[:n], self._bin_ds[:n], self._bin_dpsi[:n]

    def _fit(self, fixes: list[tuple[float, float, float, float, float, float]]) -> ScaleFit | None:
        p = self.p
        tf = np.array([f[0] for f in fixes])
        z = np.array([[f[1], f[2]] for f in fixes])
        bins_t, bins_ds, bins_dpsi = list(self._bin_t), list(self._bin_ds), list(self._bin_dpsi)
        cur = self._cur
        if cur is not None and cur[1] > cur[0]:  # the open bin, up to the latest sample
            bins_t.append(cur[1])
            bins_ds.append(cur[2])
            bins_dpsi.append(cur[3])
        bt = np.array(bins_t)
        ds = np.array(bins_ds)
        dpsi = np.array(bins_dpsi)
        t0 = tf[0]
        # Bins from the first fix on; the bin holding it counts from the fix (its motion
        # spread evenly over the bin).
        keep = bt > t0
        i0 = int(np.argmax(keep)) if keep.any() else len(bt)
        begin = bt[i0 - 1] if i0 > 0 else bt[i0] - _BIN_S if i0 < len(bt) else t0
        bt, ds, dpsi = bt[keep], ds[keep].copy(), dpsi[keep].copy()
        if len(bt) and bt[0] > begin:
            frac = min(max((bt[0] - t0) / (bt[0] - begin), 0.0), 1.0)
            ds[0] *= frac
            dpsi[0] *= frac
        if len(bt) < 5 or float(np.sum(np.abs(ds))) < p.min_distance_m:
            return None
        # Raw turn and distance at each bin's middle, from the window's start.
        psi_mid = np.cumsum(dpsi) - 0.5 * dpsi
        s_mid = np.cumsum(ds) - 0.5 * ds
        psi_end = np.cumsum(dpsi)
        s_end = np.cumsum(ds)
        whiten = _whitening(
            tf,
            np.array([f[3] for f in fixes]),
            np.array([f[4] for f in fixes]),
            max(fixes[-1][5], 1e-3),
        )
        if whiten is None:
            return None
        prior = np.array(p.prior)
        prior_info = 1.0 / np.square(np.array(p.prior_sigma))
        args = (tf, z, bt, ds, psi_mid, s_mid, psi_end, s_end, whiten, prior, prior_info)
        # A short look from each heading round the circle, then the best one to the end.
        best: tuple[float, np.ndarray, np.ndarray] | None = None
        for i in range(_STARTS):
            q = np.array([z[0, 0], z[0, 1], -math.pi + (i + 0.5) * 2.0 * math.pi / _STARTS, *prior])
            res = self._gauss_newton(q, *args, iterations=_SCREEN_ITERATIONS)
            if res is not None and (best is None or res[0] < best[0]):
                best = res
        if best is None:
            return None
        best = self._gauss_newton(best[1], *args, iterations=_ITERATIONS)
        if best is None:
            return None
        cost, q, info = best
        n_res = 2 * len(fixes)
        dof = max(n_res - 3, 1)
        data_cost = cost - float(np.sum(prior_info * np.square(q[3:] - prior)))
        nis = data_cost / dof
        if not (nis <= p.max_nis):
            return None
        try:
            full_cov = np.linalg.inv(info)
        except np.linalg.LinAlgError:
            return None
        post = full_cov[3:, 3:]
        # The window's information on (k, c, a), marginal over x0, y0, θ, less the prior's.
        meas_info = np.linalg.inv(post) - np.diag(prior_info)
        meas_info = 0.5 * (meas_info + meas_info.T)
        g = np.linalg.solve(post, q[3:]) - prior_info * prior
        lam, vec = np.linalg.eigh(meas_info)
        out: list[ScaleMeasurement] = []
        top = float(lam[-1]) if len(lam) else 0.0
        for j in range(3):
            lj = float(lam[j])
            if not (lj > 1e-6 * top and lj > 0.0):
                continue
            v = vec[:, j]
            out.append(
                ScaleMeasurement(
                    (float(v[0]), float(v[1]), float(v[2])), float(v @ g) / lj, 1.0 / lj
                )
            )
        return ScaleFit(
            t_start=float(tf[0]),
            t_end=float(tf[-1]),
            scales=(float(q[3]), float(q[4]), float(q[5])),
            cov=tuple((float(r[0]), float(r[1]), float(r[2])) for r in post),
            theta=float(q[2]),
            nis=nis,
            fixes=len(fixes),
            measurements=tuple(out),
        )

    def _gauss_newton(
        self,
        q: np.ndarray,
        tf: np.ndarray,
        z: np.ndarray,
        bt: np.ndarray,
        ds: np.ndarray,
        psi_mid: np.ndarray,
        s_mid: np.ndarray,
        psi_end: np.ndarray,
        s_end: np.ndarray,
        whiten: np.ndarray,
        prior: np.ndarray,
        prior_info: np.ndarray,
        iterations: int,
    ) -> tuple[float, np.ndarray, np.ndarray] | None:
        l2 = self.p.l2
        l1 = self.p.lever_arm
        t0 = tf[0]
        times = np.concatenate(([t0], bt))
        s_end_a = np.concatenate(([0.0], -s_end / l2))
        cost = math.inf
        info = np.eye(6)
        for _ in range(iterations):
            x0, y0, th, k, c, a = q
            u_mid = psi_mid - a * s_mid / l2
            psi = th + k * u_mid
            cs, sn = np.cos(psi), np.sin(psi)
            ex, ey = c * ds * cs, c * ds * sn
            # Cumulative positions at bin ends (from the window's start) and derivatives.
            X = _cum0(ex)
            Y = _cum0(ey)
            d_th = (_cum0(-ey), _cum0(ex))
            d_k = (_cum0(-ey * u_mid), _cum0(ex * u_mid))
            du_a = -s_mid / l2
            d_a = (_cum0(-ey * k * du_a), _cum0(ex * k * du_a))

            def at(arr: np.ndarray) -> np.ndarray:
                out: np.ndarray = np.interp(tf, times, arr)
                return out

            # The heading at each fix (for the lever arm), from the turn at the bin ends.
            u_end = np.concatenate(([0.0], psi_end - a * s_end / l2))
            uf = at(u_end)
            psif = th + k * uf
            heads = (np.cos(psif), np.sin(psif))
            lever = (-l1 * heads[1], l1 * heads[0])  # ∂(lever arm)/∂ψ per axis
            wx, wy = (
                whiten
                @ np.column_stack(
                    [
                        z[:, ax] - (start + at(pos) + l1 * heads[ax]),
                        np.full_like(tf, 1.0 - ax),
                        np.full_like(tf, float(ax)),
                        at(d_th[ax]) + lever[ax],
                        at(d_k[ax]) + lever[ax] * uf,
                        at(pos) / c if c else at(pos),
                        at(d_a[ax]) + lever[ax] * k * at(s_end_a),
                    ]
                )
                for ax, (pos, start) in enumerate(((X, x0), (Y, y0)))
            )
            wrx, wjx = wx[:, 0], wx[:, 1:]
            wry, wjy = wy[:, 0], wy[:, 1:]
            dprior = q[3:] - prior
            new_cost = float(wrx @ wrx + wry @ wry + np.sum(prior_info * dprior * dprior))
            info = wjx.T @ wjx + wjy.T @ wjy
            info[3:, 3:] += np.diag(prior_info)
            grad = wjx.T @ wrx + wjy.T @ wry
            grad[3:] -= prior_info * dprior
            cost = new_cost
            try:
                step = np.linalg.solve(info, grad)
            except np.linalg.LinAlgError:
                return None
            if not np.all(np.isfinite(step)):
                return None
            q = q + step
            q[2] = math.remainder(q[2], 2.0 * math.pi)
            if float(np.max(np.abs(step[2:]))) < 1e-6:
                break
        if not math.isfinite(cost):
            return None
        return cost, q, info


def _whitening(
    t: np.ndarray, white: np.ndarray, wander: np.ndarray, tau: float
) -> np.ndarray | None:
    """The lower-triangular W with W C Wᵀ = I for the fixes' per-axis error covariance
    C = √(bᵢ bⱼ) exp(−|tᵢ − tⱼ|/τ) + δᵢⱼ wᵢ (white w plus a Gauss–Markov wander b).

    Built by a scalar Kalman filter over the wander's unit AR(1) process u (b = √B·u),
    run on the identity: row j of W maps the fixes to the j-th normalised innovation.
    O(N²), where a Cholesky factor and its inverse are O(N³) (and LAPACK's threads on a
    shared machine made them 0.2 s for 225 fixes)."""
    n = len(t)
    w_mat = np.zeros((n, n))
    m = np.zeros(n)  # the wander's estimate as a linear map of the fixes
    var = 1.0
    for j in range(n):
        if j:
            r = math.exp(-(t[j] - t[j - 1]) / tau)
            m *= r
            var = r * r * var + (1.0 - r * r)
        sb = math.sqrt(max(float(wander[j]), 0.0))
        s_var = sb * sb * var + float(white[j])
        if not (s_var > 0.0 and math.isfinite(s_var)):
            return None
        e = -sb * m
        e[j] += 1.0  # the innovation: fix j less the predicted wander
        w_mat[j] = e / math.sqrt(s_var)
        gain = var * sb / s_var
        m += gain * e
        var -= gain * gain * s_var
    return w_mat

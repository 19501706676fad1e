"""The EKF core: state [east, north, yaw], its covariance, predict and GPS update.

Written in plain floats on purpose. The matrices are 3×3 and 2×3 with known structure
(F is the identity but for its yaw column; H is [I₂ | h]); numpy spends ~1 µs per call
on dispatch alone, so a step through it costs ~16 µs where these few dozen float
operations cost about one. P is stored as its six unique entries, so it stays exactly
symmetric by construction. ``msd700d.fusion.motion`` has the same model written
readably; the tests hold the two together and check both against finite differences and
against FilterPy's ExtendedKalmanFilter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .motion import wrap_angle as _wrap

_PI = math.pi
_sin = math.sin
_cos = math.cos


@dataclass(slots=True)
class NoiseParams:
    """One set of noise parameters (the document keeps two: before / after calibration).

    ``wheel_sigma_mps``/``wheel_sigma_frac``: per-wheel speed error (1-s averaged)
    σ = floor + frac·|v|; ``yaw_rate_density``: extra yaw-rate noise (rad²/s) for skid;
    ``document_sigma``: the document's odometry σ when ``process_noise = "document"``;
    ``yaw_rate_frac``: yaw-rate error proportional to |ω| (skid in turns), 1-s averaged.
    """

    wheel_sigma_mps: float
    wheel_sigma_frac: float
    yaw_rate_density: float
    document_sigma: float
    yaw_rate_frac: float = 0.0


class Ekf:
    """State (x, y, yaw) and covariance; no I/O, no clock — dt arrives with each call."""

    __slots__ = (
        "S00",
        "S01",
        "S11",
        "_doc",
        "_floor",
        "_frac",
        "_inv_l2",
        "_qyaw",
        "_wfrac",
        "document_noise",
        "l1",
        "l2",
        "nis",
        "noise",
        "p00",
        "p01",
        "p02",
        "p11",
        "p12",
        "p22",
        "x",
        "y",
        "y0",
        "y1",
        "yaw",
    )

    def __init__(
        self, wheel_base: float, gps_offset: float, noise: NoiseParams, document_noise: bool
    ) -> None:
        self.l2 = wheel_base
        self.l1 = gps_offset
        self._inv_l2 = 1.0 / wheel_base
        self.document_noise = document_noise
        self.set_noise(noise)
        self.x = self.y = self.yaw = 0.0
        self.p00 = self.p11 = self.p22 = 1.0
        self.p01 = self.p02 = self.p12 = 0.0
        # The last innovation y, its covariance S and y'S⁻¹y (NIS), kept for gating.
        self.y0 = self.y1 = 0.0
        self.S00 = self.S11 = 1.0
        self.S01 = 0.0
        self.nis = 0.0

    def set_noise(self, noise: NoiseParams) -> None:
        """Switch the noise set (before / after calibration); copied into slots for speed."""
        self.noise = noise
        self._floor = noise.wheel_sigma_mps
        self._frac = noise.wheel_sigma_frac
        self._qyaw = noise.yaw_rate_density
        self._wfrac = noise.yaw_rate_frac
        self._doc = noise.document_sigma

    # -- state access -------------------------------------------------------------------

    def reset(self, x: float, y: float, yaw: float, var_xy: float, var_yaw: float) -> None:
        self.x, self.y, self.yaw = x, y, _wrap(yaw)
        self.p00 = self.p11 = var_xy
        self.p22 = var_yaw
        self.p01 = self.p02 = self.p12 = 0.0

    def set_yaw(self, yaw: float, var_yaw: float) -> None:
        """Replace the heading (calibration): its correlations with position are dropped."""
        self.yaw = _wrap(yaw)
        self.p22 = var_yaw
        self.p02 = self.p12 = 0.0

    def cov(self) -> tuple[float, float, float, float, float, float, float, float, float]:
        p01, p02, p12 = self.p01, self.p02, self.p12
        return (self.p00, p01, p02, p01, self.p11, p12, p02, p12, self.p22)

    # -- predict ------------------------------------------------------------------------

    def predict(self, v: float, w: float, dt: float, v_left: float, v_right: float) -> None:
        """Move along the arc at (v, ω) for dt s; (v_left, v_right) set the wheel noise."""
        half = 0.5 * w * dt
        if half != 0.0:
            sn_h = _sin(half)
            s = sn_h / half
        else:
            s = 1.0
        chord = v * dt * s
        phi = self.yaw + half
        c = _cos(phi)
        sn = _sin(phi)
        dx = chord * c
        dy = chord * sn
        self.x += dx
        self.y += dy
        yaw = self.yaw + w * dt
        if yaw > _PI or yaw <= -_PI:
            yaw = _wrap(yaw)
        self.yaw = yaw

        # P ← F P Fᵀ with F = I + [−dy, dx, 0]ᵀ in the yaw column.
        p02, p12, p22 = self.p02, self.p12, self.p22
        f02 = -dy
        f12 = dx
        a02 = p02 + f02 * p22
        a12 = p12 + f12 * p22
        p00 = self.p00 + f02 * (p02 + a02)
        p01 = self.p01 + f02 * p12 + f12 * a02
        p11 = self.p11 + f12 * (p12 + a12)

        if self.document_noise:
            q = self._doc * dt
            h = self._doc * self._inv_l2
            self.p00 = p00 + q * q
            self.p01 = p01
            self.p11 = p11 + q * q
            self.p02 = a02
            self.p12 = a12
            self.p22 = p22 + h * h
            return

        # Q = G Σ Gᵀ, Σ the covariance of the step's mean (v, ω) (see fusion.motion).
        floor = self._floor
        frac = self._frac
        sl = floor + frac * (v_left if v_left >= 0.0 else -v_left)
        sr = floor + frac * (v_right if v_right >= 0.0 else -v_right)
        inv_dt = 1.0 / dt
        ql = sl * sl * inv_dt
        qr = sr * sr * inv_dt
        inv_l2 = self._inv_l2
        sv = 0.25 * (ql + qr)
        svw = 0.5 * (qr - ql) * inv_l2
        wk = self._wfrac * (v_right - v_left) * inv_l2
        sw = (ql + qr) * inv_l2 * inv_l2 + (self._qyaw + wk * wk) * inv_dt
        # G rows: (c·dt·s, c·dℓ/dω − dy·dt/2), (sn·dt·s, sn·dℓ/dω + dx·dt/2), (0, dt).
        if -1e-2 < half < 1e-2:
            h2 = half * half
            ds = half * (-1.0 / 3.0 + h2 * (1.0 / 30.0 - h2 / 840.0))
        else:
            ds = (half * _cos(half) - sn_h) / (half * half)
        hdt = 0.5 * dt
        dchord = v * dt * ds * hdt
        dts = dt * s
        g00 = c * dts
        g01 = c * dchord - dy * hdt
        g10 = sn * dts
        g11 = sn * dchord + dx * hdt
        m00 = sv * g00 + svw * g01
        m01 = svw * g00 + sw * g01
        m10 = sv * g10 + svw * g11
        m11 = svw * g10 + sw * g11
        self.p00 = p00 + g00 * m00 + g01 * m01
        self.p01 = p01 + g10 * m00 + g11 * m01
        self.p11 = p11 + g10 * m10 + g11 * m11
        self.p02 = a02 + dt * m01
        self.p12 = a12 + dt * m11
        self.p22 = p22 + dt * dt * sw

    # -- update -------------------------------------------------------------------------

    def update(self, zx: float, zy: float, r_var: float, gate: float = math.inf) -> bool:
        """Fuse an antenna position (east, north) with variance r_var (m²) per axis.

        h(x) = (x + L1 cos yaw, y + L1 sin yaw). The innovation, S and the NIS are kept;
        if the NIS exceeds ``gate`` the state is left untouched and False is returned.
        The covariance update is the Joseph form (I−KH)P(I−KH)ᵀ + KRKᵀ, expanded as
        P − KMᵀ − MKᵀ + KSKᵀ with M = PHᵀ — the same for any gain K, so rounding in K
        costs only second-order error, and P stays symmetric by construction.
        """
        l1 = self.l1
        yaw = self.yaw
        c = _cos(yaw)
        sn = _sin(yaw)
        h0 = -l1 * sn
        h1 = l1 * c
        p00, p01, p02, p11, p12, p22 = self.p00, self.p01, self.p02, self.p11, self.p12, self.p22
        m00 = p00 + p02 * h0
        m10 = p01 + p12 * h0
        m20 = p02 + p22 * h0
        m01 = p01 + p02 * h1
        m11 = p11 + p12 * h1
        m21 = p12 + p22 * h1
        s00 = m00 + h0 * m20 + r_var
        s01 = m01 + h0 * m21
        s11 = m11 + h1 * m21 + r_var
        det = s00 * s11 - s01 * s01
        i00 = s11 / det
        i01 = -s01 / det
        i11 = s00 / det
        y0 = zx - (self.x + l1 * c)
        y1 = zy - (self.y + l1 * sn)
        self.y0, self.y1 = y0, y1
        self.S00, self.S01, self.S11 = s00, s01, s11
        nis = y0 * (i00 * y0 + i01 * y1) + y1 * (i01 * y0 + i11 * y1)
        self.nis = nis
        if nis > gate:
            return False

        k00 = m00 * i00 + m01 * i01
        k01 = m00 * i01 + m01 * i11
        k10 = m10 * i00 + m11 * i01
        k11 = m10 * i01 + m11 * i11
        k20 = m20 * i00 + m21 * i01
        k21 = m20 * i01 + m21 * i11
        self.x += k00 * y0 + k01 * y1
        self.y += k10 * y0 + k11 * y1
        yaw += k20 * y0 + k21 * y1
        if yaw > _PI or yaw <= -_PI:
            yaw = _wrap(yaw)
        self.yaw = yaw

        # KS rows, then P − KMᵀ − MKᵀ + (KS)Kᵀ entry by entry.
        n00 = k00 * s00 + k01 * s01
        n01 = k00 * s01 + k01 * s11
        n10 = k10 * s00 + k11 * s01
        n11 = k10 * s01 + k11 * s11
        n20 = k20 * s00 + k21 * s01
        n21 = k20 * s01 + k21 * s11
        self.p00 = p00 + k00 * (n00 - 2.0 * m00) + k01 * (n01 - 2.0 * m01)
        self.p11 = p11 + k10 * (n10 - 2.0 * m10) + k11 * (n11 - 2.0 * m11)
        self.p22 = p22 + k20 * (n20 - 2.0 * m20) + k21 * (n21 - 2.0 * m21)
        self.p01 = p01 - k00 * m10 - k01 * m11 - m00 * k10 - m01 * k11 + n00 * k10 + n01 * k11
        self.p02 = p02 - k00 * m20 - k01 * m21 - m00 * k20 - m01 * k21 + n00 * k20 + n01 * k21
        self.p12 = p12 - k10 * m20 - k11 * m21 - m10 * k20 - m11 * k21 + n10 * k20 + n11 * k21
        return True

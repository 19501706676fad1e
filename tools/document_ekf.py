"""The research document's EKF, implemented faithfully: the baseline for benchmarks and
for ``tools/evaluate.py``.

What it keeps from the document (ITB de Labo, 2022), flaws included, because a
baseline must be the method as published:

- state [x east, y north, theta CCW from east], theta wrapped to [0, 2π);
- v = (vR + vL) / 2, ω = (vR − vL) / L2; ω == 0 exactly → straight line, else the
  pseudo band-pass (|ω| < 0.6 or |ω| > 2.36 rad/s → ω · 0.3) and the arc
  s_fwd = r sin(ω dt), s_str = r (1 − cos(ω dt)), r = v / ω, rotated by theta;
- Jacobians by forward differences (perturbation 1e-4);
- Q = diag((σ_odo dt)², (σ_odo dt)², (σ_odo / L2)²): the heading term is not
  multiplied by dt (the document's flaw: at 50 Hz, ~0.1 rad² per step);
- R = diag(σ_gps²); P = (I − K H) P; initial state from the first fix with theta 0,
  P = I;
- two sets (σ_gps, σ_odo): (5, 5) before and during calibration, (10, 0.1) after;
- modes 0 predict only, 1 predict + update, 2 collect at A, 3 collect at B,
  4 calibrate; A and B are means of the *filtered* positions, Δθ is the band-passed ω
  integrated from A to B, and theta_B = slope-and-sign(chord) + Δθ / 2 with the
  document's quadrant logic, which is off by π when B lies south of A
  (ΔN < 0): atan(ΔN/ΔE) + π only when the signs of ΔN and ΔE differ.

Where it deviates (each would make the baseline fail for reasons that are not the
method): the yaw row of the numerical Jacobian takes the wrapped difference (the
document's code differences the wrapped angle, so an angle near 2π gives a 2π / 1e-4
entry about once in 60 000 steps); the A/B samples are lists (the Python original
indexes a 10-slot buffer, the MATLAB one averages in unused zero slots); the antenna
offset L1 is in h(x) = [x + L1 cos θ, y + L1 sin θ] with its numerical Jacobian (the
document moves the fix instead; identical for its L1 = 0).

Run as a script on a raw log::

    python tools/document_ekf.py LOG --datum LAT LON ALT [--out poses.csv]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pyproj import Transformer

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from msd700d.messages import Frame

__all__ = ["DocTrack", "DocumentEkf", "LineParser", "run_document_ekf"]

_TWO_PI = 2 * math.pi


def _wrap_2pi(a: float) -> float:
    return a % _TWO_PI


def _wrap_pi(a: float) -> float:
    return math.pi - (math.pi - a) % _TWO_PI


class DocumentEkf:
    """The document's filter. Call :meth:`step` once per odometry sample."""

    def __init__(
        self,
        wheel_base: float = 0.325,
        gps_offset: float = 0.0,
        std_before: tuple[float, float] = (5.0, 5.0),
        std_after: tuple[float, float] = (10.0, 0.1),
        perturbation: float = 1e-4,
        band: tuple[float, float, float] | None = (0.6, 2.36, 0.3),
    ) -> None:
        """``std_*`` are (σ_gps m, σ_odo m/s); ``band`` (low, high, gain) or None."""
        self.L2 = wheel_base
        self.L1 = gps_offset
        self.std_before = std_before
        self.std_after = std_after
        self.d = perturbation
        self.band = band
        self.x: np.ndarray | None = None
        self.P = np.eye(3)
        self.status = 0  # 1 once calibrated: selects the second set of sigmas
        self.last = "point B"
        self.a_xy: list[tuple[float, float]] = []
        self.b_xy: list[tuple[float, float]] = []
        self.head_a = 0.0
        self.head_b = 0.0

    @property
    def calibrated(self) -> bool:
        return self.status == 1

    def _sigmas(self) -> tuple[float, float]:
        return self.std_after if self.status == 1 else self.std_before

    # --- the model ---

    def _local_motion(self, v: float, w: float, dt: float) -> tuple[float, float, float]:
        """(s_fwd, s_str, ω after the band-pass) as in the document's code."""
        if w == 0:
            return v * dt, 0.0, w
        if self.band is not None:
            low, high, gain = self.band
            if w * w < low * low or w * w > high * high:
                w = w * gain
        r = v / w
        return r * math.sin(dt * w), r * (1 - math.cos(dt * w)), w

    @staticmethod
    def _f(x: np.ndarray, s_fwd: float, s_str: float, dtheta: float) -> np.ndarray:
        c, s = math.cos(x[2]), math.sin(x[2])
        return np.array(
            [x[0] + s_fwd * c - s_str * s, x[1] + s_fwd * s + s_str * c, _wrap_2pi(x[2] + dtheta)]
        )

    def _h(self, x: np.ndarray) -> np.ndarray:
        return np.array([x[0] + self.L1 * math.cos(x[2]), x[1] + self.L1 * math.sin(x[2])])

    def _jacobian_f(self, x: np.ndarray, fx: np.ndarray, *args: float) -> np.ndarray:
        J = np.empty((3, 3))
        for j in range(3):
            xp = x.copy()
            xp[j] += self.d
            diff = self._f(xp, *args) - fx
            diff[2] = _wrap_pi(diff[2])  # deviation: see the module docstring
            J[:, j] = diff / self.d
        return J

    def _jacobian_h(self, x: np.ndarray, hx: np.ndarray) -> np.ndarray:
        J = np.empty((2, 3))
        for j in range(3):
            xp = x.copy()
            xp[j] += self.d
            J[:, j] = (self._h(xp) - hx) / self.d
        return J

    # --- one step ---

    def step(
        self,
        mode: int,
        v_left: float,
        v_right: float,
        dt: float,
        gps_xy: tuple[float, float] | None,
    ) -> np.ndarray | None:
        """One call of the document's ``filtering(mode, …)``; returns [x, y, theta] or
        None while there has been no fix to start from. Modes ≥ 1 need ``gps_xy``."""
        if mode not in (0, 1, 2, 3, 4):
            raise ValueError(f"mode must be 0..4, got {mode!r}")
        if mode != 0 and gps_xy is None:
            raise ValueError(f"mode {mode} needs a GPS position")
        if self.x is None:
            if gps_xy is None:
                return None
            self.x = np.array([gps_xy[0], gps_xy[1], 0.0])
        gps_std, odo_std = self._sigmas()

        v = (v_right + v_left) / 2
        s_fwd, s_str, w = self._local_motion(v, (v_right - v_left) / self.L2, dt)

        # Prediction.
        x = self.x
        x_prd = self._f(x, s_fwd, s_str, dt * w)
        F = self._jacobian_f(x, x_prd, s_fwd, s_str, dt * w)
        Q = np.diag([(odo_std * dt) ** 2, (odo_std * dt) ** 2, (odo_std / self.L2) ** 2])
        P_prd = F @ self.P @ F.T + Q

        if mode == 0:
            self.x, self.P = x_prd, P_prd
            if self.last == "point A":
                self.head_b += dt * w
            return self.x.copy()

        # Update.
        assert gps_xy is not None
        z = np.asarray(gps_xy, dtype=float)
        hx = self._h(x_prd)
        H = self._jacobian_h(x_prd, hx)
        R = np.diag([gps_std**2, gps_std**2])
        K = P_prd @ H.T @ np.linalg.inv(H @ P_prd @ H.T + R)
        self.x = x_prd + K @ (z - hx)
        self.P = (np.eye(3) - K @ H) @ P_prd

        # Heading calibration, in the document's order of tests.
        if mode == 1 and self.last == "point A":
            self.head_b += dt * w
        elif mode == 2:
            if self.last == "point B":
                self.a_xy = []
                self.last = "point A"
                self.status = 0
            self.a_xy.append((float(self.x[0]), float(self.x[1])))
            self.head_a = float(self.x[2])
            self.head_b = self.head_a
        elif mode == 3:
            if self.last == "point A":
                self.b_xy = []
                self.last = "point B"
            self.b_xy.append((float(self.x[0]), float(self.x[1])))
        elif mode == 4 and self.a_xy and self.b_xy:
            self.x[2] = self._calibrated_heading()
            self.status = 1
        return self.x.copy()

    def _calibrated_heading(self) -> float:
        ax, ay = np.mean(self.a_xy, axis=0)
        bx, by = np.mean(self.b_xy, axis=0)
        dx, dy = bx - ax, by - ay
        m = dy / dx if dx != 0 else math.copysign(math.inf, dy)
        dtheta = self.head_b - self.head_a
        if (dy > 0 and dx < 0) or (dy < 0 and dx > 0):
            return (dtheta + 2 * (math.pi + math.atan(m))) / 2
        return (dtheta + 2 * math.atan(m)) / 2


# --- a tiny line parser (a baseline tool need not share the daemon's decoders) ---


def _checksum_ok(line: bytes) -> bytes | None:
    """The body between ``$`` and ``*`` if the line is ``$body*hh`` with a good XOR."""
    if len(line) < 4 or line[:1] != b"$" or line[-3:-2] != b"*":
        return None
    body = line[1:-3]
    c = 0
    for b in body:
        c ^= b
    try:
        return body if int(line[-2:], 16) == c else None
    except ValueError:
        return None


def _nmea_angle(text: bytes, hemi: bytes, deg_digits: int) -> float:
    value = int(text[:deg_digits]) + float(text[deg_digits:]) / 60.0
    return -value if hemi in (b"S", b"W") else value


class LineParser:
    """``$ODOM`` → (t_ms, vL, vR); ``$..GGA`` with a fix → (lat, lon); else None."""

    @staticmethod
    def odom(line: bytes) -> tuple[int, float, float] | None:
        body = _checksum_ok(line)
        if body is None or not body.startswith(b"ODOM,"):
            return None
        try:
            _, t_ms, vl, vr = body.split(b",")
            out = int(t_ms), float(vl), float(vr)
        except ValueError:
            return None
        return out if math.isfinite(out[1]) and math.isfinite(out[2]) else None

    @staticmethod
    def gga(line: bytes) -> tuple[float, float] | None:
        body = _checksum_ok(line)
        if body is None or body[2:6] != b"GGA,":
            return None
        f = body.split(b",")
        try:
            if len(f) < 7 or int(f[6] or b"0") == 0 or not f[2] or not f[4]:
                return None
            return _nmea_angle(f[2], f[3], 2), _nmea_angle(f[4], f[5], 3)
        except ValueError:
            return None


@dataclass(frozen=True, eq=False)
class DocTrack:
    """The baseline's output, one row per odometry sample after the first fix: t
    (monotonic s), x, y (m east/north of the datum), yaw (rad CCW from east, wrapped to
    (−π, π]) and whether the filter was calibrated."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    calibrated: np.ndarray


def run_document_ekf(
    frames: Iterable[Frame],
    datum: tuple[float, float, float],
    *,
    wheel_base: float = 0.325,
    gps_offset: float = 0.0,
    ekf: DocumentEkf | None = None,
) -> DocTrack:
    """Drive the document's filter with a run's frames (a SimRun's ``frames`` or a raw
    log's), choosing the mode as the document's caller would: 2 / 3 with a fresh fix
    while at A / B (after the ``ctl`` steps a / b), 4 with the first fix after
    ``finish``, 1 with a fix otherwise, 0 without. dt comes from the controller's
    millisecond counter (wrap handled)."""
    lat0, lon0, h0 = datum
    to_enu = Transformer.from_pipeline(
        "+proj=pipeline +step +proj=cart +ellps=WGS84 +step +proj=topocentric "
        f"+ellps=WGS84 +lat_0={lat0!r} +lon_0={lon0!r} +h_0={h0!r}"
    ).transform
    f = ekf if ekf is not None else DocumentEkf(wheel_base=wheel_base, gps_offset=gps_offset)
    phase: str | None = None
    finish = False
    fix: tuple[float, float] | None = None
    prev_ms: int | None = None
    rows: list[tuple[float, float, float, float, bool]] = []
    for frame in frames:
        if frame.stream == "gps":
            ll = LineParser.gga(frame.payload)
            if ll is not None:
                e, n, _u = to_enu(ll[1], ll[0], h0)  # the document used the datum height
                fix = (e, n)
        elif frame.stream == "ctl":
            try:
                step = json.loads(frame.payload).get("step")
            except (ValueError, AttributeError):
                continue
            if step in ("a", "b"):
                phase = step
            elif step == "move":
                phase = None
            elif step == "finish":
                phase, finish = None, True
            elif step == "abort":
                phase, finish = None, False
        elif frame.stream == "odo":
            sample = LineParser.odom(frame.payload)
            if sample is None:
                continue
            t_ms, vl, vr = sample
            if prev_ms is None:
                prev_ms = t_ms
                continue
            dt = ((t_ms - prev_ms) % (1 << 32)) / 1000.0
            prev_ms = t_ms
            if fix is None:
                mode = 0
            elif finish:
                mode, finish = 4, False
            else:
                mode = {"a": 2, "b": 3}.get(phase or "", 1)
            state = f.step(mode, vl, vr, dt, fix)
            fix = None
            if state is not None:
                rows.append((frame.t, state[0], state[1], _wrap_pi(state[2]), f.calibrated))
    arr = np.array([r[:4] for r in rows]).reshape(-1, 4)
    return DocTrack(
        t=arr[:, 0],
        x=arr[:, 1],
        y=arr[:, 2],
        yaw=arr[:, 3],
        calibrated=np.array([r[4] for r in rows], dtype=bool),
    )


def main(argv: list[str] | None = None) -> int:
    from msd700d.recording.rawlog import read_log

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--datum", nargs=3, type=float, required=True, metavar=("LAT", "LON", "ALT"))
    ap.add_argument("--wheel-base", type=float, default=0.325)
    ap.add_argument("--gps-offset", type=float, default=0.0)
    ap.add_argument("--out", type=Path, help="CSV of t,x,y,yaw,calibrated (default stdout)")
    args = ap.parse_args(argv)
    track = run_document_ekf(
        read_log(args.log),
        tuple(args.datum),
        wheel_base=args.wheel_base,
        gps_offset=args.gps_offset,
    )
    data = np.column_stack([track.t, track.x, track.y, track.yaw, track.calibrated])
    out = args.out if args.out is not None else sys.stdout
    np.savetxt(
        out,
        data,
        fmt=["%.6f", "%.4f", "%.4f", "%.6f", "%d"],
        delimiter=",",
        header="t,x,y,yaw,calibrated",
        comments="",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Simulated devices: the motor controller's odometry lines and the GNSS receiver's
NMEA sentences, each with its receive time on the host's monotonic clock."""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np
from pyproj import Transformer

from msd700d.protocol import nmea_encode as ne
from msd700d.protocol.odom import encode_odom
from msd700d.sim.model import GpsModel, OdometryModel, RobotModel
from msd700d.sim.truth import SlipBursts, Truth, WheelProfile

__all__ = ["GpsFixes", "gps_lines", "odometry_lines"]

_U32 = 1 << 32
_SENTENCES = ("GGA", "RMC", "GST", "VTG", "ZDA")
# RMC's mode indicator (NMEA 2.3) for a GGA quality: differential, RTK fixed, RTK float.
_RMC_MODE = {2: "D", 4: "R", 5: "F"}

Lines = list[tuple[float, bytes]]


def odometry_lines(
    profile: WheelProfile,
    robot: RobotModel,
    odo: OdometryModel,
    duration: float,
    clock_start: float,
    rng: np.random.Generator,
) -> Lines:
    """One ``$ODOM`` line per controller period from run time 0 to ``duration``."""
    if odo.rate_hz <= 0:
        raise ValueError(f"odometry rate_hz must be positive, got {odo.rate_hz!r}")
    for fault in odo.faults:
        if fault.side not in ("left", "right") or fault.mode not in ("zero", "saturate"):
            raise ValueError(
                f"encoder fault {fault!r}: side must be left/right, mode zero/saturate"
            )
    period_ms = max(1, round(1000.0 / odo.rate_hz))
    period_s = period_ms / 1000.0
    host_period = period_s / (1.0 + odo.clock_ppm * 1e-6)
    phase = float(rng.uniform(0.0, host_period))
    k = np.arange(math.floor((duration - phase) / host_period) + 1)
    t = phase + k * host_period
    left_now, right_now = profile.distances(t)
    left_before, right_before = profile.distances(t - host_period)
    moved_left, moved_right = left_now - left_before, right_now - right_before
    # The controller counts pulses over its own period; a standing wheel counts none.
    scale = 1.0 + robot.scale_err
    v_left = moved_left / scale / period_s
    v_right = moved_right / scale / period_s
    if robot.wheel_asymmetry:
        v_left *= 1.0 - 0.5 * robot.wheel_asymmetry
        v_right *= 1.0 + 0.5 * robot.wheel_asymmetry
    v_left += np.where(moved_left != 0, rng.normal(0.0, odo.noise_mps, len(k)), 0.0)
    v_right += np.where(moved_right != 0, rng.normal(0.0, odo.noise_mps, len(k)), 0.0)
    if odo.yaw_rate_bias_rad_s:
        half = 0.5 * odo.yaw_rate_bias_rad_s * robot.wheel_base_m
        v_left -= half
        v_right += half
    for fault in odo.faults:
        broken = v_left if fault.side == "left" else v_right
        value = 0.0 if fault.mode == "zero" else fault.value_mps
        broken[(t >= fault.start_s) & (t < fault.end_s)] = value
    counter = (odo.counter_start_ms + k * period_ms) % _U32
    recv = t + odo.delay_s + rng.uniform(0.0, odo.jitter_s, len(k))
    recv = np.round(clock_start + np.maximum.accumulate(recv), 6)  # delivered in order
    return [
        (tr, encode_odom(c, vl, vr))
        for tr, c, vl, vr in zip(
            recv.tolist(), counter.tolist(), v_left.tolist(), v_right.tolist(), strict=True
        )
    ]


@dataclass(frozen=True, eq=False)
class GpsFixes:
    """The receiver's position fixes as sent (one row per epoch with a fix).

    ``t_epoch`` the fix's epoch and ``t_arrival`` the receive time of the epoch's first
    sentence, both on the host's monotonic clock; ``x``/``y`` the reported antenna
    position and ``x_true``/``y_true`` the true antenna position at the epoch, metres
    east/north of the datum; ``multipath`` marks epochs carrying a jump;
    ``float_solution`` epochs in an RTK float spell (:attr:`GpsModel.float_spells`).
    """

    t_epoch: np.ndarray
    t_arrival: np.ndarray
    x: np.ndarray
    y: np.ndarray
    x_true: np.ndarray
    y_true: np.ndarray
    multipath: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    float_solution: np.ndarray


def _epoch_times(start_utc: datetime, rate_hz: float, duration: float) -> tuple[np.ndarray, int]:
    """Run times of the epochs (whole multiples of the period in UTC) and the period."""
    if rate_hz <= 0:
        raise ValueError(f"gps rate_hz must be positive, got {rate_hz!r}")
    period_us = max(1000, round(1e6 / rate_hz / 1000) * 1000)
    midnight = start_utc.replace(hour=0, minute=0, second=0, microsecond=0)
    start_us = (start_utc - midnight) // timedelta(microseconds=1)
    first = -(-start_us // period_us) * period_us
    n = int((start_us + duration * 1e6 - first) // period_us) + 1
    run_us = first - start_us + np.arange(max(n, 0), dtype=np.int64) * period_us
    return run_us[run_us <= duration * 1e6] / 1e6, period_us


def _wander(n: int, dt: float, sigma: float, tau: float, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) first-order Gauss–Markov sequence, stationary from the first sample."""
    out = np.zeros((n, 3))
    if n == 0 or sigma <= 0 or tau <= 0:
        return out
    phi = math.exp(-dt / tau)
    drive = rng.normal(0.0, sigma * math.sqrt(1 - phi * phi), (n, 3))
    out[0] = rng.normal(0.0, sigma, 3)
    for i in range(1, n):
        out[i] = phi * out[i - 1] + drive[i]
    return out


def _in_windows(t: np.ndarray, windows: tuple[tuple[float, float], ...]) -> np.ndarray:
    inside = np.zeros(len(t), dtype=bool)
    for a, b in windows:
        inside |= (t >= a) & (t < b)
    return inside


def _multipath(gps: GpsModel, n: int, eligible: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) jump offsets: ``multipath_jumps`` non-overlapping runs of epochs."""
    out = np.zeros((n, 2))
    lo, hi = gps.multipath_epochs
    taken = ~eligible
    for _ in range(gps.multipath_jumps):
        for _attempt in range(100):
            length = int(rng.integers(lo, hi + 1))
            start = int(rng.integers(0, max(n - length, 1)))
            span = slice(start, start + length)
            # Keep a gap of a few epochs so each jump is its own event.
            guard = slice(max(start - 5, 0), start + length + 5)
            if start + length <= n and not taken[guard].any():
                size = rng.uniform(*gps.multipath_m)
                ang = rng.uniform(0, 2 * math.pi)
                out[span] = size * math.cos(ang), size * math.sin(ang)
                taken[span] = True
                break
    return out


def _satellites(n: int, dt: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A slowly changing satellite count and a plausible HDOP for it."""
    steps = np.where(rng.random(n) < dt / 40.0, rng.choice([-1, 1], n), 0)
    sats = np.empty(n, dtype=int)
    s = int(rng.integers(8, 13))
    for i in range(n):
        s = min(max(s + int(steps[i]), 6), 14)
        sats[i] = s
    hdop = np.clip(0.45 + 5.0 / sats + rng.normal(0.0, 0.02, n), 0.6, 3.0)
    return sats, np.round(hdop, 2)


def gps_lines(
    truth: Truth,
    profile: WheelProfile,
    robot: RobotModel,
    gps: GpsModel,
    datum: tuple[float, float, float],
    duration: float,
    clock_start: float,
    start_utc: datetime,
    multipath_after: float,
    rng: np.random.Generator,
    rng_multipath: np.random.Generator,
    slip: SlipBursts | None = None,
) -> tuple[Lines, GpsFixes]:
    """NMEA sentences for every epoch, and the fixes they carry (``slip``: the spells
    in which the robot turns less than its wheels, for the velocity)."""
    unknown = [s for s in gps.sentences if s not in _SENTENCES]
    if unknown:
        raise ValueError(f"unknown sentence types {unknown}; known: {_SENTENCES}")
    run_t, period_us = _epoch_times(start_utc, gps.rate_hz, duration)
    n, dt = len(run_t), period_us / 1e6
    mono = clock_start + run_t

    x, y, yaw = truth.at(mono)
    l1 = robot.gps_offset_m
    ant = np.stack([x + l1 * np.cos(yaw), y + l1 * np.sin(yaw)], axis=1)
    v_left, v_right = profile.speeds(run_t)
    v = (v_left + v_right) / 2
    w = (v_right - v_left) / (robot.skid_factor * robot.wheel_base_m)
    if slip is not None:
        w = w * slip.yaw_factor(run_t)
    vel = np.stack(
        [v * np.cos(yaw) - w * l1 * np.sin(yaw), v * np.sin(yaw) + w * l1 * np.cos(yaw)], axis=1
    )
    vel += rng.normal(0.0, gps.speed_sigma_mps, (n, 2))

    axis_sigma = np.array([1.0, 1.0, gps.vertical_factor])
    in_float = _in_windows(run_t, gps.float_spells)
    unit = rng.normal(0.0, 1.0, (n, 3))
    err = unit * gps.white_sigma_m * axis_sigma
    err += _wander(n, dt, gps.wander_sigma_m, gps.wander_tau_s, rng) * axis_sigma
    outage = _in_windows(run_t, gps.outages)
    jumps = _multipath(gps, n, (run_t >= multipath_after) & ~outage, rng_multipath)
    err[:, :2] += jumps
    sats, hdop = _satellites(n, dt, rng)
    sigma = np.full(n, math.hypot(gps.white_sigma_m, gps.wander_sigma_m))
    quality = np.full(n, gps.quality)
    if in_float.any():
        # Drawn after everything else, so a receiver without float spells keeps its draws.
        float_wander = _wander(n, dt, gps.float_wander_sigma_m, gps.float_wander_tau_s, rng)
        err[in_float] = (
            unit[in_float] * gps.float_white_sigma_m + float_wander[in_float]
        ) * axis_sigma + np.pad(jumps[in_float], ((0, 0), (0, 1)))
        sigma[in_float] = math.hypot(gps.float_white_sigma_m, gps.float_wander_sigma_m)
        quality[in_float] = 5

    meas_e, meas_n = ant[:, 0] + err[:, 0], ant[:, 1] + err[:, 1]
    lat0, lon0, h0 = datum
    to_geo = Transformer.from_pipeline(
        "+proj=pipeline +step +proj=cart +ellps=WGS84 +step +proj=topocentric "
        f"+ellps=WGS84 +lat_0={lat0!r} +lon_0={lon0!r} +h_0={h0!r}"
    )
    lon, lat, h = to_geo.transform(meas_e, meas_n, err[:, 2], direction="INVERSE")

    speed = np.hypot(vel[:, 0], vel[:, 1]).tolist()
    course = (np.degrees(np.arctan2(vel[:, 0], vel[:, 1])) % 360.0).tolist()
    alt_msl = (np.asarray(h) - gps.geoid_sep_m).tolist()
    lat_l, lon_l = np.asarray(lat).tolist(), np.asarray(lon).tolist()
    sats_l, hdop_l, out_l = sats.tolist(), hdop.tolist(), outage.tolist()
    sigma_l, quality_l = sigma.tolist(), quality.tolist()
    ready = (mono + gps.latency_s).tolist()

    lines: Lines = []
    arrivals = np.full(n, np.nan)
    free_at = -math.inf  # when the serial line has finished the previous sentence
    for i, run_s in enumerate(run_t.tolist()):
        if out_l[i] and gps.outage_mode == "silent":
            continue
        fix = not out_l[i]
        stamp = start_utc + timedelta(microseconds=round(run_s * 1e6))
        utc_s = stamp.hour * 3600 + stamp.minute * 60 + stamp.second + stamp.microsecond / 1e6
        date = (stamp.year, stamp.month, stamp.day)
        pos = (lat_l[i], lon_l[i]) if fix else (None, None)
        first = True
        for kind in gps.sentences:
            line = _sentence(
                kind,
                gps,
                utc_s,
                date,
                pos,
                fix,
                sats_l[i],
                hdop_l[i],
                alt_msl[i],
                speed[i],
                course[i],
                sigma_l[i],
                quality_l[i],
            )
            if line is None:
                continue
            tx = (len(line) + 2) * 10.0 / gps.baud
            t_recv = max(ready[i], free_at + tx) if first else free_at + tx
            free_at = t_recv
            if first:
                arrivals[i] = t_recv
                first = False
            lines.append((round(t_recv, 6), line))

    keep = ~outage
    fixes = GpsFixes(
        t_epoch=mono[keep],
        t_arrival=np.round(arrivals[keep], 6),
        x=meas_e[keep],
        y=meas_n[keep],
        x_true=ant[keep, 0],
        y_true=ant[keep, 1],
        multipath=np.any(jumps[keep] != 0, axis=1),
        lat=np.asarray(lat)[keep],
        lon=np.asarray(lon)[keep],
        float_solution=in_float[keep],
    )
    return lines, fixes


def _sentence(
    kind: str,
    gps: GpsModel,
    utc_s: float,
    date: tuple[int, int, int],
    pos: tuple[float | None, float | None],
    fix: bool,
    sats: int,
    hdop: float,
    alt_msl: float,
    speed: float,
    course: float,
    sigma: float,
    quality: int,
) -> bytes | None:
    talker = gps.talker
    lat, lon = pos
    if kind == "GGA":
        if not fix:
            return ne.gga(utc_s, None, None, 0, min(sats, 3), None, None, talker=talker)
        if quality == 1:
            return ne.gga(utc_s, lat, lon, 1, sats, hdop, alt_msl, gps.geoid_sep_m, talker=talker)
        # Corrected solutions carry the age of the corrections and the base station.
        return ne.gga(
            utc_s,
            lat,
            lon,
            quality,
            sats,
            hdop,
            alt_msl,
            gps.geoid_sep_m,
            dgps_age=1.0,
            dgps_station=0,
            talker=talker,
        )
    if kind == "RMC":
        if not fix:
            return ne.rmc(utc_s, date, None, None, None, None, valid=False, mode="N", talker=talker)
        mode = _RMC_MODE.get(quality, "A")
        return ne.rmc(utc_s, date, lat, lon, speed, course, mode=mode, talker=talker)
    if kind == "GST":
        if not fix:
            return None
        return ne.gst(
            utc_s,
            0.8 * sigma,
            sigma,
            sigma,
            0.0,
            sigma,
            sigma,
            sigma * gps.vertical_factor,
            talker=talker,
        )
    if kind == "VTG":
        if not fix:
            return ne.vtg(None, None, mode="N", talker=talker)
        return ne.vtg(course, speed, talker=talker)
    return ne.zda(utc_s, date, talker=talker)

"""Named scenarios: the evaluation's set, each a function of its seed.

The first ten presets are the nominal scenario with one thing changed, so a table across
presets with the same seed compares like with like (same route, same noise draws). The
rest are worlds the defaults were not chosen on: wheel asymmetry, slip, a yaw-rate bias,
a broken encoder, receivers unlike the default one (``slow_wander``, ``rtk``, and
``random``, which draws receiver and odometry afresh for every seed), and drives without
the A→B calibration manoeuvre (``nocal_*``, ``carpark``), which are scored from 60 s
after the first motion.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Literal

import numpy as np

from msd700d.sim.model import EncoderFault, Scenario

__all__ = [
    "PRESETS",
    "asymmetry",
    "broken_encoder",
    "carpark",
    "corrupted",
    "gga_only",
    "gga_outages",
    "latency",
    "measured_delay",
    "multipath",
    "nocal_gga_1hz",
    "nocal_gga_2_5hz",
    "nocal_rmc",
    "nocal_rmc_asym",
    "nominal",
    "outages",
    "preset",
    "random",
    "random_draw",
    "rtk",
    "skid_1_2",
    "skid_1_5",
    "skid_2_0",
    "slip",
    "slow_wander",
    "wheel_scale",
    "yaw_bias",
]

# The default route's calibration ends before ~75 s (15 s + at most 40 s + 15 s + ramps).
_AFTER_CALIBRATION_S = 80.0


def nominal(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """Consumer receiver at 1 Hz (white 1.2 m + wander 1.8 m, tau 30 s, 0.1 s latency),
    odometry at 50 Hz with 0.01 m/s noise, no skid, antenna over the axle."""
    return Scenario(name="nominal", seed=seed, duration_s=duration_s)


def _skid(name: str, factor: float, seed: int, duration_s: float) -> Scenario:
    sc = nominal(seed, duration_s)
    return replace(sc, name=name, robot=replace(sc.robot, skid_factor=factor))


def skid_1_2(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """Effective track 1.2 × the wheel spacing."""
    return _skid("skid_1_2", 1.2, seed, duration_s)


def skid_1_5(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """Effective track 1.5 × the wheel spacing."""
    return _skid("skid_1_5", 1.5, seed, duration_s)


def outage_windows(seed: int, duration_s: float, count: int = 2) -> tuple[tuple[float, float], ...]:
    """``count`` outages of 20–40 s after the calibration, at least 30 s apart, drawn
    from ``seed`` (independently of the run's other random parts)."""
    rng = np.random.default_rng([seed, 0x0A7A6E])
    windows: list[tuple[float, float]] = []
    start = _AFTER_CALIBRATION_S
    for k in range(count):
        length = float(rng.uniform(20.0, 40.0))
        room = duration_s - start - length - (count - k - 1) * 70.0 - 10.0
        if room <= 0:
            raise ValueError(f"duration_s={duration_s} is too short for {count} outages")
        a = start + float(rng.uniform(0.0, min(room, 60.0)))
        windows.append((round(a, 3), round(a + length, 3)))
        start = a + length + 30.0
    return tuple(windows)


def outages(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """Two GPS outages of 20–40 s (no sentences at all during them)."""
    sc = nominal(seed, duration_s)
    gps = replace(sc.gps, outages=outage_windows(seed, duration_s))
    return replace(sc, name="outages", gps=gps)


def multipath(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """Jumps of 15–40 m lasting 1–4 epochs, one per ~40 s after the calibration."""
    sc = nominal(seed, duration_s)
    jumps = max(1, int((duration_s - _AFTER_CALIBRATION_S) // 40))
    return replace(sc, name="multipath", gps=replace(sc.gps, multipath_jumps=jumps))


def latency(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """Antenna 0.35 m ahead of the axle, fixes 0.35 s late, 5 Hz with GST, 115200 baud;
    the operator configures the antenna offset and ``gps.delay_s = 0.35``."""
    sc = nominal(seed, duration_s)
    gps = replace(sc.gps, rate_hz=5.0, latency_s=0.35, baud=115200, sentences=("GGA", "RMC", "GST"))
    robot = replace(sc.robot, gps_offset_m=0.35)
    return replace(sc, name="latency", gps=gps, robot=robot, operator=(("gps", "delay_s", 0.35),))


def corrupted(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """2 % of the gps and odo lines damaged; the controller's ms counter wraps past
    2**32 at about 60 % of the run."""
    sc = nominal(seed, duration_s)
    wrap_at_ms = int(duration_s * 0.6 * 1000)
    odo = replace(sc.odo, counter_start_ms=(1 << 32) - wrap_at_ms)
    return replace(sc, name="corrupted", corrupt_fraction=0.02, odo=odo)


def wheel_scale(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """The nominal run on wheels 6 % smaller than configured (worn tyres, a wrong
    radius): the robot goes 1.06 × as far as its odometry says."""
    sc = nominal(seed, duration_s)
    return replace(sc, name="wheel_scale", robot=replace(sc.robot, scale_err=0.06))


def _gga_only(sc: Scenario, name: str) -> Scenario:
    return replace(sc, name=name, gps=replace(sc.gps, sentences=("GGA",)))


def gga_only(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """The nominal run from a receiver that sends GGA alone: no course over ground, so
    the heading is kept by the fixes (and their chords) only."""
    return _gga_only(nominal(seed, duration_s), "gga_only")


def gga_outages(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """The outages run from a GGA-only receiver."""
    return _gga_only(outages(seed, duration_s), "gga_outages")


def _draws(seed: int, stream: int) -> np.random.Generator:
    """A generator of its own for a preset's per-seed choices, apart from the run's."""
    return np.random.default_rng([seed, stream])


def _sign(seed: int) -> float:
    return float(_draws(seed, 0x5167).choice([-1.0, 1.0]))


def measured_delay(latency_s: float, baud: int) -> float:
    """The ``gps.delay_s`` an operator measures (docs/accuracy.md, "Measuring
    gps.delay_s"): from the epoch to the arrival of its first sentence, which in this
    simulator is ``latency_s`` itself (:class:`GpsModel`: the first sentence arrives
    ``latency_s`` after the epoch; only the later ones wait for the line). Adding the
    sentence's serial time on top, as this did, told the filter the fixes were ~7 ms
    (115200 baud) to 83 ms (9600) older than they were: at the centimetre a lead of
    half a centimetre along the track. ``baud`` is kept for the callers."""
    del baud
    return round(latency_s, 3)


def asymmetry(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """The nominal run on wheels whose left/right readings differ by 2 % (the sign drawn
    from the seed): driving straight at 0.7 m/s the odometry says it turns 2.5 °/s, and
    the A→B drive looks like an arc of ~70° to it."""
    sc = nominal(seed, duration_s)
    robot = replace(sc.robot, wheel_asymmetry=0.02 * _sign(seed))
    return replace(sc, name="asymmetry", robot=robot)


def skid_2_0(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """Effective track 2 × the wheel spacing (a wide-track skid-steer on grip)."""
    return _skid("skid_2_0", 2.0, seed, duration_s)


def slip(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """Skid 1.5 and slip bursts in half the turns: for 0.5–2 s the robot turns 20–60 %
    less than its wheels say (the tracks slide), unseen by the odometry."""
    sc = _skid("slip", 1.5, seed, duration_s)
    return replace(sc, robot=replace(sc.robot, slip_probability=0.5))


def yaw_bias(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """A controller whose readings say the robot turns 0.01 rad/s (0.57 °/s) more
    counter-clockwise than it does, standing still included (a broken sensor)."""
    sc = nominal(seed, duration_s)
    odo = replace(sc.odo, yaw_rate_bias_rad_s=0.01 * _sign(seed))
    return replace(sc, name="yaw_bias", odo=odo)


def broken_encoder(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """One side of the odometry (drawn from the seed) fails for 30–60 s after the
    calibration: it reads zero (even seeds) or saturates at 2 m/s (odd seeds)."""
    sc = nominal(seed, duration_s)
    rng = _draws(seed, 0xB0E7)
    side: Literal["left", "right"] = "left" if rng.random() < 0.5 else "right"
    mode: Literal["zero", "saturate"] = "zero" if seed % 2 == 0 else "saturate"
    length = float(rng.uniform(30.0, 60.0))
    start = _AFTER_CALIBRATION_S + float(rng.uniform(10.0, max(duration_s - 160.0, 10.0)))
    fault = EncoderFault(round(start, 3), round(start + length, 3), side, mode, 2.0)
    return replace(sc, name="broken_encoder", odo=replace(sc.odo, faults=(fault,)))


def slow_wander(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """A receiver far from the defaults: white 0.3 m, a strong slow wander of 2.5 m with
    τ 120 s (most of its error is a slowly moving offset)."""
    sc = nominal(seed, duration_s)
    gps = replace(sc.gps, white_sigma_m=0.3, wander_sigma_m=2.5, wander_tau_s=120.0)
    return replace(sc, name="slow_wander", gps=gps)


def _float_spells(seed: int, duration_s: float) -> tuple[tuple[float, float], ...]:
    """Two spells of 20–40 s after the calibration, one if the run is too short for two."""
    for count in (2, 1):
        try:
            return outage_windows(seed, duration_s, count)
        except ValueError:
            continue
    return ()


def rtk(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """An RTK receiver (ZED-F9P class) at 5 Hz: GGA + RMC + GST, 115200 baud; fixed
    solution (quality 4) with 1–2 cm white noise and a 5 mm wander (τ 60 s), GST sigmas
    honest; two float spells of 20–40 s (quality 5, 8 cm white + 25 cm wander, τ 20 s);
    latency 30–80 ms, antenna 0.3 m ahead of the axle, both configured; RMC speed from
    Doppler to 2 cm/s."""
    sc = nominal(seed, duration_s)
    rng = _draws(seed, 0x27C)
    latency_s = round(float(rng.uniform(0.03, 0.08)), 3)
    gps = replace(
        sc.gps,
        rate_hz=5.0,
        baud=115200,
        sentences=("GGA", "RMC", "GST"),
        quality=4,
        white_sigma_m=round(float(rng.uniform(0.01, 0.02)), 4),
        wander_sigma_m=0.005,
        wander_tau_s=60.0,
        latency_s=latency_s,
        speed_sigma_mps=0.02,
        float_spells=_float_spells(seed, duration_s),
        float_white_sigma_m=0.08,
        float_wander_sigma_m=0.25,
        float_wander_tau_s=20.0,
    )
    return replace(
        sc,
        name="rtk",
        gps=gps,
        robot=replace(sc.robot, gps_offset_m=0.3),
        operator=(("gps", "delay_s", measured_delay(latency_s, 115200)),),
    )


def random_draw(seed: int, duration_s: float = 300.0) -> Scenario:
    """The nominal run with the receiver and the odometry drawn for this seed:

    receiver white 0.3–2.5 m, wander 0.5–3 m with τ 10–150 s (log-uniform), latency
    0–0.4 s, GGA or GGA + RMC at 1, 2, 2.5 or 5 Hz (9600 baud at 1 Hz, else 115200);
    wheels: left/right asymmetry ±4 %, scale ±5 %, skid 1.0–2.0, encoder noise
    0.005–0.02 m/s, slip bursts in up to half the turns; antenna 0–0.4 m ahead.
    The operator configures what can be measured with a tape and a clock: the antenna
    offset and ``gps.delay_s`` (:func:`measured_delay`); nothing about the noise.
    """
    sc = nominal(seed, duration_s)
    rng = _draws(seed, 0xDA7A)
    rate = float(rng.choice([1.0, 2.0, 2.5, 5.0]))
    baud = 9600 if rate == 1.0 else 115200
    sentences = ("GGA",) if rng.random() < 0.5 else ("GGA", "RMC")
    latency_s = round(float(rng.uniform(0.0, 0.4)), 3)
    gps = replace(
        sc.gps,
        rate_hz=rate,
        baud=baud,
        sentences=sentences,
        white_sigma_m=round(float(rng.uniform(0.3, 2.5)), 3),
        wander_sigma_m=round(float(rng.uniform(0.5, 3.0)), 3),
        wander_tau_s=round(float(math.exp(rng.uniform(math.log(10.0), math.log(150.0)))), 1),
        latency_s=latency_s,
    )
    robot = replace(
        sc.robot,
        wheel_asymmetry=round(float(rng.uniform(-0.04, 0.04)), 4),
        scale_err=round(float(rng.uniform(-0.05, 0.05)), 4),
        skid_factor=round(float(rng.uniform(1.0, 2.0)), 3),
        slip_probability=round(float(rng.uniform(0.0, 0.5)), 3),
        gps_offset_m=round(float(rng.uniform(0.0, 0.4)), 3),
    )
    odo = replace(sc.odo, noise_mps=round(float(rng.uniform(0.005, 0.02)), 4))
    operator = (("gps", "delay_s", measured_delay(latency_s, baud)),)
    return replace(sc, name="random", gps=gps, robot=robot, odo=odo, operator=operator)


def random(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """See :func:`random_draw`: receiver and odometry drawn afresh for every seed."""
    return random_draw(seed, duration_s)


def _nocal(sc: Scenario, name: str) -> Scenario:
    """No A→B manoeuvre and no calibration commands: a 10 s stop, then the drive."""
    return replace(sc, name=name, prelude=False, calibrate=False)


def nocal_gga_1hz(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """No calibration manoeuvre; the nominal robot with a GGA-only 1 Hz receiver."""
    return _nocal(_gga_only(nominal(seed, duration_s), "gga_only"), "nocal_gga_1hz")


def nocal_gga_2_5hz(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """No calibration manoeuvre; GGA only at 2.5 Hz (an SBAS receiver), 38400 baud."""
    sc = _gga_only(nominal(seed, duration_s), "gga_only")
    return _nocal(replace(sc, gps=replace(sc.gps, rate_hz=2.5, baud=38400)), "nocal_gga_2_5hz")


def nocal_rmc(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """No calibration manoeuvre; the nominal GGA + RMC receiver (a course over ground)."""
    return _nocal(nominal(seed, duration_s), "nocal_rmc")


def nocal_rmc_asym(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """``nocal_rmc`` on a robot with 1.5 % wheel asymmetry and skid 1.3."""
    sc = nocal_rmc(seed, duration_s)
    robot = replace(sc.robot, wheel_asymmetry=0.015 * _sign(seed), skid_factor=1.3)
    return replace(sc, name="nocal_rmc_asym", robot=robot)


def carpark(seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """The twin of a real wide-track log: no calibration manoeuvre, a curvy drive round a
    car park (mostly arcs, straights of 2–6 s), skid 1.6, 1 % wheel asymmetry, a GGA-only
    2.5 Hz SBAS receiver at 38400 baud."""
    sc = nocal_gga_2_5hz(seed, duration_s)
    robot = replace(sc.robot, skid_factor=1.6, wheel_asymmetry=0.01 * _sign(seed))
    return replace(sc, name="carpark", robot=robot, route_style="curvy")


PRESETS: dict[str, Callable[[int, float], Scenario]] = {
    "nominal": nominal,
    "skid_1_2": skid_1_2,
    "skid_1_5": skid_1_5,
    "outages": outages,
    "multipath": multipath,
    "latency": latency,
    "corrupted": corrupted,
    "wheel_scale": wheel_scale,
    "gga_only": gga_only,
    "gga_outages": gga_outages,
    "asymmetry": asymmetry,
    "skid_2_0": skid_2_0,
    "slip": slip,
    "yaw_bias": yaw_bias,
    "broken_encoder": broken_encoder,
    "slow_wander": slow_wander,
    "rtk": rtk,
    "random": random,
    "nocal_gga_1hz": nocal_gga_1hz,
    "nocal_gga_2_5hz": nocal_gga_2_5hz,
    "nocal_rmc": nocal_rmc,
    "nocal_rmc_asym": nocal_rmc_asym,
    "carpark": carpark,
}

# The presets the defaults were chosen on (the accuracy tables' rows), and the worlds
# they were not chosen on.
BASE_PRESETS = tuple(PRESETS)[:10]
WORLD_PRESETS = tuple(PRESETS)[10:]


def preset(name: str, seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """The preset called ``name`` (one of :data:`PRESETS`)."""
    try:
        make = PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(PRESETS)}") from None
    return make(seed, duration_s)

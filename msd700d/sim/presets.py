"""Named scenarios: the evaluation's set (issue 5), each a function of its seed.

Every preset is the nominal scenario with one thing changed, so a table across presets
with the same seed compares like with like (same route, same noise draws).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from msd700d.sim.model import Scenario

__all__ = [
    "PRESETS",
    "corrupted",
    "gga_only",
    "gga_outages",
    "latency",
    "multipath",
    "nominal",
    "outages",
    "preset",
    "skid_1_2",
    "skid_1_5",
    "wheel_scale",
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
    """Antenna 0.35 m ahead of the axle, fixes 0.35 s late, 5 Hz with GST, 115200 baud."""
    sc = nominal(seed, duration_s)
    gps = replace(sc.gps, rate_hz=5.0, latency_s=0.35, baud=115200, sentences=("GGA", "RMC", "GST"))
    robot = replace(sc.robot, gps_offset_m=0.35)
    return replace(sc, name="latency", gps=gps, robot=robot)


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
}


def preset(name: str, seed: int = 0, duration_s: float = 300.0) -> Scenario:
    """The preset called ``name`` (one of :data:`PRESETS`)."""
    try:
        make = PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(PRESETS)}") from None
    return make(seed, duration_s)

"""Routes as lists of :class:`Segment`: builders for the usual manoeuvres and the
default seeded route (calibration prelude + random tail).

Builders take commanded values in the controller's terms (it believes the track is
``wheel_base``); with skid the robot then turns less than commanded, as a real one does.
"""

from __future__ import annotations

import math

import numpy as np

from msd700d.sim.model import Segment

__all__ = [
    "arc",
    "calibration_prelude",
    "default_route",
    "route_duration",
    "spin",
    "stop",
    "straight",
]


def stop(duration: float) -> Segment:
    return Segment("stop", duration, 0.0, 0.0)


def straight(
    duration: float, speed: float, yaw_rate: float = 0.0, wheel_base: float = 0.325
) -> Segment:
    """Drive at ``speed``; a small commanded ``yaw_rate`` (rad/s) makes the slight arc
    a real controller drives when asked to go straight."""
    dv = yaw_rate * wheel_base / 2
    return Segment("straight", duration, speed - dv, speed + dv)


def arc(speed: float, radius: float, angle: float, wheel_base: float = 0.325) -> Segment:
    """Turn by ``angle`` rad (positive CCW) on a commanded ``radius`` at ``speed``."""
    w = math.copysign(speed / radius, angle)
    dv = w * wheel_base / 2
    return Segment("arc", abs(angle) / abs(w), speed - dv, speed + dv)


def spin(angle: float, wheel_speed: float, wheel_base: float = 0.325) -> Segment:
    """Turn in place by ``angle`` rad (positive CCW), wheels at ±``wheel_speed``."""
    w = 2 * wheel_speed / wheel_base
    s = math.copysign(wheel_speed, angle)
    return Segment("spin", abs(angle) / w, -s, s)


def route_duration(route: tuple[Segment, ...] | list[Segment]) -> float:
    return float(sum(s.duration for s in route))


def calibration_prelude(rng: np.random.Generator, wheel_base: float = 0.325) -> list[Segment]:
    """Stop at A (15 s), ~20 m on a slight arc (2–10° in total), stop at B (15 s)."""
    speed = float(rng.uniform(0.5, 0.8))
    dur = 20.0 / speed
    turn = math.radians(float(rng.uniform(2.0, 10.0))) * float(rng.choice([-1.0, 1.0]))
    return [stop(15.0), straight(dur, speed, turn / dur, wheel_base), stop(15.0)]


def _spin_or_stop(kind: str, sign: float, rng: np.random.Generator, wheel_base: float) -> Segment:
    if kind == "spin":
        angle = sign * math.radians(float(rng.uniform(45.0, 180.0)))
        return spin(angle, float(rng.uniform(0.1, 0.45)), wheel_base)
    return stop(float(rng.uniform(2.0, 10.0)))


def _tail_segment(rng: np.random.Generator, wheel_base: float) -> Segment:
    kind = rng.choice(["straight", "arc", "spin", "stop"], p=[0.35, 0.3, 0.15, 0.2])
    sign = float(rng.choice([-1.0, 1.0]))
    if kind == "straight":
        speed = float(rng.uniform(0.5, 1.0))
        wobble = math.radians(float(rng.uniform(-0.5, 0.5)))  # rad/s of slight curvature
        return straight(float(rng.uniform(5.0, 20.0)), speed, wobble, wheel_base)
    if kind == "arc":
        angle = sign * math.radians(float(rng.uniform(30.0, 180.0)))
        return arc(float(rng.uniform(0.4, 0.8)), float(rng.uniform(2.0, 12.0)), angle, wheel_base)
    return _spin_or_stop(kind, sign, rng, wheel_base)


def _curvy_segment(rng: np.random.Generator, wheel_base: float) -> Segment:
    """A drive round a car park: mostly arcs of 3–15 m radius, short straights between
    them (too short for a chord), the odd stop and spin."""
    kind = rng.choice(["straight", "arc", "spin", "stop"], p=[0.3, 0.55, 0.05, 0.1])
    sign = float(rng.choice([-1.0, 1.0]))
    if kind == "straight":
        speed = float(rng.uniform(0.5, 1.0))
        wobble = math.radians(float(rng.uniform(-1.0, 1.0)))
        return straight(float(rng.uniform(2.0, 6.0)), speed, wobble, wheel_base)
    if kind == "arc":
        angle = sign * math.radians(float(rng.uniform(20.0, 120.0)))
        return arc(float(rng.uniform(0.5, 1.0)), float(rng.uniform(3.0, 15.0)), angle, wheel_base)
    return _spin_or_stop(kind, sign, rng, wheel_base)


def default_route(
    rng: np.random.Generator,
    duration: float,
    wheel_base: float = 0.325,
    *,
    prelude: bool = True,
    style: str = "mixed",
) -> tuple[Segment, ...]:
    """The calibration prelude (or, without ``prelude``, a 10 s stop for the first fix),
    then random manoeuvres until ``duration`` (the last segment may run past it; the
    simulation stops at ``duration``); ``style`` "curvy" draws mostly arcs."""
    route = calibration_prelude(rng, wheel_base) if prelude else [stop(10.0)]
    draw = _curvy_segment if style == "curvy" else _tail_segment
    total = route_duration(route)
    while total < duration:
        seg = draw(rng, wheel_base)
        route.append(seg)
        total += seg.duration
    return tuple(route)

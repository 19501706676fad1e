"""``simulate(scenario) -> SimRun``: frames as the daemon would receive them, with the
ground truth they came from.

Deterministic: every random part draws from its own child of ``SeedSequence(seed)``, so
the same scenario gives identical frames, and two scenarios that differ in one respect
(say the skid factor) share the route and all other noise.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from msd700d.messages import Frame, Stream
from msd700d.sim.corrupt import corrupt_lines
from msd700d.sim.model import Scenario, Segment
from msd700d.sim.route import default_route
from msd700d.sim.sensors import GpsFixes, gps_lines, odometry_lines
from msd700d.sim.truth import SlipBursts, Truth, WheelProfile, integrate

__all__ = ["SimRun", "calibration_times", "simulate"]


@dataclass(frozen=True, eq=False)
class SimRun:
    """The result of a simulation.

    ``frames``: every ``gps``, ``odo`` and ``ctl`` frame in receive-time order (stable:
    equal times keep gps, odo, ctl order). ``truth``: the axle centre's pose at 100 Hz.
    ``fixes``: the GNSS fixes as reported (antenna, with their true positions).
    ``corrupted``: (receive time, stream, kind) of every damaged line.
    ``calibration``: the monotonic time of each ``ctl`` step sent (a, move, b, finish).
    ``first_motion_t``: the monotonic time the wheels first move. ``slip``: the spells
    in which the robot turned less than its wheels (None: no slip modelled).
    """

    scenario: Scenario
    route: tuple[Segment, ...]
    start_yaw: float
    frames: list[Frame]
    truth: Truth
    fixes: GpsFixes
    corrupted: tuple[tuple[float, Stream, str], ...]
    calibration: dict[str, float]
    first_motion_t: float
    slip: SlipBursts | None = None

    @property
    def datum(self) -> tuple[float, float, float]:
        return self.scenario.datum

    def datum_section(self) -> dict[str, float]:
        """The ``[datum]`` table an operator writes for this run (lat, lon, alt)."""
        lat, lon, alt = self.scenario.datum
        return {"lat": lat, "lon": lon, "alt": alt}

    def stream(self, name: Stream) -> list[Frame]:
        return [f for f in self.frames if f.stream == name]

    def truth_at(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, yaw) of the axle centre at monotonic time(s) ``t``."""
        return self.truth.at(t)


def calibration_times(
    route: tuple[Segment, ...], accel: float, first_fix_run_t: float
) -> dict[str, float] | None:
    """Run times at which an operator sends a, move, b, finish, or None when the route
    does not start stop → drive → stop."""
    if len(route) < 3 or route[0].kind != "stop" or route[2].kind != "stop":
        return None
    if route[1].kind not in ("straight", "arc"):
        return None
    a_stop, drive, b_stop = route[0], route[1], route[2]
    t_a = max(1.0, first_fix_run_t + 0.5)
    if t_a > a_stop.duration - 2.0:
        return None
    b_start = a_stop.duration + drive.duration
    settle = max(abs(drive.v_left), abs(drive.v_right)) / accel  # ramp down to standstill
    t_b = b_start + settle + 1.0
    t_finish = b_start + b_stop.duration - 1.0
    if t_finish <= t_b + 2.0:
        return None
    return {"a": t_a, "move": a_stop.duration, "b": t_b, "finish": t_finish}


def slip_bursts(sc: Scenario, route: tuple[Segment, ...]) -> SlipBursts | None:
    """The slip spells of ``route`` (:attr:`RobotModel.slip_probability`), from a stream
    of their own so the rest of the run is the same with and without them."""
    r = sc.robot
    if r.slip_probability <= 0:
        return None
    rng = np.random.default_rng([sc.seed, 0x5119])
    starts, ends, fractions = [], [], []
    t = 0.0
    for seg in route:
        if seg.kind in ("arc", "spin") and rng.random() < r.slip_probability:
            length = min(float(rng.uniform(*r.slip_duration_s)), seg.duration)
            a = t + float(rng.uniform(0.0, seg.duration - length))
            starts.append(a)
            ends.append(a + length)
            fractions.append(float(rng.uniform(*r.slip_fraction)))
        t += seg.duration
    return SlipBursts(np.array(starts), np.array(ends), np.array(fractions))


def first_motion(route: tuple[Segment, ...]) -> float:
    """Run time at which the wheels first move (the route's end if they never do)."""
    t = 0.0
    for seg in route:
        if seg.v_left or seg.v_right:
            return t
        t += seg.duration
    return t


def _ctl_payload(step: str) -> bytes:
    return json.dumps({"cmd": "calibrate", "step": step}).encode()


def simulate(scenario: Scenario) -> SimRun:
    """Run ``scenario`` and return its frames and ground truth."""
    sc = scenario
    if sc.duration_s <= 0:
        raise ValueError(f"duration_s must be positive, got {sc.duration_s!r}")
    # Multipath has a stream of its own, so a run and its jump-free twin (the same scenario
    # with multipath_jumps = 0) share every other error: the jumps' effect is measurable.
    rng_route, rng_odo, rng_gps, rng_gps_damage, rng_odo_damage, rng_multipath = (
        np.random.default_rng(s) for s in np.random.SeedSequence(sc.seed).spawn(6)
    )
    start_yaw = (
        float(rng_route.uniform(-math.pi, math.pi)) if sc.start_yaw is None else sc.start_yaw
    )
    route = sc.route
    if route is None:
        route = default_route(
            rng_route,
            sc.duration_s,
            sc.robot.wheel_base_m,
            prelude=sc.prelude,
            style=sc.route_style,
        )
    profile = WheelProfile(route, sc.robot.accel_mps2)
    slip = slip_bursts(sc, route)
    truth = integrate(
        profile, sc.robot, sc.duration_s, sc.start_xy, start_yaw, sc.clock_start_s, slip
    )

    # The first fix's time decides when the operator can press "a"; multipath waits for
    # the end of the calibration, so the calibration itself is not a lottery.
    period = 1.0 / sc.gps.rate_hz
    first_fix = period + sc.gps.latency_s
    cal = calibration_times(route, sc.robot.accel_mps2, first_fix) if sc.calibrate else None
    calibration_end = route[0].duration + route[1].duration + route[2].duration if cal else 10.0

    odo = odometry_lines(profile, sc.robot, sc.odo, sc.duration_s, sc.clock_start_s, rng_odo)
    gps, fixes = gps_lines(
        truth,
        profile,
        sc.robot,
        sc.gps,
        sc.datum,
        sc.duration_s,
        sc.clock_start_s,
        sc.start_utc,
        calibration_end,
        rng_gps,
        rng_multipath,
        slip,
    )
    gps, gps_bad = corrupt_lines(gps, sc.corrupt_fraction, rng_gps_damage)
    odo, odo_bad = corrupt_lines(odo, sc.corrupt_fraction, rng_odo_damage)

    frames = [Frame(t, "gps", p) for t, p in gps] + [Frame(t, "odo", p) for t, p in odo]
    calibration: dict[str, float] = {}
    if cal:
        for step, run_t in cal.items():
            t = round(float(sc.clock_start_s + run_t), 6)
            calibration[step] = t
            frames.append(Frame(t, "ctl", _ctl_payload(step)))
    frames.sort(key=lambda f: f.t)  # stable: ties keep gps, odo, ctl order
    corrupted: list[tuple[float, Stream, str]] = [(t, "gps", k) for t, k in gps_bad]
    corrupted += [(t, "odo", k) for t, k in odo_bad]
    corrupted.sort()
    return SimRun(
        scenario=sc,
        route=route,
        start_yaw=start_yaw,
        frames=frames,
        truth=truth,
        fixes=fixes,
        corrupted=tuple(corrupted),
        calibration=calibration,
        first_motion_t=sc.clock_start_s + first_motion(route),
        slip=slip,
    )

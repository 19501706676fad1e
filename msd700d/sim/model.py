"""What a simulated run is made of: the route, the robot, the sensors, the scenario.

All values are plain frozen dataclasses so a scenario can be built, compared, printed
and varied with :func:`dataclasses.replace`. Units are SI (metres, seconds, radians)
unless a name says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Literal

SegmentKind = Literal["stop", "straight", "arc", "spin"]
RouteStyle = Literal["mixed", "curvy"]

# Bandung, as the brief's default datum; alt is the ellipsoidal height in metres.
BANDUNG = (-6.8915, 107.6107, 768.0)


@dataclass(frozen=True, slots=True)
class Segment:
    """One piece of the route: the commanded wheel ground speeds (m/s) held for
    ``duration`` seconds. ``kind`` is descriptive (plots, calibration timing); the motion
    follows from the speeds alone. The wheels reach a new command through a ramp limited
    by :attr:`RobotModel.accel_mps2`, as a motor controller does."""

    kind: SegmentKind
    duration: float
    v_left: float
    v_right: float


@dataclass(frozen=True, slots=True)
class RobotModel:
    """The true robot.

    ``wheel_base_m`` is L2 (the document's 0.325 m). The true yaw rate is
    (vR − vL) / (skid_factor · L2): a skid-steer's effective track is wider than its
    wheel spacing, so odometry computed with L2 overestimates the yaw rate.
    ``scale_err``: true ground speed = measured wheel speed · (1 + scale_err).
    ``gps_offset_m`` is L1, the antenna's distance ahead of the axle centre.

    ``wheel_asymmetry`` a: the two sides' wheel radii differ (a softer tyre, a worn
    track), so the encoders read the right wheel (1 + a/2) and the left (1 − a/2) times
    its true ground speed (on top of ``scale_err``). Driving straight at v, the odometry
    then says the robot turns at v·a / ``wheel_base_m`` (positive a: counter-clockwise).

    Slip bursts: each arc or spin of the route, with probability ``slip_probability``,
    has one burst of ``slip_duration_s`` (uniform range) at a random point inside it
    during which the tracks slide and the robot turns only (1 − s) as fast as its
    wheels say, s drawn from ``slip_fraction``. The odometry does not see it.
    """

    wheel_base_m: float = 0.325
    skid_factor: float = 1.0
    scale_err: float = 0.0
    accel_mps2: float = 0.8
    gps_offset_m: float = 0.0
    wheel_asymmetry: float = 0.0
    slip_probability: float = 0.0
    slip_fraction: tuple[float, float] = (0.2, 0.6)
    slip_duration_s: tuple[float, float] = (0.5, 2.0)


@dataclass(frozen=True, slots=True)
class EncoderFault:
    """One side of the odometry broken from ``start_s`` to ``end_s`` (run time): it
    reads ``zero`` (a cut encoder wire), or ``saturate``s at ``value_mps`` whatever the
    wheel does (a counter stuck at full scale)."""

    start_s: float
    end_s: float
    side: Literal["left", "right"] = "left"
    mode: Literal["zero", "saturate"] = "zero"
    value_mps: float = 2.0


@dataclass(frozen=True, slots=True)
class OdometryModel:
    """The motor controller's ``$ODOM`` stream.

    Each sample reports the mean wheel speed over the last period (encoder pulses
    counted since the previous sample), divided by (1 + scale_err), plus white noise of
    ``noise_mps`` per wheel while that wheel moves (a standing wheel counts no pulses).
    The period is ``round(1000 / rate_hz)`` ms on the controller's clock, which runs
    ``clock_ppm`` fast against the host's; its counter starts at ``counter_start_ms``
    (uint32, wraps). A line reaches the host ``delay_s`` + U(0, ``jitter_s``) after the
    sample.
    """

    rate_hz: float = 50.0
    noise_mps: float = 0.01
    counter_start_ms: int = 0
    clock_ppm: float = 20.0
    delay_s: float = 0.004
    jitter_s: float = 0.001
    yaw_rate_bias_rad_s: float = 0.0
    faults: tuple[EncoderFault, ...] = ()


@dataclass(frozen=True, slots=True)
class GpsModel:
    """The GNSS receiver.

    Horizontal error per axis = white N(0, ``white_sigma_m``) + a first-order
    Gauss–Markov wander (stationary sigma ``wander_sigma_m``, time constant
    ``wander_tau_s``) + multipath jumps; vertical errors are ``vertical_factor`` times
    larger. Epochs fall on whole multiples of the period in UTC. The first sentence of
    an epoch arrives ``latency_s`` after the epoch; each further sentence follows after
    its transmission time at ``baud`` (10 bits per character).

    ``outages``: (start, end) seconds of run time without a fix; ``outage_mode``
    "silent" sends nothing then, "nofix" sends GGA quality 0 / RMC status V.
    ``multipath_jumps``: how many jumps of ``multipath_m`` metres (uniform range, random
    direction) lasting ``multipath_epochs`` epochs (inclusive range) are placed after
    the calibration. ``sentences``: the order of sentences per epoch, from GGA, RMC,
    GST, VTG, ZDA. GST reports the configured total sigma (the receiver's own estimate,
    so it does not know about multipath).

    ``quality`` is the GGA fix quality of a normal fix (1 GPS, 2 DGPS, 4 RTK fixed).
    ``float_spells``: (start, end) seconds of run time in which an RTK receiver has lost
    its fixed solution and reports RTK float (quality 5, RMC mode ``F``) with the float
    error model ``float_white_sigma_m`` + a Gauss–Markov wander of ``float_wander_sigma_m``
    and ``float_wander_tau_s`` (each regime's wander runs all the time; the fix shows the
    one in force). GST then reports the float regime's sigma: the receiver knows which
    solution it has.
    """

    rate_hz: float = 1.0
    white_sigma_m: float = 1.2
    wander_sigma_m: float = 1.8
    wander_tau_s: float = 30.0
    vertical_factor: float = 1.5
    latency_s: float = 0.1
    baud: int = 9600
    outages: tuple[tuple[float, float], ...] = ()
    outage_mode: Literal["silent", "nofix"] = "silent"
    multipath_jumps: int = 0
    multipath_m: tuple[float, float] = (15.0, 40.0)
    multipath_epochs: tuple[int, int] = (1, 4)
    sentences: tuple[str, ...] = ("GGA", "RMC")
    talker: str = "GP"
    speed_sigma_mps: float = 0.05
    # Illustrative ellipsoid-minus-geoid separation written in GGA (not a surveyed value).
    geoid_sep_m: float = 25.0
    quality: int = 1
    float_spells: tuple[tuple[float, float], ...] = ()
    float_white_sigma_m: float = 0.1
    float_wander_sigma_m: float = 0.3
    float_wander_tau_s: float = 20.0


@dataclass(frozen=True, slots=True)
class Scenario:
    """A complete, seeded description of one run.

    ``route`` None means the default: a calibration prelude (stop at A ~15 s, ~20 m on a
    slight arc, stop at B ~15 s) and then a random tail of straights, arcs, spins and
    stops drawn from ``seed`` until ``duration_s``; with ``prelude`` false a 10 s stop
    replaces the calibration prelude, and ``route_style`` "curvy" draws a tail of
    mostly arcs with short straights (a drive round a car park). When the route starts
    stop, drive, stop and ``calibrate`` is true, the run carries the operator's ``ctl``
    commands a → move → b → finish. ``start_yaw`` None draws the initial heading from
    the seed. ``clock_start_s`` is the host's monotonic time at run time 0;
    ``start_utc`` the UTC at run time 0. ``corrupt_fraction`` of the gps and odo lines
    are damaged. ``operator`` holds the config keys an operator of this robot would
    write (``(section, key, value)``, e.g. a measured ``gps.delay_s``), beyond the datum
    and ``robot.gps_offset_m``, which follow from the scenario itself.
    """

    name: str = "nominal"
    seed: int = 0
    duration_s: float = 300.0
    datum: tuple[float, float, float] = BANDUNG
    start_xy: tuple[float, float] = (0.0, 0.0)
    start_yaw: float | None = None
    route: tuple[Segment, ...] | None = None
    robot: RobotModel = field(default_factory=RobotModel)
    odo: OdometryModel = field(default_factory=OdometryModel)
    gps: GpsModel = field(default_factory=GpsModel)
    corrupt_fraction: float = 0.0
    calibrate: bool = True
    clock_start_s: float = 1000.0
    start_utc: datetime = datetime(2024, 3, 14, 3, 0, 0, 370000, tzinfo=UTC)
    prelude: bool = True
    route_style: RouteStyle = "mixed"
    operator: tuple[tuple[str, str, float | int | str | bool], ...] = ()

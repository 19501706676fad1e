"""What the estimator's parts share: the state, declared once with its types.

``Estimator`` (``fusion.estimator``) is put together from parts, each a mixin over this
class in a module of its own: the fixes (``fusion.fixes``), the aiding measurements
(``fusion.aiding``), heading trust (``fusion.heading_trust``), what it learns and the
bounds it reports (``fusion.learning``), the control commands
(``fusion.estimator_commands``) and the status (``fusion.estimator_status``). The state
is assigned in ``Estimator.__init__``; the methods one part calls in another are declared
here too, so each part type-checks on its own.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Any

from ..config import Config
from ..messages import GpsFix, Pose
from .augmented import AugmentedNoise
from .augmented import PyAugmentedEkf as Filter  # the static type of either core
from .autocal import AutoCalibration
from .calibration import Calibration
from .chord import Chord, ChordTracker
from .consistency import NisMonitor
from .fix_watch import FixWatch
from .geodesy import LocalFrame
from .heading_watch import HeadingWatch
from .history import Event, History
from .odometry_check import StandstillTurn
from .receiver_model import ReceiverModel
from .rtk_heading import RtkRetrust
from .scale_regressor import ScaleRegressor
from .spin_turn import SpinTurn
from .track_fit import TrackFit
from .wheel_health import FixVelocity, Pivot, WheelHealth
from .yaw_gsf import MotionYaw

# Heading variances (rad²) above which it counts as lost, and below which as found again.
LOST_YAW_VAR = math.radians(20.0) ** 2
FOUND_YAW_VAR = math.radians(8.0) ** 2


def gps_regime(quality: int | None) -> int:
    """A fix's receiver regime: 4 RTK fixed, 5 RTK float, 1 any other GGA quality."""
    return quality if quality in (4, 5) else 1


class EstimatorState:
    cfg: Config
    ekf: Filter
    history: History
    frame: LocalFrame | None
    stats: Counter[str]
    initialised: bool
    calibrated: bool
    # Noise sets: before and after the heading calibration, and on the fixes alone.
    _noise_before: AugmentedNoise
    _noise_after: AugmentedNoise
    _noise_rtk: AugmentedNoise  # while the fixes are RTK fixed
    _noise_fallback: AugmentedNoise
    _bp: tuple[float, float, float] | None  # yaw-rate band-pass (low, high, gain)
    _l2: float  # wheel base, m
    # The scales' start (value, sigma): the config's, or an earlier run's (start_from).
    _k0: tuple[float, float]
    _c0: tuple[float, float]
    _a0: tuple[float, float]
    _bounded: list[tuple[str, int, float, float]]  # (name, index, low, high)
    # The same with the (low, high) edges of arriving on and of leaving a bound.
    _bounded_edges: list[tuple[str, int, float, float, tuple[float, float], tuple[float, float]]]
    at_bound: set[str]
    standstill: StandstillTurn
    warnings: list[tuple[str, dict[str, Any]]]  # for the daemon's log
    _apply: Callable[[Event, bool], Any]
    last_fix_t: float | None
    last_fix: GpsFix | None
    last_pose: Pose | None
    _last_odo_t: float | None
    _gst: tuple[float, float] | None  # (t, per-axis sigma m) of the latest GST
    _gst_by_regime: dict[int, float]  # the last GST sigma per regime (gps_regime)
    _regime_q: int | None  # the last used fix's regime (4, 5 or 1)
    _rejects: int
    _reject_since: float | None
    _last_course_t: float | None
    chords: ChordTracker
    track_fit: TrackFit | None  # the odometry's scales from the fix track (no course)
    _chords_were_live: bool
    _chords_wanted: bool  # heading aiding on, and chords or the yaw estimator to feed
    _course_recent_s: float
    watch: HeadingWatch
    motion_yaw: MotionYaw | None
    heading_events: list[str]  # the latest few, for status and the log
    heading_events_total: int
    implied_asymmetry: tuple[float, float | None] | None
    odometry_turn_distrusted: bool
    rtk_retrust: RtkRetrust
    _course_opened: bool  # the asymmetry was widened at the first course
    receiver: ReceiverModel
    fix_nis: NisMonitor
    fix_watch: FixWatch
    _fix_nis: float
    wheels: WheelHealth
    fix_velocity: FixVelocity
    pivot: Pivot
    _held_turn: float  # rad of odometry turn held back while a side stands
    scale_regressor: ScaleRegressor
    spin: SpinTurn  # the turn of a spin in place, and whether one came since the course
    _wheels_were_ok: bool
    _heading_lost: bool
    cal: Calibration
    auto: AutoCalibration

    # Called across the parts.
    _noise_now: Callable[[], AugmentedNoise]
    _new_calibration: Callable[[], None]
    _initialise: Callable[[float, float, float, float], None]
    fix_sigma: Callable[[GpsFix], tuple[float, str]]
    _course_recent: Callable[[float], bool]
    _chords_live: Callable[[float], bool]
    _chord: Callable[[float, Chord], None]
    _watch: Callable[[str, bool, float], str | None]
    _reset_heading: Callable[[float, str, str, float, float], None]
    _watch_lateral: Callable[[float], None]
    _retrust_on_rtk: Callable[[float, int, bool], None]
    _heading_event: Callable[[str], None]
    _watch_fix: Callable[
        [float, float, float, float, float, float, tuple[tuple[float, float], tuple[float, float]]],
        None,
    ]
    _motion_yaw: Callable[[bool, float, float, float, float, float], None]
    _track_fit: Callable[[float, float, float, float, float], None]
    _seed_asymmetry: Callable[[float, float | None], None]
    _open_asymmetry: Callable[..., None]
    _mark_calibrated: Callable[[], None]
    _cal_status: Callable[[], dict[str, Any]]
    status: Callable[[], dict[str, Any]]
    _fuse_at: Callable[[float, str, tuple[Any, ...], str], bool | None]

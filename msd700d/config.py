"""Configuration: frozen dataclasses, loaded from TOML and validated.

Every key is declared once, here, with its unit, default and meaning; the documented
``config/msd700d.toml`` is rendered from these declarations (``render_toml``) and a test
keeps the two identical. The defaults work without a file. Errors name the key, the bad
value and what was expected; unknown keys are errors (a typo must not silently fall back
to a default on a robot).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import stat
import textwrap
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints


class ConfigError(ValueError):
    """A configuration value is wrong; the message names the key, value and expectation."""


def _key(
    default: Any, doc: str, unit: str = "", check: Callable[[Any], str | None] | None = None
) -> Any:
    meta = {"doc": doc, "unit": unit, "check": check}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


def _positive(v: Any) -> str | None:
    return None if v > 0 else "a number > 0"


def _non_negative(v: Any) -> str | None:
    return None if v >= 0 else "a number >= 0"


def _unit_interval(v: Any) -> str | None:
    return None if 0 <= v <= 1 else "a number from 0 to 1"


def _latitude(v: Any) -> str | None:
    return None if -90 <= v <= 90 else "a latitude in degrees from -90 to 90"


def _longitude(v: Any) -> str | None:
    return None if -180 <= v <= 180 else "a longitude in degrees from -180 to 180"


def _baud(v: Any) -> str | None:
    if v == "auto" or (isinstance(v, int) and not isinstance(v, bool) and v > 0):
        return None
    return 'a baud rate (a positive integer) or "auto"'


def _host_port(v: Any) -> str | None:
    for item in v:
        host, sep, port = item.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            return f'a list of "host:port" strings (bad item {item!r})'
    return None


def _foxglove(v: Any) -> str | None:
    if v == "":
        return None
    bad = _host_port([v])
    if bad is not None:
        return '"" (off) or a "host:port" string'
    import importlib.util

    # The name "foxglove" on PyPI is also an unrelated tool: look for the SDK's core.
    try:
        found = importlib.util.find_spec("foxglove._foxglove_py") is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        return "\"\" here: the Foxglove SDK is not installed (pip install 'msd700d[foxglove]')"
    return None


def _caster(v: Any) -> str | None:
    return None if not v or _host_port([v]) is None else 'empty, or "host:port"'


def _mountpoint(v: Any) -> str | None:
    if all(c.isascii() and c.isprintable() and c not in " /?#%" for c in v):
        return None
    return "a mountpoint name without spaces, '/', '?', '#' or '%'"


def _ntrip_version(v: Any) -> str | None:
    return None if v in (1, 2) else "1 or 2"


# -- sections -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotConfig:
    """Geometry of the robot."""

    wheel_base_m: float = _key(
        0.325,
        "Distance between the left and right wheels (L2 in the research document).",
        "m",
        _positive,
    )
    gps_offset_m: float = _key(
        0.0,
        "GPS antenna position ahead of the axle centre (L1); negative = behind.",
        "m",
    )


@dataclass(frozen=True)
class DatumConfig:
    """Origin of the local east/north frame. Absent: the first valid fix becomes the datum."""

    lat: float | None = _key(None, "Datum latitude (WGS84).", "deg", _latitude)
    lon: float | None = _key(None, "Datum longitude (WGS84).", "deg", _longitude)
    alt: float | None = _key(None, "Datum height above the ellipsoid (absent: 0).", "m")


@dataclass(frozen=True)
class FilterConfig:
    """The estimator."""

    process_noise: Literal["wheel", "document"] = _key(
        "wheel",
        '"wheel": Q from per-wheel speed noise propagated through the arc motion, '
        'growing with dt. "document": the research document\'s fixed Q (its heading '
        "term does not scale with dt; kept for comparison).",
    )
    initial_heading_deg: float = _key(
        0.0,
        "Heading assumed at start, clockwise from true north, until calibrated.",
        "deg",
    )
    initial_heading_sigma_deg: float = _key(
        100.0,
        "1-sigma of the initial heading (large: it is a guess).",
        "deg",
        _positive,
    )
    max_dt_s: float = _key(
        0.5,
        "Longest odometry step integrated; a longer gap re-anchors time without moving.",
        "s",
        _positive,
    )
    yaw_rate_scale: float = _key(
        1.0,
        "Initial yaw-rate scale k (true yaw rate = k x odometry yaw rate; the effective "
        "track is wheel_base_m / k). Learnt online from GPS position and course.",
        "",
        _positive,
    )
    yaw_rate_scale_sigma: float = _key(
        0.25,
        "1-sigma of the initial yaw-rate scale (skid makes k 0.5..1 on a skid-steer); "
        "0 = fixed, not learnt.",
        "",
        _non_negative,
    )
    yaw_rate_scale_density: float = _key(
        1e-6,
        "Random walk of the yaw-rate scale (ground and load change it slowly).",
        "1/s",
        _non_negative,
    )
    speed_scale_sigma: float = _key(
        0.04,
        "1-sigma of the initial odometry speed scale (true speed = c x wheel speed: a "
        "wheel radius or tyre wear off); 0 = fixed at 1, not learnt. Learnt mostly from "
        "the speed over ground (heading_aiding.speed_enabled), which the position's wander "
        "does not disturb; a 10 % scale error then costs nothing measurable "
        "(docs/accuracy.md).",
        "",
        _non_negative,
    )
    speed_scale_density: float = _key(
        1e-7,
        "Random walk of the speed scale.",
        "1/s",
        _non_negative,
    )
    wheel_asymmetry_sigma: float = _key(
        0.005,
        "1-sigma of the initial left/right wheel asymmetry a (the right wheel reads "
        "1 + a/2, the left 1 - a/2 times its true speed, so the odometry's yaw rate is off "
        "by a x speed / wheel_base_m: a 2 % asymmetry reads a straight at 0.7 m/s as a "
        "2.5 deg/s turn). Learnt online from the course, chords and fixes; 0 = fixed at 0, "
        "not learnt.",
        "",
        _non_negative,
    )
    wheel_asymmetry_course_sigma: float = _key(
        0.02,
        "1-sigma the wheel asymmetry is widened to (if still below) when the first course "
        "over ground is fused: a course sees it within a straight, and a tight start then "
        "makes the yaw-rate scale absorb the odometry's false turn. 0 = not widened.",
        "",
        _non_negative,
    )
    wheel_asymmetry_density: float = _key(
        1e-8,
        "Random walk of the wheel asymmetry (tyre wear and pressure change it slowly).",
        "1/s",
        _non_negative,
    )
    wheel_asymmetry_max: float = _key(
        0.06,
        "Physical bound of |wheel asymmetry|: beyond it the odometry is broken, not "
        "miscalibrated. An estimate on the bound is held there and reported (status "
        "at_bound, a warning, counter bound_hit:wheel_asymmetry), as are the yaw-rate and "
        "speed scales on theirs (0.2..1.5, 0.5..1.5).",
        "",
        _positive,
    )
    spin_turn_sigma_frac: float = _key(
        0.2,
        "1-sigma of a turn in place (a spin: the robot turns about a point between its "
        "tracks) as a fraction of the turn, on top of the noise set's: a skid-steer's "
        "tracks slide in a spin, and nothing observes the heading while it stands, so "
        "the heading's sigma must say what the spin may have got wrong for the first "
        "course after it to correct it at once rather than be gated out "
        '(docs/accuracy.md, "Spins"). 0 = off.',
        "",
        _non_negative,
    )
    learned_state_file: str = _key(
        "auto",
        "Where the daemon keeps what it learnt about the robot (the yaw-rate and speed "
        "scales, the wheel asymmetry) across restarts, so the first turn after a restart "
        'does not relearn the skid: a path; "auto" = learned.json in the systemd '
        'StateDirectory when run as the service, else none; "" = off. Replay and sim '
        "never use it.",
    )
    history_s: float = _key(
        2.0,
        "State and odometry history kept to fuse late measurements at their own time "
        "(rewind and re-predict). Must exceed gps.delay_s plus one GPS period, since the "
        "course of an epoch is known only when the epoch closes.",
        "s",
        _positive,
    )


@dataclass(frozen=True)
class NoiseConfig:
    """One set of standard deviations (the document keeps two: before/after calibration)."""

    gps_sigma_m: float = _key(
        2.5,
        "GPS position error, 1-sigma per axis. Above the receiver's white noise on purpose: "
        "its error wanders over tens of seconds, so consecutive fixes are not independent.",
        "m",
        _positive,
    )
    wheel_sigma_mps: float = _key(
        0.003,
        "Wheel speed error averaged over 1 s, constant part, per wheel.",
        "m/s",
        _non_negative,
    )
    wheel_sigma_frac: float = _key(
        0.005, "Wheel speed error, part proportional to the wheel's speed.", "", _non_negative
    )
    yaw_rate_density: float = _key(
        1e-5,
        "Extra yaw-rate noise: variance growth of the heading per second.",
        "rad^2/s",
        _non_negative,
    )
    yaw_rate_frac: float = _key(
        0.03,
        "Yaw-rate error proportional to the odometry yaw rate (skid in turns), 1-s averaged; "
        "the systematic part of skid is the filter's yaw-rate scale, this is what varies.",
        "",
        _non_negative,
    )
    document_sigma: float = _key(
        0.1,
        'Odometry sigma of the document\'s Q (used when process_noise = "document").',
        "m/s",
        _positive,
    )


def _noise_before() -> NoiseConfig:
    # Before calibration the heading is a guess: trust GPS, distrust odometry (document).
    return NoiseConfig(
        gps_sigma_m=0.8,
        wheel_sigma_mps=0.1,
        wheel_sigma_frac=0.2,
        yaw_rate_density=0.01,
        yaw_rate_frac=0.3,
        document_sigma=1.0,
    )


def _noise_rtk() -> NoiseConfig:
    # RTK fixed fixes (and the course at RTK precision) learn the scales and see the
    # heading within seconds, so the heading's process noise can come down to near the wheels'
    # own (the simulated 0.01 m/s per 50 Hz sample is 0.0014 m/s averaged over 1 s).
    # The speed-proportional part 0.001 (not 0.002) once straights no longer move the
    # unlearnt k: rtk heading 0.52 -> 0.51 deg (7000-7011), 0.56 -> 0.55 (5000-5011),
    # 0.56 -> 0.54 (8100-8111; worst 0.98 -> 0.89), docs/rtk.md.
    return NoiseConfig(
        wheel_sigma_mps=0.001,
        wheel_sigma_frac=0.001,
        yaw_rate_density=1e-6,
        yaw_rate_frac=0.01,
    )


@dataclass(frozen=True)
class NoiseSets:
    """Noise sets: ``before`` until the heading is calibrated, ``after``, ``rtk`` on RTK fixed."""

    before: NoiseConfig = field(default_factory=_noise_before)
    after: NoiseConfig = field(default_factory=NoiseConfig)
    rtk: NoiseConfig = field(default_factory=_noise_rtk)


@dataclass(frozen=True)
class BandpassConfig:
    """The document's pseudo band-pass on the odometry yaw rate ω."""

    enabled: bool = _key(
        False,
        "Apply it. Off by default: on the simulated evaluation it raises the heading error "
        "from ~2° to ~13° (it scales gentle real turns by 0.3 too; the learnt yaw-rate "
        "scale handles skid); see docs/accuracy.md.",
    )
    low_rad_s: float = _key(0.6, "|ω| below this is scaled by gain.", "rad/s", _non_negative)
    high_rad_s: float = _key(2.36, "|ω| above this is scaled by gain.", "rad/s", _positive)
    gain: float = _key(0.3, "Scale applied outside the band.", "", _unit_interval)


@dataclass(frozen=True)
class CalibrationConfig:
    """A→B heading calibration."""

    min_fixes: int = _key(5, "Fixes needed at A and at B.", "", _positive)
    min_baseline_m: float = _key(5.0, "Shortest accepted distance A→B.", "m", _positive)
    dyaw_sigma_frac: float = _key(
        0.1,
        "1-sigma of the odometry turn A→B as a fraction of the turn.",
        "",
        _non_negative,
    )
    set_heading_sigma_deg: float = _key(
        3.0,
        "1-sigma given to a heading set by hand (set_heading).",
        "deg",
        _positive,
    )
    auto_stop_speed_mps: float = _key(
        0.02,
        "calibrate auto: both wheels slower than this = standing.",
        "m/s",
        _positive,
    )
    auto_stop_s: float = _key(
        2.0,
        "calibrate auto: standing this long is a stop (A or B).",
        "s",
        _positive,
    )
    auto_max_turn_deg: float = _key(
        30.0,
        "calibrate auto: a drive A->B turning more than this is not used.",
        "deg",
        _positive,
    )
    asymmetry_sigma: float = _key(
        0.02,
        "Prior 1-sigma of the left/right wheel scale difference (a fraction of the speed; "
        "tyres and tracks differ by up to ~4 %); what it can turn the odometry by over "
        "the baseline enters the turn's sigma.",
        "",
        _non_negative,
    )
    max_sigma_deg: float = _key(
        15.0,
        "When the odometry's turn A->B disagrees with the fix track's, the track's is used; "
        "a result less certain than this is refused instead.",
        "deg",
        _positive,
    )
    calibrated_sigma_deg: float = _key(
        10.0,
        "The heading counts as calibrated (poses say calibrated, noise.after is used) once "
        "its 1-sigma is below this, however it got there: the A->B manoeuvre, set_heading, "
        "the course, chords or the yaw estimator (an A->B baseline of 20 m gives ~7 deg).",
        "deg",
        _positive,
    )


@dataclass(frozen=True)
class HeadingAidingConfig:
    """Heading from GPS motion: the course over ground (RMC/VTG) while driving straight."""

    enabled: bool = _key(True, "Fuse the course over ground as a heading measurement.")
    min_speed_mps: float = _key(
        0.3,
        "Slowest GPS and odometry speed at which the course is used (it is noise at rest).",
        "m/s",
        _positive,
    )
    max_yaw_rate_rad_s: float = _key(
        0.15,
        "Largest odometry yaw rate at which the course is used while the turn rate "
        "changes (straight driving; any turn up to turn_max_yaw_rate_rad_s, a steady one "
        "up to rtk_max_yaw_rate_rad_s for RTK epochs).",
        "rad/s",
        _positive,
    )
    rtk_max_yaw_rate_rad_s: float = _key(
        0.5,
        "max_yaw_rate_rad_s for epochs with an RTK fix (GGA quality 4 or 5), on a steady "
        "turn (its rate since the epoch within max_yaw_rate_rad_s of the 0.2 s before): "
        "with the scales learnt from centimetre fixes, the lever arm's sideways angle "
        "in a turn is known to a fraction of the course's noise, and without a course "
        "a turn in a float spell lost 2-3 deg (docs/rtk.md).",
        "rad/s",
        _positive,
    )
    turn_max_yaw_rate_rad_s: float = _key(
        0.3,
        "max_yaw_rate_rad_s for other epochs, on any turn up to this rate (with the "
        "antenna off the axle its rate since the epoch too), the lever arm's sideways "
        "angle taken out at the learnt k as on straights: a robot that stops, spins and drives "
        "off on an arc (a spin that slipped, the first spin before the skid is known) "
        "otherwise has no course to set its heading right until the next straight "
        "(docs/accuracy.md). Set it to max_yaw_rate_rad_s for straights only.",
        "rad/s",
        _positive,
    )
    spin_exit_course_ratio: float = _key(
        1.5,
        "A course outside min_speed_mps (by the odometry; the receiver's speed must "
        "still reach it, the odometry's half of it) and the yaw-rate limits above, up to "
        "spin_exit_max_yaw_rate_rad_s, is fused while the heading's sigma is at least "
        "this many times the course's, its sigma widened by the turn (rate times "
        "spin_exit_timing_s, and the yaw-rate scale's uncertainty over the turn since "
        "the epoch and the lever arm's angle): a robot driving off from a spin whose "
        "turn is not known yet is still turning and slow at the first epoch that sees "
        "it move, and the next one comes a GPS period later (docs/accuracy.md, "
        '"Spins"). 0 = never.',
        "",
        _non_negative,
    )
    spin_exit_max_yaw_rate_rad_s: float = _key(
        1.5,
        "Largest odometry yaw rate of a course fused by spin_exit_course_ratio.",
        "rad/s",
        _positive,
    )
    spin_exit_timing_s: float = _key(
        0.1,
        "1-sigma of when a course fused by spin_exit_course_ratio was measured (the "
        "receiver's velocity filtering and the fix's stamp): its sigma grows by the "
        "yaw rate times this.",
        "s",
        _non_negative,
    )
    speed_sigma_mps: float = _key(
        0.1,
        "1-sigma of the receiver's velocity per axis; the course sigma is "
        "atan(speed_sigma / speed), and it is the speed over ground's sigma.",
        "m/s",
        _positive,
    )
    rtk_speed_sigma_mps: float = _key(
        0.05,
        "speed_sigma_mps for epochs with an RTK fix (GGA quality 4 or 5): a dual-band "
        "RTK receiver's Doppler velocity is better than a consumer one's (the simulated "
        "ZED-F9P's is 0.02 m/s; 0.1 put 0.2 deg into the heading RMSE, docs/rtk.md). "
        "Like speed_sigma_mps above the receiver's own figure on purpose: the odometry's "
        "heading noise is above the wheels' too.",
        "m/s",
        _positive,
    )
    rtk_float_course_sigma_mps: float = _key(
        0.03,
        "The velocity sigma (per axis) the course of an RTK float epoch (GGA quality 5) "
        "is believed to (rtk_speed_sigma_mps for fixed ones and for the speed): in a "
        "float spell the course alone holds the heading (the fixes wander by decimetres), "
        "and the Doppler velocity does not float with the position. With [noise.rtk] in "
        "the spells too: heading 0.537 -> 0.521 deg on the rtk preset (seeds 8000-8111), "
        "either alone worse (docs/accuracy.md).",
        "m/s",
        _positive,
    )
    rtk_fix_heading_max_sigma_deg: float = _key(
        10.0,
        "RTK fixed fixes (GGA quality 4) correct the heading, through its correlation "
        "with the position, while the heading's 1-sigma is below this, even while the "
        "course is fused (other fixes then only move the position and the wander: their "
        "slow error would be read as a heading error). Centimetre fixes 5 times a second "
        "say as much about the heading as the course does. Never while both wheels "
        "stand: the fixes then cannot tell the heading, only the lever arm's guess of "
        "it; nor before a turn has shown the yaw-rate scale (they moved it on a "
        "straight). Above it (a heading not yet known) the EKF's linearisation would "
        "settle on a wrong heading. 0: never.",
        "deg",
        _non_negative,
    )
    speed_enabled: bool = _key(
        True,
        "Fuse the speed over ground (RMC/VTG, from Doppler: free of the position's "
        "wander) as a measurement of the odometry's speed scale, while that is learnt "
        "(filter.speed_scale_sigma > 0).",
    )
    sigma_floor_deg: float = _key(
        1.0, "Smallest course (or chord) sigma believed.", "deg", _positive
    )
    gate_nis: float = _key(
        16.0,
        "Innovation gate for the course, the chord and the compass (16 = 4 sigma).",
        "",
        _positive,
    )
    course_recent_s: float = _key(
        120.0,
        "While a course was fused within this long, fixes correct position and GPS wander "
        "but not the heading (their slow error would be read as a heading error); "
        "without course, fixes keep observing the heading through the motion.",
        "s",
        _positive,
    )
    reject_limit: int = _key(
        5,
        "After this many consecutive rejected courses the heading is reset to the course.",
        "",
        _positive,
    )
    chord_enabled: bool = _key(
        True,
        "For receivers that send no course (GGA only, or an empty RMC course): fuse the "
        "direction of the chord between two fixes on a straight drive as a heading "
        "measurement. Not used while a course was fused within course_recent_s.",
    )
    chord_min_length_m: float = _key(
        6.0,
        "Shortest chord used (antenna travel between the two fixes, by odometry). Its "
        "sigma is ~sqrt(2) x the fixes' white sigma / length, so a chord must be several "
        "fix sigmas long to mean anything.",
        "m",
        _positive,
    )
    chord_max_span_s: float = _key(
        60.0,
        "Longest time between a chord's two fixes (the receiver's wander cancels less "
        "the further apart they are).",
        "s",
        _positive,
    )
    chord_fuse_ratio: float = _key(
        3.0,
        "A chord is fused only while the filter knows the heading this many times worse "
        "than the chord does (its sigma); otherwise it only checks the heading (a refused "
        "chord counts towards chord_reject_limit). A chord is made of fixes the filter "
        "has fused already: fused again it counts them twice and makes the heading "
        "over-confident, while with the heading unknown the fixes' linearised update "
        "cannot draw out what the chord can.",
        "",
        _positive,
    )
    chord_reject_limit: int = _key(
        2,
        "After this many consecutive rejected chords the heading is reset to the chord "
        "(chords are minutes apart on long straights; two in a row refused at the gate "
        "mean the heading is wrong).",
        "",
        _positive,
    )
    chord_max_yaw_rate_rad_s: float = _key(
        0.1,
        "Largest odometry yaw rate, averaged over any 1 s between the chord's fixes, at "
        "which the drive counts as straight.",
        "rad/s",
        _positive,
    )
    track_fit_enabled: bool = _key(
        True,
        "For receivers that send no course: once per track_fit_window_s of fixes, fit the "
        "odometry's path (its start and heading free) to them and fuse what the fit says "
        "about the yaw-rate scale, the speed scale and the wheel asymmetry. The shape of "
        "the track does not depend on the heading, which the filter's own learning of "
        "them through an uncertain heading does (docs/accuracy.md).",
    )
    track_fit_window_s: float = _key(
        90.0,
        "Span of fixes per track fit; windows do not overlap. Longer windows hold more "
        "turns and average more of the wander (40 / 60 / 90 / 120 s compared in "
        "docs/accuracy.md).",
        "s",
        _positive,
    )
    track_fit_variance_factor: float = _key(
        2.0,
        "The track fit's measurements are fused with their variance times this: the filter "
        "has fused the same fixes.",
        "",
        _positive,
    )


@dataclass(frozen=True)
class HeadingWatchConfig:
    """Heading from motion alone (a Gaussian-sum yaw estimator); resets of a wrong heading."""

    window: int = _key(
        10,
        "Blocks of heading innovations (course, chords, compass; one_sided_block_s) in "
        "the one-sided test: this many in a row of one sign, beyond one_sided_z "
        "together, reset the heading.",
        "",
        _positive,
    )
    one_sided_z: float = _key(
        3.5,
        "Threshold of |sum of normalised innovations| / sqrt(window) for the one-sided "
        "test (a consistent filter's innovations are white).",
        "",
        _positive,
    )
    one_sided_block_s: float = _key(
        0.75,
        "Heading innovations less than this long after the first of their block count as "
        "one in the one-sided test (their sum / sqrt(count)), so its window is one of "
        "time: a 5 or 10 Hz course trips it no more often than a 1 Hz one (a block of "
        "one each). 0: every innovation its own block.",
        "s",
        _non_negative,
    )
    distrust_after: int = _key(
        1,
        "After this many resets of a known heading (its course or chords rejected or one-sided) "
        "the odometry's turns are distrusted: the "
        "before-calibration noise set stays in use (its heading drifts one way, a wheel "
        "asymmetry the filter has not learnt).",
        "",
        _positive,
    )
    rtk_retrust_s: float = _key(
        5.0,
        "Distrusted odometry turns are trusted again after this long of RTK fixed fixes "
        "(GGA quality 4), every one accepted, with no heading reset: five centimetre fixes "
        "a second watch the heading to a fraction of a degree and teach the yaw-rate scale "
        "and the asymmetry, while the before noise set kept for the run let the heading "
        "wander by tens of degrees through the next float spell. 0: never.",
        "s",
        _non_negative,
    )
    lateral_enabled: bool = _key(
        False,
        "Watch the fixes' innovations across the track while a course is fused (below). "
        "Off: until session 7 the test saw 2 of ~300 fixes a run (the epoch's course, "
        "fused after each fix's epoch, overwrote the innovation it reads), so no result "
        "in docs/accuracy.md had it; seeing every fix, it distrusted a healthy robot's "
        "odometry on 9 of 12 slow_wander runs (a 2.5 m wander of 120 s leans the fixes "
        "for longer than its window) and changed no other preset on 7000-7005.",
    )
    lateral_window: int = _key(
        50,
        "Fixes (while driving, after calibration) whose innovation across the track is "
        "watched: a mean leaning to one side says the odometry's turns drift.",
        "",
        _positive,
    )
    lateral_t: float = _key(
        4.0,
        "Standard errors from zero at which that mean distrusts the odometry's turns.",
        "",
        _positive,
    )
    lateral_min_m: float = _key(
        0.2,
        "The lateral test's mean must also be at least this far from zero (a cm-level RTK "
        "track leaning by millimetres says nothing about the heading).",
        "m",
        _non_negative,
    )
    trust_hold_s: float = _key(
        30.0, "Status says heading_trust = reset for this long after a reset.", "s", _positive
    )
    gsf_enabled: bool = _key(
        True,
        "Run the Gaussian-sum yaw estimator (a bank of EKFs over yaw hypotheses, fed by the "
        "fixes and the odometry) while no course is fused, and reset the heading to it.",
    )
    gsf_models: int = _key(8, "Yaw hypotheses in the estimator's bank.", "", _positive)
    gsf_yaw_noise_frac: float = _key(
        0.1,
        "Estimator: 1-sigma of the odometry turn as a fraction of it (scale, skid).",
        "",
        _non_negative,
    )
    gsf_yaw_noise_deg_per_sqrt_m: float = _key(
        1.0,
        "Estimator: yaw random walk per metre driven (wheel asymmetry, slip).",
        "deg/sqrt(m)",
        _non_negative,
    )
    gsf_confident_sigma_deg: float = _key(
        10.0,
        "The estimator's yaw is used once its composite 1-sigma is below this (on a "
        "consumer receiver its sigma settles at 6-9 deg while driving).",
        "deg",
        _positive,
    )
    gsf_handover_ratio: float = _key(
        2.0,
        "The heading is reset to the confident estimator's when the filter's heading "
        "sigma exceeds this many times the estimator's.",
        "",
        _positive,
    )
    gsf_disagree_s: float = _key(
        10.0,
        "The heading is reset to the confident estimator's when the two disagree beyond "
        "heading_aiding.gate_nis for this long.",
        "s",
        _positive,
    )
    gsf_distrusted_variance_factor: float = _key(
        25.0,
        "While the odometry's turns are distrusted, the confident estimator's yaw is fused "
        "into the heading alone with its variance times this (0: never): it keeps the "
        "heading from drifting off while the before noise set is in use.",
        "",
        _non_negative,
    )
    gsf_min_interval_s: float = _key(
        0.35,
        "Shortest time between two estimator updates (faster receivers are decimated: its "
        "cost is per update).",
        "s",
        _non_negative,
    )


@dataclass(frozen=True)
class FixWatchConfig:
    """The position's safety net: a fused track that has left its fixes is reset onto them."""

    enabled: bool = _key(
        True,
        "Watch the distance between each fix and the antenna the filter predicted at its "
        "epoch (without the wander estimate), and reset the position onto the fixes when "
        "the track has left them.",
    )
    window_s: float = _key(
        10.0,
        "Fixes of this long a window are tested together; after a reset the window starts "
        "afresh (at most one reset per window).",
        "s",
        _positive,
    )
    min_fixes: int = _key(5, "Fewest fixes in the window for a verdict.", "", _positive)
    ratio: float = _key(
        2.0,
        "The median distance of the window's fixes from the predicted antenna, in units of "
        "the fixes' expected RMS error (the receiver model's white + wander, or the "
        "receiver's own sigma if smaller), above which "
        "the track is judged worse than the fixes (2: by the triangle inequality, at least "
        "as far from the truth as they are).",
        "",
        _positive,
    )
    min_nis: float = _key(
        2.5,
        "The window's median NIS of the fixes (2 degrees of freedom, with the wander "
        "estimate) must also exceed this (0: not tested): at or below it the wander "
        "explains the track's distance as the filter's model allows.",
        "",
        _non_negative,
    )
    heading_sigma_deg: float = _key(
        90.0,
        "At a reset the heading's sigma is widened to at least this (0: left alone): a "
        "heading that carried the track away counts as unknown, so that the next fixes "
        "(or a confident yaw estimator) set it again.",
        "deg",
        _non_negative,
    )


@dataclass(frozen=True)
class GpsConfig:
    """The GNSS receiver port."""

    device: str = _key("/dev/msd700-gps", "Serial device (a symlink is fine).")
    baud: int | Literal["auto"] = _key(
        "auto",
        'Baud rate, or "auto" to try 4800…115200 until checksummed NMEA arrives.',
        "",
        _baud,
    )
    require_checksum: bool = _key(True, "Reject NMEA sentences without a *hh checksum.")
    timeout_s: float = _key(3.0, "No fix for this long: status reports GPS silent.", "s", _positive)
    delay_s: float = _key(
        0.15,
        "Time from a fix's epoch to the arrival of its first sentence (receiver latency + "
        "serial transmission); the fix is fused at its epoch. docs/accuracy.md says how "
        "to measure it.",
        "s",
        _non_negative,
    )
    min_quality: int = _key(
        1,
        "Lowest GGA fix quality used (0 invalid, 1 GPS, 2 DGPS, 4/5 RTK, 6 estimated).",
        "",
        _non_negative,
    )
    accept_estimated: bool = _key(
        False, "Use fixes of quality 6 (the receiver's own dead reckoning)."
    )
    min_satellites: int = _key(
        4, "Fewest satellites in use for a fix to be used.", "", _non_negative
    )
    max_hdop: float = _key(5.0, "Largest HDOP for a fix to be used.", "", _positive)
    uere_m: float = _key(
        2.0,
        "Per-axis 1-sigma at HDOP 1, used as HDOP x uere_m when the receiver sends no GST. "
        "Without HDOP either, the noise set's gps_sigma_m is used.",
        "m",
        _positive,
    )
    sigma_floor_m: float = _key(
        0.3,
        "Smallest per-axis fix sigma believed, whatever GST or HDOP says.",
        "m",
        _positive,
    )
    gst_max_age_s: float = _key(
        5.0,
        "GST sigmas older than this are not used for a new fix (GST arrives after the "
        "epoch's position, so a fix takes the previous epoch's).",
        "s",
        _positive,
    )
    bias_fraction: float = _key(
        0.7,
        "Share of the fix error variance that wanders slowly (a Gauss-Markov state in the "
        "filter); the rest is white. A consumer receiver's error is mostly slow.",
        "",
        _unit_interval,
    )
    bias_tau_s: float = _key(
        30.0, "Correlation time of the wandering part of the fix error.", "s", _positive
    )
    # An RTK receiver's error is another kind in each regime: centimetres that hardly
    # wander when fixed, decimetres that do while float. sigma_floor_m, bias_fraction
    # and bias_tau_s above are for every other fix.
    rtk_fixed_sigma_floor_m: float = _key(
        0.01,
        "Smallest per-axis fix sigma believed for an RTK fixed fix (GGA quality 4); its "
        "sigma comes from GST (docs/rtk.md: enable GST).",
        "m",
        _positive,
    )
    rtk_fixed_bias_fraction: float = _key(
        0.2,
        "Share of an RTK fixed fix's error variance that wanders (a fixed solution is "
        "mostly white noise).",
        "",
        _unit_interval,
    )
    rtk_fixed_bias_tau_s: float = _key(
        60.0, "Correlation time of an RTK fixed fix's wander.", "s", _positive
    )
    rtk_float_sigma_floor_m: float = _key(
        0.5,
        "Smallest per-axis fix sigma believed for an RTK float fix (GGA quality 5). Far "
        "above what a float GST says on purpose: a float solution jumps and drifts by "
        "decimetres, and the odometry carries a fixed position through a float spell "
        "better (docs/rtk.md).",
        "m",
        _positive,
    )
    rtk_float_bias_fraction: float = _key(
        0.8,
        "Share of an RTK float fix's error variance that wanders (the unresolved "
        "ambiguities drift the solution by decimetres, and it jumps as they change: "
        "0.8 did best on the simulated rtk receiver, docs/rtk.md).",
        "",
        _unit_interval,
    )
    rtk_float_bias_tau_s: float = _key(
        20.0, "Correlation time of an RTK float fix's wander.", "s", _positive
    )
    gate_nis: float = _key(
        13.8,
        "Innovation gate: a fix whose normalised innovation squared exceeds this is "
        "rejected (13.8 = chi-square 2 dof at 99.9 %).",
        "",
        _positive,
    )
    reject_limit: int = _key(
        10,
        "After this many consecutive rejected fixes the position is reset to GPS.",
        "",
        _positive,
    )
    reject_timeout_s: float = _key(
        10.0,
        "...or after fixes have been rejected for this long without one accepted.",
        "s",
        _positive,
    )


@dataclass(frozen=True)
class ReceiverModelConfig:
    """The receiver's error model (white, wander, wander time constant) learnt from the fixes."""

    enabled: bool = _key(
        True,
        "Learn the model (false: gps.bias_fraction and gps.bias_tau_s as configured).",
    )
    window_s: float = _key(
        900.0,
        "Memory of the learning: older fixes count less, with this time constant.",
        "s",
        _positive,
    )
    min_time_s: float = _key(
        180.0,
        "Time of fixes seen before the learnt model replaces the configured one (a wander "
        "of tau 30 s needs minutes to show, whatever the fix rate).",
        "s",
        _positive,
    )
    prior_sd: float = _key(
        1.0,
        "Width of the prior around the configured model, in natural-log units of the "
        "white and wander amplitudes and of the time constant (1.0: a factor e).",
        "",
        _positive,
    )
    drift_frac: float = _key(
        0.03,
        "Growth of the odometry's own error the learning allows for, per metre driven "
        "(heading and speed-scale error).",
        "",
        _non_negative,
    )
    max_heading_sigma_deg: float = _key(
        8.0,
        "Learn only from fixes fused while the filter's heading sigma is at most this: with "
        "a heading known worse (GGA-only drives, right after a spin) the dead-reckoned "
        "track leaves the fixes by metres, which the learning would take for a slow wander.",
        "deg",
        _positive,
    )
    nis_window: int = _key(
        100,
        "Fused fixes in the status's consistency figure (mean NIS per degree of freedom).",
        "",
        _positive,
    )


@dataclass(frozen=True)
class OdometryConfig:
    """The motor controller port."""

    device: str = _key("/dev/msd700-motor", "Serial device (a symlink is fine).")
    baud: int = _key(
        115200,
        "Baud rate (ignored by USB CDC devices). The MSD700's Arduino Mega speaks rosserial "
        'at 57600: set baud = 57600 with protocol = "rosserial".',
        "",
        _positive,
    )
    protocol: Literal["odom", "csv", "rosserial"] = _key(
        "odom",
        '"odom": $ODOM,<t_ms>,<v_left>,<v_right>*hh lines; "csv": <v_left>,<v_right> lines; '
        '"rosserial": the MSD700 firmware\'s HardwareState over rosserial, msd700d being '
        "the host (docs/rosserial.md).",
    )
    require_checksum: bool = _key(True, "Reject $ODOM lines without a *hh checksum.")
    max_wheel_speed_mps: float = _key(
        5.0,
        "Wheel speeds beyond this are rejected as absurd.",
        "m/s",
        _positive,
    )
    timeout_s: float = _key(
        1.0,
        "No odometry for this long: status reports it silent.",
        "s",
        _positive,
    )
    hold_dtr: bool = _key(
        True,
        "Keep DTR up when the port closes (clear HUPCL), so a daemon restart does not "
        "reset an Arduino-based controller through its auto-reset circuit; the first open "
        "after it is plugged in still does. false: reset it at every open.",
    )
    # -- rosserial: pulse deltas -> wheel speeds ----------------------------------------
    wheel_radius_m: float = _key(
        0.0275, "rosserial: wheel radius, pulses -> distance.", "m", _positive
    )
    counts_per_rev: float = _key(
        1980.0, "rosserial: encoder pulses per wheel revolution.", "", _positive
    )
    swap_sides: bool = _key(
        False, "rosserial: the firmware's right_motor_pulse_delta is the left wheel."
    )
    invert_left: bool = _key(False, "rosserial: left wheel pulses count backwards.")
    invert_right: bool = _key(False, "rosserial: right wheel pulses count backwards.")
    rosserial_topic: str = _key(
        "hardware_state", "rosserial: the HardwareState publisher's topic name."
    )
    compass_enabled: bool = _key(
        False,
        "rosserial: fuse the CMPS12 bearing as a heading measurement (gated by "
        "heading_aiding.gate_nis; counted as compass_used / compass_rejected). Off: the "
        "research document found the compass unreliable next to the motors.",
    )
    compass_sigma_deg: float = _key(
        10.0, "rosserial: 1-sigma of the compass heading.", "deg", _positive
    )
    compass_offset_deg: float = _key(
        0.0,
        "rosserial: added to the bearing: magnetic declination (east +) plus mounting.",
        "deg",
    )
    compass_rate_hz: float = _key(
        2.0, "rosserial: at most this many compass headings per second.", "Hz", _positive
    )


@dataclass(frozen=True)
class WheelHealthConfig:
    """Plausibility of each wheel's reading: a side stuck while the other drives is broken."""

    enabled: bool = _key(True, "Watch the wheels (false: every reading is believed).")
    stuck_s: float = _key(
        3.0,
        "A side whose reading has not changed for this long while the other side moves is "
        "implausible (longer than a pivot on one stopped track).",
        "s",
        _positive,
    )
    min_speed_mps: float = _key(
        0.1, "The other side counts as moving from this speed on.", "m/s", _positive
    )
    recover_s: float = _key(
        1.0,
        "An implausible side is believed again after its reading has changed for this long.",
        "s",
        _positive,
    )
    hold_s: float = _key(
        0.5,
        "A side standing this long while the other drives (a pivot on that track, or an "
        "encoder dying) has its turn held back until it moves again (then made good) or "
        "is found implausible after stuck_s (then dropped).",
        "s",
        _positive,
    )
    fallback_sigma_mps: float = _key(
        0.5,
        "Speed error of the motion the fixes show, used while a side is implausible, per "
        "wheel and averaged over 1 s (wide: the fixes must steer the pose).",
        "m/s",
        _positive,
    )
    fallback_yaw_rate_density: float = _key(
        0.5,
        "Growth of the heading variance per second while a side is implausible (the turns "
        "are unknown then).",
        "rad^2/s",
        _positive,
    )


@dataclass(frozen=True)
class OutputConfig:
    """Where fused poses go."""

    udp: list[str] = _key(
        [], 'Pose JSON datagrams to these "host:port" destinations.', "", _host_port
    )
    rate_hz: float = _key(
        0.0,
        "Pose datagram rate; 0 = one per odometry sample.",
        "Hz",
        _non_negative,
    )
    nmea_udp: list[str] = _key(
        [], 'Fused NMEA (GGA, GBS, PSRFEPE, RMC, HDT, GST) to these "host:port".', "", _host_port
    )
    nmea_serial: str = _key("", "Fused NMEA to this serial device; empty = off.")
    nmea_baud: int = _key(115200, "Baud rate of nmea_serial.", "", _positive)
    nmea_rate_hz: float = _key(10.0, "Fused NMEA rate.", "Hz", _positive)
    foxglove: str = _key(
        "",
        'Serve the live view (Foxglove WebSocket protocol) on this "host:port", e.g. '
        '"127.0.0.1:8765"; empty = off. Anyone who reaches the port sees the robot\'s '
        "position, unauthenticated: keep 127.0.0.1 (tunnel over ssh) unless the network "
        "is trusted. Needs the foxglove extra.",
        "",
        _foxglove,
    )


@dataclass(frozen=True)
class NtripConfig:
    """RTK corrections from an NTRIP caster, written to the GPS port (docs/rtk.md)."""

    caster: str = _key(
        "", 'The caster as "host:port" (2101 is the usual port); empty = NTRIP off.', "", _caster
    )
    mountpoint: str = _key(
        "",
        "The caster's stream to use (its source table lists them); required with caster.",
        "",
        _mountpoint,
    )
    user: str = _key("", "User name for the caster; empty = none (anonymous casters).")
    password_file: str = _key(
        "",
        "File holding the caster password (its first line), readable by the daemon's user "
        "only: mode 0600 or stricter, else a config error. A relative path is looked up in "
        "$CREDENTIALS_DIRECTORY when systemd sets it (LoadCredential=, docs/deployment.md), "
        'else in the config file\'s folder. Read again at every connect. "" = no password.',
    )
    gga_interval_s: float = _key(
        10.0,
        "Send the fused position to the caster as GGA this often (and once at connect), "
        "which VRS and nearest-base casters need before they send anything; 0 = never.",
        "s",
        _non_negative,
    )
    tls: bool = _key(False, "Connect with TLS (NTRIP 2.0 over HTTPS, usually port 443 or 2102).")
    version: int = _key(
        2,
        "NTRIP version to ask for: 2 (HTTP/1.1, chunked) or 1 (for old casters). The reply "
        "is read in either form.",
        "",
        _ntrip_version,
    )
    timeout_s: float = _key(
        30.0,
        "No data from the caster for this long (or no reply to the request): the "
        "connection is taken as dead and reopened.",
        "s",
        _positive,
    )
    backoff_max_s: float = _key(
        60.0,
        "Longest wait between reconnect attempts (the wait doubles from 1 s after each "
        "failed one, and starts over once a connection has streamed for a minute).",
        "s",
        _positive,
    )
    max_queue_s: float = _key(
        0.5,
        "Corrections waiting for the GPS port, as line time at its baud rate (at least two "
        "maximal frames): a caster sending faster than the port carries gets whole frames "
        "dropped and counted, never an ever-older backlog.",
        "s",
        _positive,
    )


@dataclass(frozen=True)
class ControlConfig:
    """The local control socket (msd700ctl)."""

    socket: str = _key("/run/msd700d/control.sock", "Unix socket path, created 0660.")
    group: str = _key("", "Group owning the socket; empty = the daemon's group.")


@dataclass(frozen=True)
class RecordConfig:
    """Raw logs of every input frame (replayable with msd700d replay)."""

    dir: str = _key("", "Directory for raw logs; empty = recording off.")
    max_bytes: int = _key(64 * 1024 * 1024, "Rotate a log file at this size.", "bytes", _positive)
    max_total_bytes: int = _key(
        1024 * 1024 * 1024,
        "Delete the oldest logs beyond this total.",
        "bytes",
        _positive,
    )


@dataclass(frozen=True)
class LogConfig:
    """The daemon's own log."""

    level: Literal["debug", "info", "warning", "error"] = _key("info", "Lowest level logged.")
    format: Literal["auto", "json", "console"] = _key(
        "auto",
        '"auto": console on a TTY, JSON lines otherwise (journald).',
    )


def _uvloop_installed(v: Any) -> str | None:
    if v != "uvloop":
        return None
    import importlib.util

    if importlib.util.find_spec("uvloop") is None:
        return "\"asyncio\", or uvloop installed first: pip install 'msd700d[uvloop]'"
    return None


@dataclass(frozen=True)
class DaemonConfig:
    """The daemon process."""

    event_loop: Literal["asyncio", "uvloop"] = _key(
        "asyncio",
        '"uvloop": run on uvloop (the `uvloop` extra), a compiled event loop: about 7 % less '
        "CPU at 100 Hz odometry (docs/decisions.md); the daemon and its ports behave the same.",
        "",
        _uvloop_installed,
    )


@dataclass(frozen=True)
class Config:
    robot: RobotConfig = field(default_factory=RobotConfig)
    datum: DatumConfig = field(default_factory=DatumConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    noise: NoiseSets = field(default_factory=NoiseSets)
    bandpass: BandpassConfig = field(default_factory=BandpassConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    heading_aiding: HeadingAidingConfig = field(default_factory=HeadingAidingConfig)
    heading_watch: HeadingWatchConfig = field(default_factory=HeadingWatchConfig)
    fix_watch: FixWatchConfig = field(default_factory=FixWatchConfig)
    gps: GpsConfig = field(default_factory=GpsConfig)
    receiver_model: ReceiverModelConfig = field(default_factory=ReceiverModelConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    wheel_health: WheelHealthConfig = field(default_factory=WheelHealthConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    ntrip: NtripConfig = field(default_factory=NtripConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    record: RecordConfig = field(default_factory=RecordConfig)
    log: LogConfig = field(default_factory=LogConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)


# -- loading --------------------------------------------------------------------------------

# Keys holding filesystem paths: relative values resolve against the config file's folder.
PATH_KEYS = {
    ("gps", "device"),
    ("odometry", "device"),
    ("output", "nmea_serial"),
    ("control", "socket"),
    ("record", "dir"),
}


def load(path: str | Path | None) -> Config:
    """Load and validate a config file; ``None`` gives the defaults."""
    if path is None:
        return Config()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"cannot read config file {str(p)!r}: {e.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {e}") from None
    return from_dict(data, base_dir=p.resolve().parent)


def from_dict(data: dict[str, Any], base_dir: Path | None = None) -> Config:
    cfg = _build(Config(), data, "")
    if base_dir is not None:
        cfg = _resolve_paths(cfg, base_dir)
    cfg = _resolve_credential(cfg, base_dir)
    _check_cross(cfg)
    return cfg


def _resolve_credential(cfg: Config, base: Path | None) -> Config:
    """A relative ntrip.password_file names a systemd credential when the service runs
    with LoadCredential= (systemd then sets $CREDENTIALS_DIRECTORY), else a file beside
    the config. Only resolved here; the file is read by :func:`ntrip_password`."""
    value = cfg.ntrip.password_file
    if not value or Path(value).is_absolute():
        return cfg
    creds = os.environ.get("CREDENTIALS_DIRECTORY")
    root = Path(creds) if creds else base
    if root is None:
        return cfg
    return dataclasses.replace(
        cfg, ntrip=dataclasses.replace(cfg.ntrip, password_file=str(root / value))
    )


def ntrip_password(n: NtripConfig) -> str:
    """The caster password from ``n.password_file`` ("" without one). ConfigError if the
    file cannot be read or other users could read it. Not part of :func:`load`: a user
    of ``msd700ctl --config`` must not need the daemon's secret."""
    if not n.password_file:
        return ""
    path = n.password_file
    shown = f"ntrip.password_file = {_show(path)}"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as e:
        hint = ""
        if not Path(path).is_absolute() or "CREDENTIALS_DIRECTORY" not in os.environ:
            hint = (
                " (a relative path is looked up in $CREDENTIALS_DIRECTORY, else beside the config)"
            )
        raise ConfigError(f"{shown}: cannot read it: {e.strerror}{hint}") from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{shown}: expected a regular file")
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise ConfigError(
                f"{shown}: mode {mode:04o} lets other users read the password; expected "
                f"0600 or stricter (chmod 600 {path})"
            )
        data = f.read(4097)
    if len(data) > 4096:
        raise ConfigError(f"{shown}: expected a password, got a file over 4 KiB")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{shown}: expected UTF-8 text") from None
    return text.splitlines()[0] if text else ""


def _build(defaults: Any, data: Any, prefix: str) -> Any:
    """``defaults`` with the keys in ``data`` replaced (nested tables recursively)."""
    cls = type(defaults)
    where = f"[{prefix}]" if prefix else "the top level"
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a table, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown key {_name(prefix, unknown[0])!r} in {where}; "
            f"known keys: {', '.join(sorted(fields))}"
        )
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        f = fields[name]
        typ = hints[name]
        full = _name(prefix, name)
        if dataclasses.is_dataclass(typ):
            kwargs[name] = _build(getattr(defaults, name), value, full)
            continue
        kwargs[name] = _convert(full, value, typ)
        check = f.metadata.get("check")
        if check is not None:
            problem = check(kwargs[name])
            if problem:
                raise ConfigError(f"{full} = {_show(value)}: expected {problem}")
    return dataclasses.replace(defaults, **kwargs)


def _convert(full: str, value: Any, typ: Any) -> Any:
    origin = get_origin(typ)
    args = get_args(typ)
    if origin is Literal:
        if value in args:
            return value
        raise ConfigError(f"{full} = {_show(value)}: expected one of {_choices(args)}")
    if origin is list:
        if isinstance(value, list) and all(isinstance(v, str) for v in value):
            return list(value)
        raise ConfigError(f"{full} = {_show(value)}: expected a list of strings")
    if args:  # a union such as float | None or int | Literal["auto"]
        for alt in args:
            if alt is type(None):
                continue
            try:
                return _convert(full, value, alt)
            except ConfigError:
                pass
        raise ConfigError(f"{full} = {_show(value)}: expected {_describe(typ)}")
    if typ is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{full} = {_show(value)}: expected true or false")
    if typ is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{full} = {_show(value)}: expected an integer")
    if typ is float:
        if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
        raise ConfigError(f"{full} = {_show(value)}: expected a finite number")
    if typ is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{full} = {_show(value)}: expected a string")
    raise ConfigError(f"{full}: unsupported type {typ!r}")  # pragma: no cover


def _check_cross(cfg: Config) -> None:
    d = cfg.datum
    given = [k for k in ("lat", "lon") if getattr(d, k) is not None]
    if len(given) == 1:
        missing = "lon" if given == ["lat"] else "lat"
        raise ConfigError(f"datum.{missing} is missing: give both datum.lat and datum.lon")
    if d.alt is not None and not given:
        raise ConfigError("datum.alt is set without datum.lat and datum.lon")
    r = cfg.record
    if r.max_bytes < 4096:
        raise ConfigError(f"record.max_bytes = {r.max_bytes}: expected at least 4096 bytes")
    if r.max_total_bytes < r.max_bytes:
        raise ConfigError(
            f"record.max_total_bytes = {r.max_total_bytes}: expected at least "
            f"record.max_bytes ({r.max_bytes})"
        )
    n = cfg.ntrip
    if n.caster and not n.mountpoint:
        raise ConfigError(
            f"ntrip.mountpoint is missing: ntrip.caster = {_show(n.caster)} needs one"
        )
    b = cfg.bandpass
    if b.low_rad_s >= b.high_rad_s:
        raise ConfigError(
            f"bandpass.low_rad_s = {b.low_rad_s} must be below bandpass.high_rad_s = {b.high_rad_s}"
        )


def _resolve_paths(cfg: Config, base: Path) -> Config:
    sections: dict[str, Any] = {}
    for section, key in sorted(PATH_KEYS):
        sec = sections.get(section, getattr(cfg, section))
        value = getattr(sec, key)
        if value and not Path(value).is_absolute():
            sections[section] = dataclasses.replace(sec, **{key: str(base / value)})
    return dataclasses.replace(cfg, **sections) if sections else cfg


def _name(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _show(value: Any) -> str:
    return repr(value) if not isinstance(value, str) else f'"{value}"'


def _choices(args: tuple[Any, ...]) -> str:
    return ", ".join(f'"{a}"' for a in args)


def _describe(typ: Any) -> str:
    parts = []
    for alt in get_args(typ):
        if alt is type(None):
            continue
        if get_origin(alt) is Literal:
            parts.append(_choices(get_args(alt)))
        else:
            parts.append({int: "an integer", float: "a number", str: "a string"}.get(alt, str(alt)))
    return " or ".join(parts)


# -- the documented config file -----------------------------------------------------------


def iter_keys(cls: type = Config, prefix: str = "") -> list[tuple[str, dataclasses.Field[Any]]]:
    """Every leaf key as (dotted name, field), in declaration order."""
    out: list[tuple[str, dataclasses.Field[Any]]] = []
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            out.extend(iter_keys(typ, _name(prefix, f.name)))  # type: ignore[arg-type]
        else:
            out.append((_name(prefix, f.name), f))
    return out


def toml_value(v: Any) -> str:
    """A value as TOML (strings escaped: JSON's escapes are TOML's)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def render_toml() -> str:
    """The documented default config (what ``config/msd700d.toml`` must contain)."""
    lines = [
        "# msd700d configuration. Every key is shown with its default; a missing key takes",
        "# its default, an unknown key is an error. Relative paths resolve against this",
        "# file's folder. Units are in brackets.",
    ]
    defaults = Config()

    def section(cls: type, obj: Any, prefix: str) -> None:
        hints = get_type_hints(cls)
        doc = (cls.__doc__ or "").strip()
        leaves = [f for f in dataclasses.fields(cls) if not dataclasses.is_dataclass(hints[f.name])]
        lines.append("")
        if leaves:
            lines.append(f"[{prefix}]")
            lines.append(f"# {doc}")
        else:
            lines.append(f"# [{prefix}.*] {doc}")
        for f in dataclasses.fields(cls):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(hints[f.name]):
                section(hints[f.name], value, _name(prefix, f.name))
                continue
            unit = f.metadata.get("unit", "")
            text = f.metadata.get("doc", "") + (f" [{unit}]" if unit else "")
            lines.extend(textwrap.wrap(text, 88, initial_indent="# ", subsequent_indent="# "))
            if value is None:
                lines.append(f"# {f.name} =   (absent by default)")
            else:
                lines.append(f"{f.name} = {toml_value(value)}")

    for f in dataclasses.fields(Config):
        section(get_type_hints(Config)[f.name], getattr(defaults, f.name), f.name)
    return "\n".join(lines) + "\n"


def render_markdown() -> str:
    """The configuration reference (docs/configuration.md), from the same declarations."""
    out = [
        "# Configuration reference",
        "",
        "Generated from `msd700d/config.py` by `msd700d default-config --markdown`; a test",
        "keeps it, `config/msd700d.toml` and the code identical. TOML; every key is optional;",
        "unknown keys are errors; relative paths resolve against the config file's folder.",
    ]
    defaults = Config()
    hints = get_type_hints(Config)
    for f in dataclasses.fields(Config):
        cls = hints[f.name]
        obj = getattr(defaults, f.name)
        subsections = [(f.name, cls, obj)]
        sub_hints = get_type_hints(cls)
        if all(dataclasses.is_dataclass(sub_hints[g.name]) for g in dataclasses.fields(cls)):
            out += ["", f"## [{f.name}.*]", "", (cls.__doc__ or "").strip()]
            subsections = [
                (f"{f.name}.{g.name}", sub_hints[g.name], getattr(obj, g.name))
                for g in dataclasses.fields(cls)
            ]
        for name, c, o in subsections:
            out += ["", f"## [{name}]", "", (c.__doc__ or "").strip(), ""]
            out += ["| key | default | unit | meaning |", "| --- | --- | --- | --- |"]
            for g in dataclasses.fields(c):
                value = getattr(o, g.name)
                shown = "(absent)" if value is None else f"`{toml_value(value)}`"
                doc = g.metadata.get("doc", "").replace("|", "\\|")
                out.append(f"| `{g.name}` | {shown} | {g.metadata.get('unit', '')} | {doc} |")
    return "\n".join(out) + "\n"

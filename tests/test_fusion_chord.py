"""Heading from a fix-to-fix chord (GGA-only receivers): the chord's geometry and
uncertainty, when it is used and when not, and a simulated GGA-only drive."""

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import FRAME
from conftest import make_cfg as _cfg

from msd700d import config
from msd700d.commands.replay import replay_frames
from msd700d.fusion import motion
from msd700d.fusion.chord import Chord, ChordTracker
from msd700d.fusion.estimator import Estimator, heading_to_yaw, yaw_to_heading
from msd700d.messages import Command, GpsEpoch, GpsFix, WheelSpeeds
from msd700d.sim import Segment, presets, simulate

L2 = 0.325
RATE = 50
DELAY = 0.15  # the default gps.delay_s: fixes below are taken at arrival − DELAY

# The noise set of a calibrated robot, used from the start: these tests are about the
# chord, not about the deliberately loose pre-calibration set.
TRUSTED = {
    "gps_sigma_m": 2.5,
    "wheel_sigma_mps": 0.003,
    "wheel_sigma_frac": 0.005,
    "yaw_rate_density": 1e-5,
    "yaw_rate_frac": 0.03,
}


def _err_deg(a, b):
    return math.degrees(abs(math.remainder(a - b, 2 * math.pi)))


# -- the tracker alone ------------------------------------------------------------------


def _tracker(lever=0.0, **kw):
    args = {"min_length": 5.0, "max_span_s": 60.0, "max_yaw_rate": 0.1, "tau_s": 30.0}
    args.update(kw)
    return ChordTracker(lever, **args)


def _track_drive(tr, yaw0, v, w, seconds, fix_every=1.0, lever=0.0, white=1.0, bias=2.0):
    """Drive the tracker at (v, w) from the origin; exact fixes of the antenna each
    ``fix_every`` s. Returns the chords and the true yaw at each chord's first fix."""
    x = y = 0.0
    yaw = yaw0
    dt = 1.0 / RATE
    out = []
    truth = {}
    for i in range(1, int(seconds * RATE) + 1):
        t = i * dt
        x, y, yaw = motion.predict_state(x, y, yaw, v, w, dt)
        tr.on_odometry(t, v, w, dt)
        if i % round(fix_every * RATE) == 0:
            truth[round(t, 6)] = yaw
            c = tr.on_fix(t, x + lever * math.cos(yaw), y + lever * math.sin(yaw), white, bias)
            if c is not None:
                out.append((c, truth[round(c.t_a, 6)]))
    return out, yaw


def test_chord_of_exact_fixes_gives_the_yaw_and_its_variance():
    tr = _tracker(max_span_s=10.0)
    chords, _ = _track_drive(tr, 0.7, 1.0, 0.0, 40.0)
    assert len(chords) >= 3
    for c, yaw_a in chords:
        assert _err_deg(c.yaw_a, yaw_a) < 1e-6
        # Span 10 s (the chord grows until the span runs out): two white errors and the
        # part of the wander that has not cancelled, across 10 m.
        rho = math.exp(-(c.t_b - c.t_a) / 30.0)
        expected = (1.0 + 1.0 + 2 * 2.0 * (1 - rho)) / c.length**2
        assert c.var == pytest.approx(expected, rel=1e-9)
        assert c.length == pytest.approx(c.t_b - c.t_a, rel=1e-6)
        assert c.turn_since_a == pytest.approx(0.0, abs=1e-12)


def test_backwards_and_with_a_lever_arm_on_a_slight_arc():
    tr = _tracker(lever=0.4, max_span_s=10.0)
    chords, _ = _track_drive(tr, -2.0, -0.8, 0.03, 40.0, lever=0.4)
    assert chords
    for c, yaw_a in chords:
        # The antenna's chord on an arc does not point along the axle's yaw, nor along
        # its mid-yaw; the odometry's path shape is taken out exactly.
        assert _err_deg(c.yaw_a, yaw_a) < 1e-4


def test_curved_drive_gives_no_chord():
    tr = _tracker()
    chords, _ = _track_drive(tr, 0.0, 0.8, 0.25, 40.0)
    assert chords == []


def test_turning_ends_a_chord_at_the_last_straight_fix():
    tr = _tracker()
    straight, _ = _track_drive(tr, 1.0, 1.0, 0.0, 12.0)
    assert straight == []  # still growing
    # Continue on a turn: the straight part is returned, ending before the turn.
    x = y = 0.0  # the positions below only need to be self-consistent with the path
    dt = 1.0 / RATE
    got = []
    for i in range(1, 3 * RATE + 1):
        t = 12.0 + i * dt
        tr.on_odometry(t, 1.0, 0.5, dt)
        if i % RATE == 0:
            c = tr.on_fix(t, x, y, 1.0, 2.0)
            if c is not None:
                got.append(c)
    assert len(got) == 1  # returned at the first fix after the bend began
    assert got[0].t_b == pytest.approx(12.0)
    assert got[0].length == pytest.approx(11.0, rel=1e-3)
    assert got[0].turn_since_a == pytest.approx(0.5, rel=1e-3)  # 1 s at 0.5 rad/s


# -- in the estimator (synthetic messages) ----------------------------------------------


def _drive_estimator(est, yaw0, segments, sigma=0.3, seed=1, epoch=None, command=None):
    """Feed odometry at 50 Hz and 1 Hz GGA fixes (white noise ``sigma``) for the true
    motion ``segments`` [(seconds, v, w)] from the origin at ``yaw0``; ``command`` is
    (t, Command) to send on the way. Returns the true yaw at the end."""
    rng = np.random.default_rng(seed)
    x = y = 0.0
    yaw = yaw0
    dt = 1.0 / RATE
    hist = [(0.0, x, y)]
    lat, lon = FRAME.to_geodetic_exact(x, y)
    est.handle(GpsFix(t=0.0, lat=lat, lon=lon, alt=0.0, quality=1, satellites=9, hdop=1.0))
    est.handle(WheelSpeeds(0.0, 0.0, 0.0, None))
    t = 0.0
    i = 0
    for seconds, v, w in segments:
        for _ in range(round(seconds * RATE)):
            i += 1
            t = i * dt
            x, y, yaw = motion.predict_state(x, y, yaw, v, w, dt)
            hist.append((t, x, y))
            vl, vr = v - w * L2 / 2, v + w * L2 / 2
            est.handle(WheelSpeeds(t, vl, vr, dt))
            if command is not None and i == round(command[0] * RATE):
                est.handle(command[1])
            if i % RATE == 0:
                k = round((t - DELAY) * RATE)  # where the antenna was at the fix's epoch
                _, fx, fy = hist[k]
                fx += rng.normal(0.0, sigma)
                fy += rng.normal(0.0, sigma)
                lat, lon = FRAME.to_geodetic_exact(fx, fy)
                fix = GpsFix(t=t, lat=lat, lon=lon, alt=0.0, quality=1, satellites=9, hdop=1.0)
                est.handle(fix)
                if epoch is not None:
                    est.handle(epoch(fix, v, yaw))
    return yaw


def test_chord_brings_back_a_heading_set_wrong_by_hand():
    """A heading set 180° wrong with a confident sigma: the fixes are refused and the
    position is reset to GPS over and over, which cannot mend the heading; two chords in
    a row refused at the gate reset the heading to the chord. Without chords, the yaw
    estimator or the fix watch (which resets the track onto the fixes and widens the
    heading) find it out."""
    true_yaw = heading_to_yaw(30.0)
    results = {}
    for enabled, gsf, fw in (
        (True, False, False),
        (False, False, False),
        (False, True, False),
        (False, False, True),
    ):
        # Wheels known to agree: with an unknown asymmetry the heading's sigma grows with
        # every metre (0.5 % over 150 m is ±130°), and the second chord is fused instead
        # of imposed; this is about the reset.
        est = Estimator(
            _cfg(
                heading_aiding={"chord_enabled": enabled},
                heading_watch={"gsf_enabled": gsf},
                fix_watch={"enabled": fw},
                noise__before=TRUSTED,
                filter={"wheel_asymmetry_sigma": 0.0},
            )
        )
        wrong = Command(2.0, {"cmd": "set_heading", "deg": 210.0})
        end_yaw = _drive_estimator(
            est, true_yaw, [(2.0, 0.0, 0.0), (150.0, 1.0, 0.0)], command=(2.0, wrong)
        )
        results[enabled, gsf, fw] = (_err_deg(est.ekf.yaw, end_yaw), est.stats)
    err, stats = results[True, False, False]
    # Without chords, yaw estimator or fix watch it stays wrong.
    assert results[False, False, False][0] > 90.0
    assert results[False, False, False][1]["position_resets"] >= 3
    assert stats["chord_rejected"] >= 2
    assert stats["heading_resets"] == 1
    assert err < 3.0
    # The yaw estimator alone (no chords) finds the confident, wrong heading out too.
    err, stats = results[False, True, False]
    assert stats["heading_resets:gsf"] == 1
    assert err < 3.0
    # So does the fix watch alone: the track reset onto the fixes, the heading widened.
    err, stats = results[False, False, True]
    assert stats["fix_watch_resets"] >= 1
    assert err < 3.0


def test_chord_is_fused_only_while_the_heading_is_known_much_worse_than_it():
    """A chord is made of fixes the filter has fused: with the heading known about as
    well as the chord knows it, fusing it would count those fixes twice, so it only
    checks the heading (state and covariance untouched); with the heading unknown
    (beyond chord_fuse_ratio × the chord's sigma) it is fused."""
    est = Estimator(_cfg())
    _drive_estimator(est, 0.3, [(1.0, 0.0, 0.0)])
    assert math.degrees(math.sqrt(est.ekf.cov3()[8])) > 50.0  # the heading unknown
    sd = math.radians(2.0)
    t = est._last_odo_t
    est._chord(t, Chord(t - 10.0, t, 0.3, sd * sd, 8.0, 0.0))
    assert est.stats["chord_used"] == 1
    assert _err_deg(est.ekf.yaw, 0.3) < 0.5
    var = est.ekf.cov3()[8]
    assert var < 1.1 * sd * sd
    # Now the heading is known to ~2°: a chord 1° off (well inside its gate) is a check.
    before = (list(est.ekf.s), list(est.ekf.p_flat))
    est._chord(t, Chord(t - 10.0, t, 0.3 + math.radians(1.0), sd * sd, 8.0, 0.0))
    assert est.stats["chord_used"] == 1
    assert est.stats["chord_checked"] == 1
    assert (list(est.ekf.s), list(est.ekf.p_flat)) == before
    # A chord far off is refused and counted: two in a row reset the heading to it.
    far = 0.3 + math.radians(60.0)
    est._chord(t, Chord(t - 10.0, t, far, sd * sd, 8.0, 0.0))
    assert est.stats["chord_rejected"] == 1
    assert est.stats["heading_resets"] == 0
    est._chord(t, Chord(t - 10.0, t, far, sd * sd, 8.0, 0.0))
    assert est.stats["heading_resets:chord"] == 1
    assert _err_deg(est.ekf.yaw, far) < 1e-9


def test_chord_fixes_a_heading_that_starts_30_degrees_wrong_backwards():
    true_yaw = heading_to_yaw(120.0)
    est = Estimator(
        _cfg(
            filter={
                "initial_heading_deg": yaw_to_heading(true_yaw + math.radians(30.0)),
                "initial_heading_sigma_deg": 30.0,
            },
            noise__before=TRUSTED,
        )
    )
    # Backwards along a straight, a turn, backwards again.
    end_yaw = _drive_estimator(
        est,
        true_yaw,
        [(40.0, -0.8, 0.0), (6.0, -0.5, 0.26), (40.0, -0.8, 0.0), (3.0, -0.5, 0.3)],
        sigma=0.8,
    )
    # Fused while the heading was known worse than the chord; checked (not fused twice)
    # once the fixes had drawn it out.
    assert est.stats["chord_used"] + est.stats["chord_checked"] >= 2
    assert est.stats["chord_rejected"] == 0
    assert _err_deg(est.ekf.yaw, end_yaw) < 3.0


def test_no_chord_on_a_curved_drive():
    est = Estimator(_cfg())
    _drive_estimator(est, 0.0, [(60.0, 0.8, 0.2)])
    assert est.stats["fixes_used"] > 50
    assert est.stats["chord_used"] == 0
    assert est.stats["chord_rejected"] == 0


def test_no_chord_while_the_course_is_fused():
    def epoch(fix, v, yaw):
        course = yaw_to_heading(yaw if v >= 0 else yaw + math.pi)
        return GpsEpoch(
            t=fix.t + 0.5,
            utc=None,
            date=None,
            lat=fix.lat,
            lon=fix.lon,
            alt=0.0,
            quality=1,
            satellites=9,
            hdop=1.0,
            speed_mps=abs(v),
            course_deg=course,
            sigma_lat=None,
            sigma_lon=None,
            status="A",
        )

    est = Estimator(_cfg())
    _drive_estimator(est, 0.5, [(60.0, 0.8, 0.0)], epoch=epoch)
    assert est.stats["course_used"] > 30
    assert est.stats["chord_used"] == 0
    assert est.stats["chord_rejected"] == 0


# -- a simulated GGA-only drive ---------------------------------------------------------


def _rows_route():
    """Rows of a field: 25 m straights joined by U-turns on a 3 m radius."""
    seg = [Segment("stop", 5.0, 0.0, 0.0)]
    w = 0.8 / 3.0
    for k in range(3):
        seg.append(Segment("straight", 31.0, 0.8, 0.8))
        s = 1.0 if k % 2 == 0 else -1.0
        seg.append(Segment("arc", math.pi / w, 0.8 - s * w * L2 / 2, 0.8 + s * w * L2 / 2))
    seg.append(Segment("straight", 31.0, 0.8, 0.8))
    return tuple(seg)


def test_simulated_gga_only_drive_heading_starts_30_degrees_wrong():
    yaw0 = 0.4
    sc = replace(
        presets.gga_only(seed=7, duration_s=150.0),
        route=_rows_route(),
        start_yaw=yaw0,
        calibrate=False,
    )
    # A receiver with little wander (SBAS-like): with the presets' 1.8 m wander over
    # 30 s, a 25 m row cannot show the heading better than ~5° (docs/accuracy.md).
    sc = replace(sc, gps=replace(sc.gps, white_sigma_m=0.8, wander_sigma_m=0.5))
    run = simulate(sc)
    assert not any(b"RMC" in f.payload for f in run.stream("gps"))
    cfg = config.from_dict(
        {
            "datum": run.datum_section(),
            "filter": {
                "initial_heading_deg": yaw_to_heading(yaw0 + math.radians(30.0)),
                "initial_heading_sigma_deg": 30.0,
            },
            "noise": {"before": TRUSTED},
        }
    )
    res = replay_frames(run.frames, cfg, keep=True)
    counters = res.estimator["counters"]
    assert counters.get("chord_used", 0) + counters.get("chord_checked", 0) >= 3
    assert counters.get("course_used", 0) == 0
    # Over the last row (its second half), the heading is within a few degrees.
    t = np.array([p.t for p in res.poses])
    yaw = np.array([p.yaw for p in res.poses])
    _, _, true_yaw = run.truth_at(t)
    err = np.degrees(np.abs(np.remainder(yaw - true_yaw + np.pi, 2 * np.pi) - np.pi))
    last = t > t[-1] - 15.0
    assert float(err[:50].max()) > 25.0  # it did start wrong
    assert float(np.sqrt(np.mean(err[last] ** 2))) < 3.0

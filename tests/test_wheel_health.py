"""A broken encoder is told apart from a pivot and the pose is kept from the fixes
(fusion.wheel_health and the estimator's fallback)."""

import math

import numpy as np
import pytest
from conftest import LAT0, LON0, make_fix

from msd700d import config
from msd700d.fusion.estimator import Estimator
from msd700d.fusion.motion import wrap_angle
from msd700d.fusion.wheel_health import FixVelocity, Pivot, WheelHealth
from msd700d.messages import WheelSpeeds


def _drive(h, t0, t1, left, right, dt=0.02):
    out = []
    for k in range(round((t1 - t0) / dt)):
        t = t0 + k * dt
        out.append(h.on_wheels(t, left(t), right(t)))
    return out


def _noisy(v, seed):
    rng = np.random.default_rng(seed)
    return lambda t: v + float(rng.normal(0.0, 0.01))


def test_a_side_stuck_at_zero_while_the_other_drives_is_implausible_then_recovers():
    h = WheelHealth(stuck_s=3.0, recover_s=1.0)
    assert all(_drive(h, 0.0, 10.0, _noisy(0.8, 1), _noisy(0.8, 2)))
    ok = _drive(h, 10.0, 20.0, lambda t: 0.0, _noisy(0.8, 3))
    first_bad = ok.index(False)
    assert 2.9 <= first_bad * 0.02 <= 3.1  # after the stuck time, not before
    assert not any(ok[first_bad:])
    assert h.status() == "odometry side left implausible" and h.onsets == 1
    ok = _drive(h, 20.0, 25.0, _noisy(0.8, 4), _noisy(0.8, 5))
    back = ok.index(True)
    assert 0.9 <= back * 0.02 <= 1.1 and all(ok[back:])
    assert h.status() == "ok"
    events = h.drain()
    assert [e[1:3] for e in events] == [("left", "implausible"), ("left", "plausible")]
    assert "reads 0 m/s unchanged" in events[0][3] and h.drain() == []


def test_a_saturated_side_is_implausible():
    h = WheelHealth(stuck_s=3.0)
    ok = _drive(h, 0.0, 6.0, _noisy(0.8, 1), lambda t: 2.55)
    assert not ok[-1] and h.status() == "odometry side right implausible"


@pytest.mark.parametrize(
    ("left", "right"),
    [
        (lambda t: 0.0, lambda t: 0.0),  # standing
        (lambda t: 0.5, lambda t: 0.5),  # a quantised constant cruise: both constant
        (lambda t: 0.0, _noisy(0.6, 7)),  # a pivot on the left track...
    ],
)
def test_standing_cruising_and_a_short_pivot_are_plausible(left, right):
    h = WheelHealth(stuck_s=3.0)
    assert all(_drive(h, 0.0, 2.5, left, right))  # ...of 2.5 s
    if left(0.0) == right(0.0):
        assert all(_drive(h, 2.5, 30.0, left, right))


def test_fix_velocity_from_a_line_of_fixes_and_from_the_course():
    v = FixVelocity(span_s=4.0)
    assert v.velocity(0.0) == (0.0, 0.0)
    for k in range(6):
        v.on_fix(float(k), 1.0 * k, 0.5 * k)
    assert v.velocity(5.0) == pytest.approx((1.0, 0.5))
    assert v.along(5.0, 0.0) == pytest.approx(1.0)
    v.on_course(5.0, 2.0, math.pi / 2)
    assert v.velocity(6.0) == pytest.approx((0.0, 2.0), abs=1e-12)
    assert v.velocity(9.5) == (0.0, 0.0)  # the course is stale, the fixes too


def _drive_then_spin(v_drive: float, drive_epoch_t: float) -> Pivot:
    """The good wheel drives at ``v_drive`` until 1 s, then spins the same way at 0.3;
    the receiver's last epoch that saw the drive is at ``drive_epoch_t``."""
    p = Pivot(min_speed_mps=0.1, ratio=0.3)
    driving = (drive_epoch_t, v_drive, 0.0)
    for k in range(80):
        t = 0.02 * k
        v = v_drive if t < 0.99 else 0.3
        p.on_good(t, v)
        sog = driving if t >= drive_epoch_t else None
        assert p.onset(t, v, p.spinning(t, v, sog, 0.0)) == 0.0
    return p


def test_a_spin_seen_late_makes_good_the_turn_it_missed():
    p = _drive_then_spin(0.5, 0.98)
    standing = (1.5, 0.02, -0.01)  # the receiver sees the robot stand at t = 1.5 s
    # The spin shows at the next epoch: its travel since 1 s (the epoch at 0.98 s saw
    # the drive before it), made good once.
    p.on_good(1.6, 0.3)
    assert p.onset(1.6, 0.3, p.spinning(1.6, 0.3, standing, 0.0)) == pytest.approx(0.18)
    p.on_good(1.62, 0.3)
    assert p.spinning(1.62, 0.3, standing, 0.0)
    assert p.onset(1.62, 0.3, True) == 0.0


def test_a_drive_that_becomes_a_spin_the_same_way_makes_good_only_the_spin():
    """broken_encoder, seed 8003: the good wheel drives at 0.6 m/s, then spins the same
    way at 0.3; the epoch that last saw the drive was half a second before the spin, and
    the drive's travel since then was made good as a spin too (143° against 98°)."""
    p = _drive_then_spin(0.6, 0.5)
    p.on_good(1.6, 0.3)
    standing = (1.5, 0.02, -0.01)
    assert p.onset(1.6, 0.3, p.spinning(1.6, 0.3, standing, 0.0)) == pytest.approx(0.18)


def _fix(t, x, y):
    return make_fix(t, x, y)


def test_a_side_standing_while_the_other_drives_is_held_before_it_is_implausible():
    h = WheelHealth(stuck_s=3.0, hold_s=0.5)
    right = _noisy(0.8, 3)
    _drive(h, 0.0, 0.4, lambda t: 0.0, right)
    assert h.held is None  # a moment: a pivot's first instant, or noise
    _drive(h, 0.4, 1.0, lambda t: 0.0, right)
    assert h.held == 0 and h.ok and h.held_for(1.0) > 0.5
    _drive(h, 1.0, 3.5, lambda t: 0.0, right)
    assert not h.ok and h.held is None  # found implausible: no longer merely held


def test_a_hold_longer_than_the_stuck_time_still_finds_the_broken_side():
    h = WheelHealth(stuck_s=3.0, hold_s=100.0)
    _drive(h, 0.0, 3.5, lambda t: 0.0, _noisy(0.8, 4))
    assert not h.ok and h.held is None


def test_a_spin_is_told_by_the_speed_over_ground_at_the_good_wheels_epoch():
    p = Pivot(min_speed_mps=0.1, ratio=0.3)
    for k in range(100):
        p.on_good(0.02 * k, 0.3)
    standing = (1.0, 0.02, -0.01)  # the receiver sees the robot stand at t = 1 s
    assert p.spinning(1.5, 0.3, standing, 0.0)
    assert not p.spinning(1.5, 0.3, (1.0, 0.3, 0.0), 0.0)  # it drives: no spin
    assert not p.spinning(1.5, 0.3, None, 0.0)  # no speed over ground: nothing known
    assert not p.spinning(1.5, -0.3, standing, 0.0)  # the wheel reversed since
    assert not p.spinning(1.5, 0.9, standing, 0.0)  # ...or drives off faster


def _estimator_heading_east():
    """An estimator told it heads east (2°), fixes on time."""
    cfg = config.from_dict(
        {
            "datum": {"lat": LAT0, "lon": LON0, "alt": 0.0},
            "filter": {"initial_heading_deg": 90.0, "initial_heading_sigma_deg": 2.0},
            "gps": {"delay_s": 0.0},
        }
    )
    return Estimator(cfg)


def _pivot_then_dead(seconds_standing):
    """Heading east, driving at 0.6 m/s; at 10 s the left wheel reads 0 for
    ``seconds_standing`` (the right still at 0.6): a pivot on the left track if short,
    an encoder fault if long. Fixes say the robot went on east (a dead encoder)."""
    est = _estimator_heading_east()
    rng = np.random.default_rng(5)
    yaws = []
    for k in range(20 * 50):
        t = k * 0.02
        if k % 50 == 0:
            est.handle(_fix(t, 0.6 * t, 0.0))
        standing = 10.0 <= t < 10.0 + seconds_standing
        left = 0.0 if standing else 0.6 + rng.normal(0, 0.01)
        est.handle(WheelSpeeds(t, left, 0.6 + rng.normal(0, 0.01), None if k == 0 else 0.02))
        yaws.append((t, est.ekf.yaw))
    return est, dict(yaws)


def test_a_dead_encoder_does_not_spin_the_heading_before_it_is_found():
    # Without the hold, 3 s at 0.6/0.325 rad/s would have turned the heading 5.5 rad;
    # the first hold_s of it (0.9 rad) is taken back once the side is held.
    est, yaws = _pivot_then_dead(8.0)
    assert est.stats["odometry_implausible:left"] == 1
    assert max(abs(y) for t, y in yaws.items() if 10.6 <= t < 13.5) < math.radians(10.0)
    assert est.stats["odometry_held_turns"] == 0  # dropped, never made good


def test_a_side_stuck_at_its_limit_stays_held_while_the_robot_stops():
    # The right side saturates (2 m/s, unchanged) while the left drives, then the left
    # slows to a stop: the right is still the stuck one, though neither side changes.
    h = WheelHealth(stuck_s=3.0, hold_s=0.5)
    left = _noisy(0.8, 6)
    _drive(h, 0.0, 1.0, left, lambda t: 2.0)
    assert h.held == 1 and h.ok

    def stopping(t):
        return left(t) * max(0.0, 1.0 - (t - 1.0) / 0.5)

    _drive(h, 1.0, 1.5, stopping, lambda t: 2.0)
    held = [(_drive(h, t, t + 0.5, lambda t: 0.0, lambda t: 2.0), h.held)[1] for t in (1.5, 3, 5)]
    assert held == [1, 1, 1] and h.ok  # held, not found implausible while it stands


def test_a_saturated_encoder_does_not_spin_a_standing_robot():
    """East at 0.8 m/s; at 10 s the right encoder sticks at 2 m/s and at 10.5 s the robot
    stops for 6 s: the odometry then says 6 rad/s of turn (7° a sample), which must stay
    held back while it stands (the fixes alone may move the heading)."""
    est = _estimator_heading_east()
    rng = np.random.default_rng(9)
    steps = []
    x = 0.0
    for k in range(17 * 50):
        t = k * 0.02
        v = 0.8 if t < 10.5 else max(0.0, 0.8 - 1.6 * (t - 10.5))
        x += v * 0.02
        fix = k % 50 == 0
        if fix:
            est.handle(_fix(t, x, 0.0))
        left = v + rng.normal(0, 0.01) if v > 0 else 0.0
        right = 2.0 if t >= 10.0 else v + rng.normal(0, 0.01)
        yaw = est.ekf.yaw
        est.handle(WheelSpeeds(t, left, right, None if k == 0 else 0.02))
        if t >= 11.0 and not fix:
            steps.append(abs(wrap_angle(est.ekf.yaw - yaw)))
    assert est.wheels.held == 1 and est.wheels.ok
    assert max(steps) < math.radians(0.1)


def test_a_velocity_is_known_from_the_receiver_or_from_a_line_well_beyond_its_noise():
    v = FixVelocity(span_s=4.0)
    rng = np.random.default_rng(4)
    # A start from standstill: four 1 Hz fixes of a 1.2 m receiver, the robot moving
    # only over the last. Their line may point anywhere at ±0.4 m/s: not known.
    for k, x in enumerate((0.0, 0.0, 0.0, 0.4)):
        v.on_fix(float(k), x + float(rng.normal(0, 1.2)), float(rng.normal(0, 1.2)), 1.44)
    assert not v.along_known(3.0, 0.0) and not v.along_known(3.0, math.pi)
    # Driving at 1.5 m/s for 5 s, 0.3 m white: known, either way along it.
    v.clear()
    for k in range(6):
        v.on_fix(float(k), 1.5 * k + float(rng.normal(0, 0.3)), 0.0, 0.09)
    assert v.along_known(5.0, 0.0) and v.along_known(5.0, math.pi)
    assert not v.along_known(5.0, math.pi / 2)  # nothing across it
    v.clear()
    v.on_course(5.0, 0.5, 0.0)  # the receiver's Doppler speed and course
    assert v.along_known(6.0, 0.3)


def test_a_dead_encoder_does_not_turn_a_right_heading_round_on_noisy_fixes():
    """broken_encoder, seed 8002: the left side reads zero 93-149 s. At two starts from
    standstill the line through the last fixes pointed backwards and turned a heading
    4° off by 180°, until a course turned it back (heading 22° RMS over the run)."""
    from msd700d.commands.replay import replay_frames
    from msd700d.sim import evaluation, presets, simulate

    run = simulate(presets.preset("broken_encoder", seed=8002, duration_s=300))
    res = replay_frames(run.frames, config.from_dict({"datum": run.datum_section()}), keep=True)
    assert res.estimator["counters"].get("odometry_fallback_heading_flips", 0) == 0
    fused = evaluation.pose_errors("f", run, res.poses, evaluation.scoring_start(run))
    assert fused.heading_rmse_deg < 17.0


def test_a_pivot_on_one_track_is_made_good_when_the_track_moves_again():
    est, yaws = _pivot_then_dead(1.5)
    assert est.stats["odometry_implausible:left"] == 0
    assert est.stats["odometry_held_turns"] == 1
    turn = yaws[12.0] - yaws[9.9]
    # The odometry's 1.5 s pivot (k = 1: 2.8 rad), held back and then applied.
    assert turn == pytest.approx(0.6 / 0.325 * 1.5, rel=0.25)


def test_the_estimator_falls_back_to_the_fixes_and_never_diverges():
    """Driving east at 1 m/s, heading known; from 20 s to 80 s the left encoder reads 0.
    The odometry alone would spin the robot at 3 rad/s; the pose must stay near the
    fixes, the status must say which side, and the wheels count again afterwards."""
    cfg = config.from_dict(
        {
            "datum": {"lat": LAT0, "lon": LON0, "alt": 0.0},
            "filter": {"initial_heading_deg": 90.0},
            "gps": {"delay_s": 0.0},
        }
    )
    est = Estimator(cfg)
    rng = np.random.default_rng(11)
    worst = 0.0
    state = []
    for k in range(120 * 50):
        t = k * 0.02
        x = 1.0 * t
        if k % 50 == 0:
            est.handle(_fix(t, x + rng.normal(0, 0.5), rng.normal(0, 0.5)))
        left = 0.0 if 20.0 <= t < 80.0 else 1.0 + rng.normal(0, 0.01)
        pose = est.handle(WheelSpeeds(t, left, 1.0 + rng.normal(0, 0.01), None if k == 0 else 0.02))
        if pose is not None:
            assert all(math.isfinite(v) for v in (pose.x, pose.y, pose.yaw, *pose.cov))
            if t > 5.0:
                worst = max(worst, math.hypot(pose.x - x, pose.y))
        if k % 500 == 0:
            state.append((t, est.status()["odometry"]))
    assert worst < 4.0
    assert dict(state)[50.0] == "odometry side left implausible"
    assert dict(state)[110.0] == "ok"
    assert est.stats["odometry_implausible:left"] == 1
    assert est.stats["odometry_fallback_steps"] > 50 * 50
    assert est.ekf.noise is est._noise_after or est.ekf.noise is est._noise_before


def test_watching_the_wheels_can_be_switched_off():
    cfg = config.from_dict({"wheel_health": {"enabled": False}})
    h = Estimator(cfg).wheels
    assert all(_drive(h, 0.0, 20.0, lambda t: 0.0, _noisy(0.8, 1)))


@pytest.mark.parametrize("seed", [4, 5])  # zero (even) and saturated (odd) encoders
def test_a_broken_encoder_on_the_simulator_is_found_and_the_track_stays_on_gps(seed):
    from msd700d.commands.replay import replay_frames
    from msd700d.sim import evaluation, presets, simulate

    sc = presets.preset("broken_encoder", seed=seed, duration_s=200)
    run = simulate(sc)
    fault = sc.odo.faults[0]
    res = replay_frames(run.frames, config.from_dict({"datum": run.datum_section()}), keep=True)
    c = res.estimator["counters"]
    assert c[f"odometry_implausible:{fault.side}"] == 1
    assert res.estimator["odometry"] == "ok"  # recovered after the fault
    c0 = sc.clock_start_s
    during = [p for p in res.poses if c0 + fault.start_s + 3.5 <= p.t <= c0 + fault.end_s]
    fused = evaluation.pose_errors("fused", run, during, during[0].t)
    gps = evaluation.gps_errors(run, run.calibration["finish"] + 1.0)
    # During the fault: about raw GPS (the course steers the heading, spins are lost);
    # over the run: better than raw GPS.
    assert fused.rmse < 1.2 * gps.rmse and fused.max < 3.0 * gps.rmse
    whole = evaluation.pose_errors("fused", run, res.poses, run.calibration["finish"] + 1.0)
    assert whole.rmse < gps.rmse


def test_the_transitions_are_warnings_for_the_daemons_log():
    cfg = config.from_dict({"datum": {"lat": LAT0, "lon": LON0, "alt": 0.0}})
    est = Estimator(cfg)
    est.handle(_fix(0.0, 0.0, 0.0))
    rng = np.random.default_rng(2)
    for k in range(1, 500):
        t = 0.02 * k
        left = 0.0 if t < 6.0 else 0.5 + rng.normal(0, 0.01)
        est.handle(WheelSpeeds(t, left, 0.5 + rng.normal(0, 0.01), 0.02))
    msgs = [m for m, _ in est.take_warnings()]
    assert msgs == ["odometry side left implausible", "odometry side left plausible"]


def test_a_spin_the_receiver_shows_late_is_turned_with_a_dead_encoder():
    """broken_encoder, seed 8012: spins while a side is dead, each shown by the speed
    over ground only at the first epoch inside it; their turn until then was lost (the
    heading 16.7° RMS over the run)."""
    from msd700d.commands.replay import replay_frames
    from msd700d.sim import evaluation, presets, simulate

    run = simulate(presets.preset("broken_encoder", seed=8012, duration_s=300))
    res = replay_frames(run.frames, config.from_dict({"datum": run.datum_section()}), keep=True)
    assert res.estimator["counters"].get("odometry_fallback_spins_made_good", 0) >= 1
    fused = evaluation.pose_errors("f", run, res.poses, evaluation.scoring_start(run))
    assert fused.heading_rmse_deg < 13.0

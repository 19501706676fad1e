"""Heading from motion alone (the Gaussian-sum yaw estimator) and the heading watch."""

import math

import numpy as np
import pytest

from msd700d.fusion.heading_watch import HeadingWatch, WatchParams
from msd700d.fusion.motion import wrap_angle
from msd700d.fusion.yaw_gsf import GsfParams, MotionYaw


class _Path:
    """A dead-reckoned odometry path (the chord tracker's role), in its own frame."""

    def __init__(self, t, x, y, psi):
        self.t, self.x, self.y, self.psi = t, x, y, psi

    def pose_at(self, t):
        if t < self.t[0] or t > self.t[-1]:
            return None
        return (
            float(np.interp(t, self.t, self.x)),
            float(np.interp(t, self.t, self.y)),
            float(np.interp(t, self.t, self.psi)),
        )

    def turn_since(self, psi):
        return float(self.psi[-1] - psi)


def _curvy_drive(yaw0, seconds=200.0, rate=20.0):
    """0.7 m/s with the yaw rate swinging ±0.3 rad/s: arcs all the way, no straight."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    w = 0.3 * np.sin(2 * np.pi * t / 40.0)
    psi = np.concatenate([[0.0], np.cumsum(w[:-1]) / rate])
    x = np.concatenate([[0.0], np.cumsum(0.7 * np.cos(psi[:-1])) / rate])
    y = np.concatenate([[0.0], np.cumsum(0.7 * np.sin(psi[:-1])) / rate])
    c, s = math.cos(yaw0), math.sin(yaw0)
    world = (t, 10.0 + c * x - s * y, -5.0 + s * x + c * y, yaw0 + psi)
    return _Path(t, x, y, psi), world


@pytest.mark.parametrize("yaw0_deg", [-170, -60, 20, 135])
def test_gsf_finds_an_unknown_yaw_on_a_curvy_drive(yaw0_deg):
    yaw0 = math.radians(yaw0_deg)
    path, (t, wx, wy, wpsi) = _curvy_drive(yaw0)
    rng = np.random.default_rng(yaw0_deg + 500)
    my = MotionYaw(GsfParams(n_models=8), min_interval_s=0.35, tau_s=30.0)
    yaw = None
    n = 0
    for k in range(0, len(t), 20):  # 1 Hz fixes, 1 m white noise
        zx = wx[k] + rng.normal(0, 1.0)
        zy = wy[k] + rng.normal(0, 1.0)
        got = my.on_fix(float(t[k]), path, zx, zy, 1.0, 0.5)
        if got is not None:
            yaw, n = got, n + 1
    assert n > 150
    err = math.degrees(abs(wrap_angle(yaw - wpsi[-1])))
    assert err < 6.0
    assert my.bank.sigma < math.radians(8.0)
    assert abs(math.degrees(wrap_angle(yaw - wpsi[-1]))) < 3 * math.degrees(my.bank.sigma)


def test_gsf_restarts_when_the_path_does_not_cover_the_fix():
    path, (_t, wx, wy, _) = _curvy_drive(0.3, seconds=20.0)
    my = MotionYaw(GsfParams(), min_interval_s=0.0, tau_s=30.0)
    assert my.on_fix(1.0, path, wx[20], wy[20], 1.0, 0.5) is None  # starts
    assert my.on_fix(2.0, path, wx[40], wy[40], 1.0, 0.5) is not None
    assert my.on_fix(50.0, path, 0.0, 0.0, 1.0, 0.5) is None  # beyond the path: stop
    assert not my.bank.started


def _watch():
    return HeadingWatch(WatchParams(window=10, one_sided_z=3.5), {"course": 5, "chord": 2})


def test_rejected_streak_resets_only_at_its_sources_limit():
    w = _watch()
    for _ in range(4):
        assert w.on_innovation("course", 0.5, 30.0, False) is None
    assert w.trust(0.0) == "suspect"
    assert w.on_innovation("course", 0.5, 30.0, False) == "rejected"
    assert w.on_innovation("chord", 0.5, 30.0, False) is None
    assert w.on_innovation("chord", 0.5, 30.0, False) == "rejected"
    # The compass has no limit: it is never imposed.
    assert all(w.on_innovation("compass", 0.5, 30.0, False) is None for _ in range(20))


def test_one_sided_streak_resets_but_white_innovations_do_not():
    w = _watch()
    got = [w.on_innovation("course", 0.05, 1.5**2, True) for _ in range(10)]
    assert got[:9] == [None] * 9 and got[9] == "one-sided"
    w.reset_done(10.0, "course", "one-sided")
    assert w.trust(20.0) == "reset" and w.trust(50.0) == "ok"
    assert w.stats["heading_resets:course"] == 1
    # A consistent filter's (white) innovations: false alarms at most ~1 in 1000.
    rng = np.random.default_rng(3)
    alarms = 0
    for z in rng.normal(0.0, 1.0, 3000):
        if w.on_innovation("course", float(z) * 0.1, float(z) ** 2, True) is not None:
            alarms += 1
            w.clear()
    assert alarms <= 3


def test_a_one_sided_window_the_updates_have_already_put_right_does_not_reset():
    # A heading 4 sigma off after a spin that slipped, taken out over ten courses: all
    # of one sign, far beyond chance together, but the latest agrees with the heading.
    w = _watch()
    zs = (-4.0, -3.5, -3.0, -2.5, -2.0, -1.5, -1.2, -0.8, -0.5, -0.3)
    got = [w.on_innovation("course", 0.01 * z, z * z, True) for z in zs]
    assert got == [None] * 10
    # Still one-sided, and now an innovation beyond 1 sigma again: a bias after all.
    assert w.on_innovation("course", -0.015, 1.5**2, True) == "one-sided"


def test_a_slip_corrected_by_the_courses_does_not_distrust_the_odometry():
    """slip, seed 8003: a spin that slipped left the heading 65° off; the courses after
    it took that out in 5 s, then the one-sided window reset it by 0.1° and counted a
    wrong heading, which distrusted the odometry for the rest of the run (heading sigma
    30-90°, 1.44 m against 0.60 m)."""
    from msd700d import config
    from msd700d.commands.replay import replay_frames
    from msd700d.sim import evaluation, presets, simulate

    run = simulate(presets.preset("slip", seed=8003, duration_s=300))
    res = replay_frames(run.frames, config.from_dict({"datum": run.datum_section()}), keep=True)
    c = res.estimator["counters"]
    assert c.get("odometry_turn_distrusted", 0) == 0
    fused = evaluation.pose_errors("f", run, res.poses, evaluation.scoring_start(run))
    assert fused.rmse < 1.0


def _alarms(rate_hz: float, block_s: float, seconds: float, rho: float, bias: float = 0.0):
    """One-sided resets of a course at ``rate_hz`` whose normalised innovations are an
    AR(1) of unit variance (``rho`` from one epoch to the next: a receiver's filtered
    Doppler) plus ``bias``; and the time of the first."""
    w = HeadingWatch(WatchParams(window=10, one_sided_z=3.5, block_s=block_s), {"course": 5})
    rng = np.random.default_rng(11)
    e, alarms, first = 0.0, 0, None
    for i in range(int(seconds * rate_hz)):
        e = rho * e + math.sqrt(1.0 - rho * rho) * float(rng.normal())
        z = e + bias
        if w.on_innovation("course", 0.01 * z, z * z, True, i / rate_hz) is not None:
            alarms += 1
            first = i / rate_hz if first is None else first
            w.clear()
    return alarms, first


def test_one_sided_window_is_one_of_time_not_of_counts():
    # The same course noise, 3000 s of it: at 5 Hz the count window (2 s of courses)
    # fired ~3x as often as at 1 Hz; over blocks of 0.75 s no more often than at 1 Hz.
    at_1hz, _ = _alarms(1.0, 0.75, 3000.0, 0.3)
    counted, _ = _alarms(5.0, 0.0, 3000.0, 0.3)
    blocked, _ = _alarms(5.0, 0.75, 3000.0, 0.3)
    assert at_1hz >= 1 and counted >= 2 * at_1hz + 4
    assert blocked <= at_1hz
    # At 1 Hz a block is one course: the test is what it was.
    assert _alarms(1.0, 0.0, 3000.0, 0.3) == _alarms(1.0, 0.75, 3000.0, 0.3)
    # A real bias (the heading 2 sigma off) still fires within ten blocks, ~8 s.
    n, first = _alarms(5.0, 0.75, 20.0, 0.0, bias=2.0)
    assert n >= 1 and first is not None and first <= 8.0


def test_confident_gsf_takes_over_an_unknown_or_contradicted_heading():
    w = _watch()
    s5 = math.radians(4.0) ** 2
    assert w.on_gsf(0.0, 0.0, math.radians(60) ** 2, 1.0, math.radians(20) ** 2) is None
    assert w.on_gsf(0.0, 0.0, math.radians(60) ** 2, 1.0, s5) == "unknown"
    # A confident heading 40° off the estimator's, for longer than gsf_disagree_s.
    small = math.radians(3.0) ** 2
    assert w.on_gsf(0.0, 0.0, small, math.radians(40), s5) is None
    assert w.trust(1.0) == "suspect"
    assert w.on_gsf(11.0, 0.0, small, math.radians(40), s5) == "disagrees with the yaw estimator"


def test_fixes_leaning_to_one_side_of_the_track_are_noticed():
    rng = np.random.default_rng(8)
    w = HeadingWatch(WatchParams(lateral_window=50, lateral_t=4.0, lateral_min_m=0.2), {})
    assert not any(w.on_lateral(float(y)) for y in rng.normal(0.0, 1.0, 2000))
    hits = [w.on_lateral(float(y)) for y in rng.normal(0.8, 1.0, 50)]
    assert hits[-1] and not any(hits[:10])
    # Significant but tiny (an RTK track off by millimetres): not a heading problem.
    w.clear()
    assert not any(w.on_lateral(float(y)) for y in rng.normal(0.01, 0.002, 200))

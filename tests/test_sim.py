"""The simulator: determinism, true kinematics, sensor statistics, the operator's
commands, damage, files, and the document's filter as a baseline on it."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pynmea2
import pytest
from pyproj import Transformer

from msd700d.recording.rawlog import read_log
from msd700d.sim import (
    GpsModel,
    OdometryModel,
    RobotModel,
    Scenario,
    presets,
    read_truth_csv,
    simulate,
    write_run,
)
from msd700d.sim import route as rt
from msd700d.sim.truth import wrap_angle
from tools.document_ekf import DocumentEkf, run_document_ekf

U32 = 1 << 32


def _valid_nmea(line: bytes) -> bool:
    """Independent check of ``$body*hh``."""
    if not (line.startswith(b"$") and len(line) > 4 and line[-3:-2] == b"*"):
        return False
    c = 0
    for b in line[1:-3]:
        c ^= b
    try:
        return int(line[-2:], 16) == c and all(0x20 <= b <= 0x7E for b in line)
    except ValueError:
        return False


def _odom_fields(line: bytes) -> tuple[int, float, float]:
    _, t_ms, vl, vr = line[1:-3].split(b",")
    return int(t_ms), float(vl), float(vr)


def _to_enu(datum: tuple[float, float, float]) -> Transformer:
    lat0, lon0, h0 = datum
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=cart +ellps=WGS84 +step +proj=topocentric "
        f"+ellps=WGS84 +lat_0={lat0} +lon_0={lon0} +h_0={h0}"
    )


@pytest.fixture(scope="module")
def nominal_run():
    return simulate(presets.nominal(seed=5, duration_s=150.0))


# --- determinism ---------------------------------------------------------------------


def test_same_seed_same_frames_other_seed_other_frames() -> None:
    a = simulate(presets.corrupted(seed=11, duration_s=60.0))
    b = simulate(presets.corrupted(seed=11, duration_s=60.0))
    c = simulate(presets.corrupted(seed=12, duration_s=60.0))
    assert a.frames == b.frames
    assert np.array_equal(a.truth.x, b.truth.x) and np.array_equal(a.truth.yaw, b.truth.yaw)
    assert a.corrupted == b.corrupted
    assert a.frames != c.frames


def test_frames_are_ordered_and_microsecond_stamped(nominal_run) -> None:
    ts = [f.t for f in nominal_run.frames]
    assert ts == sorted(ts)
    assert all(type(t) is float and t == round(t, 6) for t in ts)
    assert {f.stream for f in nominal_run.frames} == {"gps", "odo", "ctl"}
    n_odo = len(nominal_run.stream("odo"))
    assert abs(n_odo - 150.0 * 50) <= 1
    assert all(_valid_nmea(f.payload) for f in nominal_run.frames if f.stream != "ctl")


# --- the truth follows the kinematics ------------------------------------------------


def _custom(route, skid: float = 1.0, yaw: float = 0.3) -> Scenario:
    return Scenario(
        name="custom",
        seed=1,
        duration_s=sum(s.duration for s in route),
        start_yaw=yaw,
        start_xy=(2.0, -3.0),
        route=tuple(route),
        robot=RobotModel(skid_factor=skid),
        calibrate=False,
    )


def test_straight_keeps_yaw_and_covers_its_distance() -> None:
    run = simulate(_custom([rt.stop(1.0), rt.straight(10.0, 0.5), rt.stop(3.0)]))
    tr = run.truth
    assert np.ptp(tr.yaw) == 0.0
    # Ramps up and down are symmetric, so the distance is exactly speed * duration.
    assert tr.x[-1] == pytest.approx(2.0 + 5.0 * math.cos(0.3), abs=1e-9)
    assert tr.y[-1] == pytest.approx(-3.0 + 5.0 * math.sin(0.3), abs=1e-9)
    # Every point lies on the line through the start along the heading.
    cross = -(tr.x - 2.0) * math.sin(0.3) + (tr.y + 3.0) * math.cos(0.3)
    assert np.abs(cross).max() < 1e-9


def test_spin_in_place_does_not_translate() -> None:
    route = [rt.stop(1.0), rt.spin(math.pi, 0.3), rt.stop(2.0)]
    run = simulate(_custom(route))
    tr = run.truth
    assert np.abs(tr.x - 2.0).max() < 1e-12 and np.abs(tr.y + 3.0).max() < 1e-12
    assert tr.yaw_unwrapped[-1] - tr.yaw_unwrapped[0] > 3.0


def test_arc_radius_is_the_commanded_one_without_skid() -> None:
    run = simulate(_custom([rt.arc(0.5, 4.0, 2 * math.pi)]))
    tr = run.truth
    # After the ramp (0.6 s) the axle centre is on a circle of radius 4 m.
    steady = (tr.t - tr.t[0] > 1.0) & (tr.t - tr.t[0] < 40.0)
    cx = 2.0 - 4.0 * math.sin(0.3)
    cy = -3.0 + 4.0 * math.cos(0.3)
    r = np.hypot(tr.x[steady] - cx, tr.y[steady] - cy)
    assert np.ptp(r) < 1e-6  # a circle …
    assert abs(r.mean() - 4.0) < 0.1  # … offset a little from the nominal centre by the ramp


def test_skid_factor_scales_the_true_yaw_rate() -> None:
    route = [rt.stop(1.0), rt.spin(math.pi, 0.3), rt.arc(0.6, 5.0, 1.0), rt.stop(2.0)]
    turn = {}
    for skid in (1.0, 1.2, 1.5):
        tr = simulate(_custom(route, skid=skid)).truth
        turn[skid] = tr.yaw_unwrapped[-1] - tr.yaw_unwrapped[0]
    assert turn[1.2] == pytest.approx(turn[1.0] / 1.2, rel=1e-9)
    assert turn[1.5] == pytest.approx(turn[1.0] / 1.5, rel=1e-9)


def test_odometry_reports_wheel_speeds_with_scale_error() -> None:
    route = [rt.stop(1.0), rt.straight(20.0, 0.8), rt.stop(2.0)]
    sc = _custom(route)
    sc = replace(sc, robot=replace(sc.robot, scale_err=0.05), odo=OdometryModel(noise_mps=0.0))
    run = simulate(sc)
    samples = [_odom_fields(f.payload) for f in run.stream("odo")]
    dist = sum((vl + vr) / 2 * 0.02 for _, vl, vr in samples)
    assert dist == pytest.approx(16.0 / 1.05, abs=2e-3)  # 4-decimal speeds
    assert all(vl == vr for _, vl, vr in samples)
    assert samples[0][1:] == (0.0, 0.0)  # a standing robot reports exact zeros


def test_odometry_rate_and_counter_wrap() -> None:
    odo = OdometryModel(rate_hz=100.0, counter_start_ms=U32 - 5_000)
    run = simulate(replace(presets.nominal(seed=2, duration_s=12.0), odo=odo))
    counters = [_odom_fields(f.payload)[0] for f in run.stream("odo")]
    steps = np.diff(np.array(counters, dtype=np.int64))
    assert np.all(steps % U32 == 10)
    assert int(np.sum(steps < 0)) == 1  # wrapped exactly once, ~5 s in
    assert counters[0] >= U32 - 5_000 and counters[-1] < 8_000


# --- GPS ----------------------------------------------------------------------------


def _long_gps(gps: GpsModel, duration: float = 2000.0) -> tuple[np.ndarray, np.ndarray]:
    sc = Scenario(seed=7, duration_s=duration, gps=gps, odo=OdometryModel(rate_hz=5.0))
    fx = simulate(sc).fixes
    return fx.x - fx.x_true, fx.y - fx.y_true


def test_white_gps_error_matches_its_sigma() -> None:
    ex, ey = _long_gps(GpsModel(white_sigma_m=1.3, wander_sigma_m=0.0))
    assert np.std(ex) == pytest.approx(1.3, rel=0.06)
    assert np.std(ey) == pytest.approx(1.3, rel=0.06)
    assert abs(np.corrcoef(ex[1:], ex[:-1])[0, 1]) < 0.1


def test_wandering_gps_error_matches_sigma_and_time_constant() -> None:
    ex, ey = _long_gps(GpsModel(white_sigma_m=0.0, wander_sigma_m=1.8, wander_tau_s=5.0))
    both = np.concatenate([ex, ey])
    assert np.std(both) == pytest.approx(1.8, rel=0.15)
    lag1 = np.mean([np.corrcoef(e[1:], e[:-1])[0, 1] for e in (ex, ey)])
    assert lag1 == pytest.approx(math.exp(-1 / 5.0), abs=0.04)


def test_sentences_carry_the_fixes_time_and_date(nominal_run) -> None:
    run = nominal_run
    to_enu = _to_enu(run.datum)
    ggas = [f for f in run.stream("gps") if f.payload[3:6] == b"GGA"]
    assert len(ggas) == len(run.fixes.x)
    start = run.scenario.start_utc
    for i in (0, 7, len(ggas) - 1):
        msg = pynmea2.parse(ggas[i].payload.decode(), check=True)
        e, n, _ = to_enu.transform(msg.longitude, msg.latitude, run.datum[2])
        assert math.hypot(e - run.fixes.x[i], n - run.fixes.y[i]) < 1e-3
        stamp = datetime.combine(start.date(), msg.timestamp, tzinfo=UTC)
        epoch = run.scenario.clock_start_s + (stamp - start) / timedelta(seconds=1)
        assert epoch == pytest.approx(run.fixes.t_epoch[i], abs=1e-6)
        assert ggas[i].t == pytest.approx(epoch + run.scenario.gps.latency_s, abs=1e-6)
    rmc = next(f for f in run.stream("gps") if f.payload[3:6] == b"RMC")
    assert pynmea2.parse(rmc.payload.decode()).datestamp == start.date()


def test_antenna_offset_latency_and_gst() -> None:
    run = simulate(presets.latency(seed=3, duration_s=40.0))
    fx = run.fixes
    x, y, yaw = run.truth_at(fx.t_epoch)
    assert np.allclose(fx.x_true, x + 0.35 * np.cos(yaw), atol=1e-5)
    assert np.allclose(fx.y_true, y + 0.35 * np.sin(yaw), atol=1e-5)
    assert np.allclose(fx.t_arrival - fx.t_epoch, 0.35, atol=1e-6)
    assert np.allclose(np.diff(fx.t_epoch), 0.2, atol=1e-6)
    kinds = [f.payload[3:6] for f in run.stream("gps")]
    assert kinds[:3] == [b"GGA", b"RMC", b"GST"]
    gst = pynmea2.parse(run.stream("gps")[2].payload.decode(), check=True)
    assert float(gst.std_dev_latitude) == pytest.approx(math.hypot(1.2, 1.8), abs=1e-3)


def test_outages_send_nothing_in_their_windows() -> None:
    sc = presets.outages(seed=4, duration_s=300.0)
    run = simulate(sc)
    t0 = sc.clock_start_s
    assert len(sc.gps.outages) == 2
    gps_t = np.array([f.t for f in run.stream("gps")])
    for a, b in sc.gps.outages:
        assert 20.0 <= b - a <= 40.0
        # The last epoch before the window may still be arriving at its start.
        assert not np.any((gps_t > t0 + a + 1.0) & (gps_t < t0 + b))
        assert np.any((gps_t > t0 + b) & (gps_t < t0 + b + 2.0))  # the receiver comes back
        assert not np.any((run.fixes.t_epoch >= t0 + a) & (run.fixes.t_epoch < t0 + b))


def test_nofix_outage_mode_sends_invalid_sentences() -> None:
    gps = GpsModel(outages=((20.0, 30.0),), outage_mode="nofix")
    run = simulate(Scenario(seed=1, duration_s=40.0, gps=gps))
    inside = [f for f in run.stream("gps") if 1021.0 < f.t < 1030.0]
    assert inside and all(_valid_nmea(f.payload) for f in inside)
    for f in inside:
        msg = pynmea2.parse(f.payload.decode(), check=True)
        if f.payload[3:6] == b"GGA":
            assert msg.gps_qual == 0 and msg.lat == ""
        else:
            assert msg.status == "V"


def test_multipath_jumps_are_big_short_and_after_calibration() -> None:
    run = simulate(presets.multipath(seed=6, duration_s=300.0))
    fx = run.fixes
    err = np.hypot(fx.x - fx.x_true, fx.y - fx.y_true)
    assert fx.multipath.any()
    assert np.all(fx.t_epoch[fx.multipath] > run.calibration["finish"])
    edges = np.diff(fx.multipath.astype(int))
    starts, ends = np.flatnonzero(edges == 1) + 1, np.flatnonzero(edges == -1) + 1
    assert len(starts) == len(ends) >= 5
    assert np.all((ends - starts >= 1) & (ends - starts <= 4))
    assert np.median(err[fx.multipath]) > 12.0 and np.median(err[~fx.multipath]) < 5.0


# --- the operator's commands ---------------------------------------------------------


def test_calibration_commands_match_the_stops(nominal_run) -> None:
    run = nominal_run
    ctl = run.stream("ctl")
    steps = [json.loads(f.payload)["step"] for f in ctl]
    assert steps == ["a", "move", "b", "finish"]
    assert ctl[0].payload == b'{"cmd": "calibrate", "step": "a"}'
    cal = run.calibration
    for begin, end in ((cal["a"], cal["move"]), (cal["b"], cal["finish"])):
        tt = np.linspace(begin, end, 50)
        x, y, _ = run.truth_at(tt)
        assert np.ptp(x) < 1e-9 and np.ptp(y) < 1e-9  # standing still
        assert end - begin >= 10.0  # at 1 Hz, enough fixes to average
    ax, ay, yaw_a = run.truth_at(cal["a"])
    bx, by, yaw_b = run.truth_at(cal["b"])
    assert 17.0 < math.hypot(bx - ax, by - ay) < 21.0
    bend = abs(float(wrap_angle(yaw_b - yaw_a)))
    assert math.radians(1.0) < bend < math.radians(11.0)  # a slight arc, not a straight


# --- damage -------------------------------------------------------------------------


def test_corrupted_lines_are_invalid_and_the_rest_valid() -> None:
    run = simulate(presets.corrupted(seed=8, duration_s=120.0))
    bad = {(t, s) for t, s, _ in run.corrupted}
    frames = [f for f in run.frames if f.stream != "ctl"]
    assert 0.01 < len(bad) / len(frames) < 0.03
    assert {k for _, _, k in run.corrupted} == {"flip", "truncate", "glue"}
    for f in frames:
        assert _valid_nmea(f.payload) != ((f.t, f.stream) in bad), f
        assert b"\n" not in f.payload and b"\r" not in f.payload


# --- files --------------------------------------------------------------------------


def test_log_and_truth_files_round_trip(tmp_path: Path) -> None:
    run = simulate(presets.corrupted(seed=9, duration_s=30.0))
    paths = write_run(run, tmp_path, "r")
    assert paths["log"].read_bytes().startswith(b"# msd700d-log 1\n")
    assert list(read_log(paths["log"])) == run.frames
    truth = read_truth_csv(paths["truth"])
    assert np.allclose(truth.t, run.truth.t) and np.allclose(truth.x, run.truth.x, atol=1e-6)
    assert np.allclose(wrap_angle(truth.yaw - run.truth.yaw), 0.0, atol=1e-8)
    assert paths["fixes"].read_text().splitlines()[1].startswith("t_epoch,")


# --- the document's filter as a baseline --------------------------------------------


def test_document_ekf_tracks_nominal_within_ten_metres() -> None:
    run = simulate(replace(presets.nominal(seed=5, duration_s=150.0), start_yaw=0.6))
    track = run_document_ekf(run.frames, run.datum)
    assert track.calibrated.any()
    x, y, _ = run.truth_at(track.t)
    err = np.hypot(track.x - x, track.y - y)
    assert err[track.calibrated].max() < 10.0
    assert track.t[-1] > run.frames[-1].t - 0.1


def test_document_calibration_is_off_by_pi_southward() -> None:
    # The document's slope-and-sign logic: right heading north of A, π off south of it.
    for yaw0, flipped in ((0.6, False), (2.5, False), (-2.5, True), (-0.6, True)):
        run = simulate(replace(presets.nominal(seed=5, duration_s=70.0), start_yaw=yaw0))
        track = run_document_ekf(run.frames, run.datum)
        i = int(np.argmax(track.calibrated))
        err = abs(float(wrap_angle(track.yaw[i] - run.truth_at(track.t[i])[2])))
        assert (err > math.radians(160)) == flipped, (yaw0, math.degrees(err))
        assert min(err, math.pi - err) < math.radians(15)


def test_document_ekf_modes_and_q() -> None:
    ekf = DocumentEkf()
    assert ekf.step(0, 0.5, 0.5, 0.02, None) is None  # nothing before the first fix
    s = ekf.step(1, 0.5, 0.5, 0.02, (10.0, 20.0))
    assert s is not None and s[2] == pytest.approx(0.0, abs=1e-6)
    p_before = ekf.P[2, 2]
    ekf.step(0, 0.5, 0.5, 0.02, None)
    # The document's heading noise: (σ_odo / L2)² per step, whatever dt is.
    assert ekf.P[2, 2] - p_before == pytest.approx((5.0 / 0.325) ** 2, rel=1e-6)
    with pytest.raises(ValueError):
        ekf.step(1, 0.0, 0.0, 0.02, None)

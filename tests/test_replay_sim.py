"""A simulated drive replayed from its raw log beats raw GPS, and
the heading is right after the A→B calibration; the same log replays byte-identically."""

import hashlib
import io

import numpy as np
import pytest

from msd700d import config
from msd700d.commands.cli import main
from msd700d.commands.replay import replay_file
from msd700d.sim import presets, simulate, write_log


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    run = simulate(presets.nominal(seed=11, duration_s=240))
    path = tmp_path_factory.mktemp("sim") / "nominal.log"
    write_log(run, path)
    return run, path


def _cfg(run):
    return config.from_dict({"datum": run.datum_section()})


def test_fused_track_beats_raw_gps_and_heading_is_right(sim_log):
    run, path = sim_log
    res = replay_file(str(path), _cfg(run), keep=True)
    finish = run.calibration["finish"]
    poses = [p for p in res.poses if p.t > finish + 1.0]
    assert len(poses) > 50 * 100
    assert all(p.calibrated for p in poses)
    t = np.array([p.t for p in poses])
    tx, ty, tyaw = run.truth_at(t)
    err = np.hypot(np.array([p.x for p in poses]) - tx, np.array([p.y for p in poses]) - ty)
    fx = run.fixes
    m = fx.t_arrival > finish + 1.0
    gps_err = np.hypot(fx.x[m] - fx.x_true[m], fx.y[m] - fx.y_true[m])
    fused_rmse = float(np.sqrt(np.mean(err**2)))
    gps_rmse = float(np.sqrt(np.mean(gps_err**2)))
    assert fused_rmse < 0.9 * gps_rmse, (fused_rmse, gps_rmse)
    yaw = np.array([p.yaw for p in poses])
    herr = np.degrees(np.abs((yaw - tyaw + np.pi) % (2 * np.pi) - np.pi))
    assert np.sqrt(np.mean(herr[:500] ** 2)) < 10.0  # right after calibration
    assert np.sqrt(np.mean(herr**2)) < 5.0  # the course keeps it right
    cal = res.estimator["calibration"]["result"]
    # The sigma allows for a wheel asymmetry the odometry hides (calibration.asymmetry_sigma).
    assert cal is not None and cal["sigma_deg"] < 20


def test_replay_is_byte_identical(sim_log, tmp_path):
    run, path = sim_log
    digests = []
    for _ in range(2):
        out = io.BytesIO()
        replay_file(str(path), _cfg(run), out)
        digests.append(hashlib.sha256(out.getvalue()).hexdigest())
        assert out.getvalue().count(b"\n") > 1000
    assert digests[0] == digests[1]


def test_replay_cli_writes_poses_and_a_summary(sim_log, tmp_path, capsys):
    _run, path = sim_log
    out = tmp_path / "poses.jsonl"
    assert main(["replay", str(path), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "frames read:" in err and "calibration: heading" in err
    first = out.read_bytes().split(b"\n", 1)[0]
    from msd700d.protocol.pose_json import decode_pose

    pose = decode_pose(first)
    assert len(pose["cov"]) == 9 and 0 <= pose["heading"] < 360


def test_replay_of_a_missing_file_is_a_clear_error(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nope.log")]) == 2
    assert "cannot replay" in capsys.readouterr().err

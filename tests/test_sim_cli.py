"""`msd700d sim`: the whole main job, as a user runs it; its recording replays identically."""

import subprocess
import sys

import pytest

from msd700d.commands.cli import main

pytestmark = pytest.mark.e2e


def test_sim_runs_scores_records_and_replays_identically(tmp_path):
    rec = tmp_path / "rec"
    out = tmp_path / "poses.jsonl"
    png = tmp_path / "run.png"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "msd700d",
            "sim",
            "--duration",
            "70",
            "--speed",
            "8",
            "--seed",
            "3",
            "--record",
            str(rec),
            "--out",
            str(out),
            "--plot",
            str(png),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "fused (msd700d)" in r.stdout and "raw GPS fixes" in r.stdout
    assert "calibration: heading" in r.stdout
    assert png.stat().st_size > 10_000
    logs = sorted(rec.glob("msd700d-*.log"))
    assert len(logs) == 1
    replayed = tmp_path / "replayed.jsonl"
    assert (
        main(
            [
                "replay",
                str(logs[0]),
                "--config",
                str(rec / "msd700d-sim.toml"),
                "--out",
                str(replayed),
                "--quiet",
            ]
        )
        == 0
    )
    live = out.read_bytes().splitlines()
    assert len(live) > 1000
    assert replayed.read_bytes().splitlines() == live


def test_sim_option_errors(capsys):
    assert main(["sim", "--outage", "40-10"]) == 2
    assert "expected START:END" in capsys.readouterr().err


def test_replay_plot(tmp_path):
    from msd700d.sim import presets, simulate, write_log

    run = simulate(presets.nominal(seed=2, duration_s=40))
    log = tmp_path / "s.log"
    write_log(run, log)
    png = tmp_path / "replay.png"
    assert main(["replay", str(log), "--plot", str(png), "--quiet"]) == 0
    assert png.stat().st_size > 10_000


def test_sim_faster_than_real_time_scores_as_in_process(tmp_path):
    """`msd700d sim --speed 8` stamps the frames in robot seconds, so the daemon's
    time-valued settings mean what they say and the live demo scores as the same run fed
    in process. Before: the stamps ran at wall time, ``gps.delay_s`` (0.15 s) meant 1.2
    robot seconds, each fix and course was fused 1.05 s before its epoch, and a course on
    a turn pulled the heading by ω × 1.05 s (seed 1: 8.6° against 3.3° in process)."""
    from msd700d import config
    from msd700d.recording.rawlog import read_log
    from msd700d.sim import evaluation, presets, simulate

    rec = tmp_path / "rec"
    seed, duration, speed = 1, 150.0, 8.0
    args = ["--duration", str(duration), "--speed", str(speed), "--seed", str(seed)]
    r = subprocess.run(
        [sys.executable, "-m", "msd700d", "sim", *args, "--record", str(rec), "--quiet"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    row = next(line for line in r.stdout.splitlines() if line.startswith("fused (msd700d)"))
    live_m, live_deg = float(row.split()[3]), float(row.split()[-1])

    run = simulate(presets.preset("nominal", seed=seed, duration_s=duration))
    # The outcome: the same run in process (the simulated arrival stamps), the same config.
    fr = evaluation.run_filter(run.frames, config.load(rec / "msd700d-sim.toml"))
    ref = evaluation.pose_errors("in process", run, fr.poses, evaluation.scoring_start(run))
    assert ref.heading_rmse_deg is not None
    # Margins: the live stamps' jitter (tens of ms of robot time at speed 8) moves the
    # heading by tenths of a degree and the position by centimetres.
    assert live_deg < ref.heading_rmse_deg + 1.0, (live_deg, ref.heading_rmse_deg)
    assert live_m < ref.rmse * 1.15, (live_m, ref.rmse)

    # The cause, measured: consecutive fixes' stamps are as far apart as the receiver sent
    # them (robot seconds), not 1/speed of that.
    sim_gga = [f.t for f in run.frames if f.stream == "gps" and b"GGA" in f.payload]
    log = next(rec.glob("msd700d-*.log"))
    live_gga = [f.t for f in read_log(str(log)) if f.stream == "gps" and b"GGA" in f.payload]
    assert len(live_gga) == len(sim_gga) > 100
    gaps = sorted(
        abs((b - a) - (d - c))
        for a, b, c, d in zip(live_gga, live_gga[1:], sim_gga, sim_gga[1:], strict=False)
    )
    # A stamp is late by the pty's and the event loop's wake-up, a few ms of wall time
    # (× speed in robot time); the bug made every gap 0.875 s short.
    assert gaps[len(gaps) // 2] < 0.05, gaps[len(gaps) // 2]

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

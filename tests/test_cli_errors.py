"""Bad input to the commands: one line naming the file and the reason, a non-zero exit,
no traceback, nothing left behind."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest


def _run(*argv: str, tmpdir: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, TMPDIR=str(tmpdir))
    return subprocess.run(
        [sys.executable, "-m", "msd700d", *argv],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=False,
    )


def _one_line_error(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 2, proc
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize(
    "content",
    [os.urandom(3000), b"hello\nworld\n", b"", b"$GPGGA,1,2,3*00\r\n"],
    ids=["random", "text", "empty", "nmea"],
)
def test_replay_refuses_a_file_that_is_not_a_raw_log(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "not-a-log.bin"
    path.write_bytes(content)
    line = _one_line_error(_run("replay", str(path), "-q", tmpdir=tmp_path))
    assert str(path) in line and "not an msd700d raw log" in line


def test_replay_of_a_torn_log_still_replays(tmp_path: Path) -> None:
    path = tmp_path / "torn.log"
    path.write_bytes(b"# msd700d-log 1\n1.000000 odo $ODOM,garbage\n2.0 gps $GPGGA,torn")
    proc = _run("replay", str(path), tmpdir=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "torn last line: 1" in proc.stderr


def test_sim_with_a_missing_config_names_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "missing.toml"
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    line = _one_line_error(_run("sim", "--config", str(missing), tmpdir=scratch))
    assert str(missing) in line and "No such file" in line
    assert not list(scratch.iterdir()), "sim left its temporary directory behind"


def test_sim_with_a_bad_config_leaves_nothing_behind(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[filter]\nnot_a_key = 1\n")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    line = _one_line_error(_run("sim", "--config", str(bad), tmpdir=scratch))
    assert "filter.not_a_key" in line
    assert not list(scratch.iterdir())
    bad.write_text("[gps\n")
    line = _one_line_error(_run("sim", "--config", str(bad), tmpdir=scratch))
    assert "not valid TOML" in line

"""The benchmark scripts still run and print what they promise (tiny runs; their numbers
are not asserted: speed targets live in the scripts, not in tests)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _run(*args: str) -> str:
    r = subprocess.run(
        [sys.executable, str(TOOLS / args[0]), *args[1:]],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return r.stdout


def _numbers(line: str) -> list[float]:
    return [float(x) for x in re.findall(r"\d+(?:\.\d+)?", line.replace(",", ""))]


def test_bench_prints_every_implementation_and_the_replay():
    out = _run("bench.py", "--steps", "300", "--hours", "0.01")
    rows = {line.split("  ")[0]: line for line in out.splitlines()}
    for name in ("msd700d filter (8 states), python core", "document filter", "FilterPy"):
        assert any(k.lower().startswith(name.lower()) for k in rows), out
    core = next(v for k, v in rows.items() if k.startswith("msd700d filter"))  # the daemon's
    predict, update = _numbers(core.split("core", 1)[1])[:2]
    assert predict > 0 and update > 0
    assert "replay of 0.01 h simulated drive" in out
    stages = [line.split()[0] for line in out.split("µs/frame", 1)[1].splitlines()[1:]]
    assert stages[:6] == ["read", "frame", "decode", "filter", "pose", "encode"], out


@pytest.mark.e2e
def test_bench_live_measures_latency_cpu_and_start_up():
    out = _run("bench_live.py", "--seconds", "2")
    assert re.search(r"latency pty write → pose datagram: p50 [\d.]+ ms, p99 [\d.]+ ms", out)
    assert re.search(
        r"daemon CPU [\d.]+ % of one core \(\d+ µs per input line, \d+ % of it in the kernel, "
        r"recording on\)",
        out,
    )
    assert re.search(r"peak RSS [\d.]+ MB", out)
    assert re.search(r"floor, measured alongside: .* takes [\d.]+ % of one core", out), out
    wakeups = re.search(r"per input line: daemon ([\d.]+) wake-ups, ([\d.]+) reads", out)
    assert wakeups and float(wakeups[1]) > 0 and float(wakeups[2]) > 0, out
    stages = [line.split()[0] for line in out.split("µs/frame", 1)[1].splitlines()[1:]]
    assert stages[:7] == ["frame", "decode", "filter", "pose", "encode", "send", "record"], out


def test_bench_rawlog_and_rosserial_run():
    assert "read_log" in _run("bench_rawlog.py", "--seconds", "60")
    out = _run("bench_rosserial.py", "--seconds", "60")
    assert "0 lost to resync" in out


def test_bench_rtcm3_runs():
    out = _run("bench_rtcm3.py", "--mb", "0.05", "--repeat", "1")
    assert re.search(r"msd700d Rtcm3Framer\s+[\d.]+ ms", out), out


def test_heading_episodes_finds_the_first_spin_of_a_skid_run():
    out = _run("heading_episodes.py", "skid_2_0", "7000", "--duration", "120")
    head, *episodes = out.splitlines()
    assert head.startswith("skid_2_0 7000: heading RMSE") and "0.500" in head
    # The first spin after the calibration, before the skid is known: most of the error.
    first = episodes[0]
    assert "spin" in first and _numbers(first.split("share")[1])[0] > 50

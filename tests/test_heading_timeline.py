"""tools/heading_timeline.py: a run's heading error split by time since the first motion
and by how the robot moves, against the filter's sigma."""

import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"
sys.path.insert(0, str(TOOLS))
import heading_timeline as ht  # noqa: E402

from msd700d.messages import Pose  # noqa: E402


class _Truth:
    """Straight east at 1 m/s from t = 0, then standing from t = 250 s on."""

    def at(self, t):
        t = np.asarray(t, dtype=float)
        return np.minimum(t, 250.0), np.zeros_like(t), np.zeros_like(t)


def _run():
    truth = _Truth()
    return SimpleNamespace(
        truth_at=truth.at,
        first_motion_t=0.0,
        scenario=SimpleNamespace(name="synthetic", seed=1),
    )


def _pose(t: float, yaw_err_deg: float, sigma_deg: float, y_err: float) -> Pose:
    var = math.radians(sigma_deg) ** 2
    cov = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, var)
    x = min(t, 250.0)
    return Pose(t, 0.0, 0.0, x, y_err, math.radians(yaw_err_deg), 0.0, cov, True, 0.0)


def test_bins_motion_and_nees_of_a_known_error():
    # 12° off with a 6° sigma in the first scored minute, 4° off with a 4° sigma after;
    # 0.5 m to the left of the track throughout.
    poses = [
        _pose(t, 12.0 if t < 120.0 else 4.0, 6.0 if t < 120.0 else 4.0, 0.5)
        for t in np.arange(60.0, 300.0, 0.5)
    ]
    tl = ht.timeline(_run(), poses, 60.0, 60.0, 4)
    assert [round(b[0], 6) for b in tl.bins] == [12.0, 4.0, 4.0, 4.0]
    assert [round(b[1], 6) for b in tl.bins] == [6.0, 4.0, 4.0, 4.0]
    # Shares of the mean-square error: 144 against 3 x 16.
    assert tl.bins[0][2] == pytest.approx(144.0 / (144.0 + 48.0))
    assert sum(b[2] for b in tl.bins) == pytest.approx(1.0)
    # NEES: (12/6)² for a quarter of the time, 1 for the rest.
    assert tl.nees == pytest.approx(0.25 * 4.0 + 0.75 * 1.0)
    assert tl.heading_rmse == pytest.approx(math.sqrt((144.0 + 48.0) / 4.0))
    # Straight until 250 s, then standing; no arc.
    assert tl.motion["straight"][1] == pytest.approx(190.0 / 240.0, abs=0.01)
    assert tl.motion["standing"][1] == pytest.approx(50.0 / 240.0, abs=0.01)
    assert tl.motion["arc"][1] == 0.0
    assert tl.along_m == pytest.approx(0.0, abs=1e-9)
    assert tl.across_m == pytest.approx(0.5)
    # Were the first bin as good as the rest, the run's heading RMSE would be 4°.
    line = ht.summary([tl], 4)
    assert "if bin 1 = rest  4.00" in line
    assert "NEES 1.75" in line


@pytest.mark.parametrize("preset", ["nocal_gga_1hz"])
def test_cli_prints_a_row_per_preset_and_seed(preset):
    r = subprocess.run(
        [
            sys.executable,
            str(TOOLS / "heading_timeline.py"),
            "--presets",
            preset,
            "--seeds",
            "7000",
            "--duration",
            "130",
            "--bin",
            "35",
            "--per-seed",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("# per bin (s since the first motion, from 60, 95)")
    assert lines[1].startswith(preset) and "if bin 1 = rest" in lines[1]
    assert lines[2].split()[:2] == [preset, "7000"]

"""Writing a simulated run to files: the raw log (the daemon's format, so ``msd700d
replay`` reads it) and the ground truth as CSV."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from msd700d.recording.rawlog import HEADER, format_line
from msd700d.sim.simulate import SimRun
from msd700d.sim.truth import Truth

__all__ = ["read_truth_csv", "write_fixes_csv", "write_log", "write_run", "write_truth_csv"]

_TRUTH_HEADER = "t,x,y,yaw"
_FIXES_HEADER = "t_epoch,t_arrival,x,y,x_true,y_true,multipath,lat,lon"


def write_log(run: SimRun, path: str | os.PathLike[str]) -> None:
    """The run's frames as a raw log (``# msd700d-log 1`` header, one frame a line)."""
    with open(path, "wb") as f:
        f.write(HEADER)
        f.writelines(format_line(frame) for frame in run.frames)


def _comment(run: SimRun) -> str:
    lat, lon, alt = run.datum
    return f"# scenario={run.scenario.name} seed={run.scenario.seed} datum={lat!r},{lon!r},{alt!r}"


def write_truth_csv(run: SimRun, path: str | os.PathLike[str]) -> None:
    """Truth at 100 Hz: t (monotonic s), x, y (m east/north of the datum), yaw (rad,
    CCW from east, wrapped to (−π, π]). The first line is a ``#`` comment naming the
    scenario, seed and datum."""
    tr = run.truth
    data = np.column_stack([tr.t, tr.x, tr.y, tr.yaw])
    _write_csv(path, run, _TRUTH_HEADER, data, ["%.6f", "%.6f", "%.6f", "%.9f"])


def write_fixes_csv(run: SimRun, path: str | os.PathLike[str]) -> None:
    """The reported GNSS fixes with their true antenna positions (see GpsFixes)."""
    fx = run.fixes
    data = np.column_stack(
        [
            fx.t_epoch,
            fx.t_arrival,
            fx.x,
            fx.y,
            fx.x_true,
            fx.y_true,
            fx.multipath.astype(int),
            fx.lat,
            fx.lon,
        ]
    )
    fmt = ["%.6f", "%.6f", "%.4f", "%.4f", "%.4f", "%.4f", "%d", "%.10f", "%.10f"]
    _write_csv(path, run, _FIXES_HEADER, data, fmt)


def _write_csv(
    path: str | os.PathLike[str], run: SimRun, header: str, data: np.ndarray, fmt: list[str]
) -> None:
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write(_comment(run) + "\n" + header + "\n")
        np.savetxt(f, data, fmt=fmt, delimiter=",")


def write_run(run: SimRun, directory: str | os.PathLike[str], stem: str = "sim") -> dict[str, Path]:
    """``<stem>.log``, ``<stem>.truth.csv`` and ``<stem>.fixes.csv`` in ``directory``."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = {
        "log": d / f"{stem}.log",
        "truth": d / f"{stem}.truth.csv",
        "fixes": d / f"{stem}.fixes.csv",
    }
    write_log(run, paths["log"])
    write_truth_csv(run, paths["truth"])
    write_fixes_csv(run, paths["fixes"])
    return paths


def read_truth_csv(path: str | os.PathLike[str]) -> Truth:
    """A :class:`Truth` from :func:`write_truth_csv`'s file."""
    data = np.loadtxt(path, delimiter=",", comments="#", skiprows=2, ndmin=2)
    return Truth(t=data[:, 0], x=data[:, 1], y=data[:, 2], yaw_unwrapped=np.unwrap(data[:, 3]))

"""Plots (optional extra ``plot``): trajectory with covariance ellipses, errors over time."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..messages import Pose
from .evaluation import wrap_array


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise SystemExit("plotting needs matplotlib: pip install 'msd700d[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _ellipses(ax: Any, poses: Sequence[Pose], every_s: float) -> None:
    from matplotlib.patches import Ellipse

    next_t = -math.inf
    for p in poses:
        if p.t < next_t:
            continue
        next_t = p.t + every_s
        a, b, c = p.cov[0], p.cov[1], p.cov[4]
        vals, vecs = np.linalg.eigh(np.array([[a, b], [b, c]]))
        vals = np.sqrt(np.maximum(vals, 0.0)) * 2.0  # 2-sigma
        ang = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
        ax.add_patch(
            Ellipse(
                (p.x, p.y),
                2 * vals[1],
                2 * vals[0],
                angle=ang,
                fill=False,
                color="tab:blue",
                alpha=0.4,
                lw=0.8,
            )
        )


def _finish_trajectory(ax: Any, poses: Sequence[Pose], title: str) -> None:
    ax.plot([p.x for p in poses], [p.y for p in poses], color="tab:blue", lw=1.0, label="fused")
    _ellipses(ax, poses, 5.0)
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.legend(loc="best")
    ax.set_title(title)


def plot_run(run: Any, poses: Sequence[Pose], path: str) -> None:
    """Truth, GPS fixes and the fused track, plus position/heading error over time."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(14, 6.5))
    ax = axes[0]
    tr = run.truth
    ax.plot(tr.x, tr.y, color="k", lw=1.2, label="truth")
    ax.scatter(run.fixes.x, run.fixes.y, s=6, color="tab:orange", label="GPS fixes")
    _finish_trajectory(ax, poses, "trajectory (2σ ellipses every 5 s)")
    t = np.array([p.t for p in poses])
    tx, ty, tyaw = run.truth_at(t)
    err = np.hypot(np.array([p.x for p in poses]) - tx, np.array([p.y for p in poses]) - ty)
    yaw = np.array([p.yaw for p in poses])
    herr = np.degrees(wrap_array(yaw - tyaw))
    f = run.fixes
    gerr = np.hypot(f.x - f.x_true, f.y - f.y_true)
    t0 = run.frames[0].t
    ax = axes[1]
    ax.plot(f.t_arrival - t0, gerr, ".", ms=3, color="tab:orange", label="GPS error [m]")
    ax.plot(t - t0, err, color="tab:blue", label="fused error [m]")
    ax2 = ax.twinx()
    ax2.plot(t - t0, herr, color="tab:green", lw=0.8, label="heading error [°]")
    ax2.set_ylabel("heading error [°]")
    for name, tc in run.calibration.items():
        ax.axvline(tc - t0, color="grey", ls=":", lw=0.8)
        ax.text(tc - t0, ax.get_ylim()[1] * 0.95, name, fontsize=8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position error [m]")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="upper right")
    ax.set_title("errors against ground truth")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_replay(res: Any, path: str, truth_csv: str | None = None) -> None:
    """A replayed log: the fused track with ellipses and its sigmas over time."""
    plt = _pyplot()
    poses = res.poses
    fig, axes = plt.subplots(1, 2, figsize=(14, 6.5))
    ax = axes[0]
    if truth_csv:
        from . import read_truth_csv

        truth = read_truth_csv(truth_csv)
        ax.plot(truth.x, truth.y, color="k", lw=1.2, label="truth")
    if res.fixes:
        ax.scatter(
            [f[1] for f in res.fixes],
            [f[2] for f in res.fixes],
            s=6,
            color="tab:orange",
            label="GPS fixes",
        )
    _finish_trajectory(ax, poses, "replayed trajectory (2σ ellipses every 5 s)")
    if poses:
        t = np.array([p.t for p in poses]) - poses[0].t
        ax = axes[1]
        ax.plot(t, [math.sqrt(p.cov[0]) for p in poses], label="σ east [m]")
        ax.plot(t, [math.sqrt(p.cov[4]) for p in poses], label="σ north [m]")
        ax2 = ax.twinx()
        ax2.plot(
            t,
            [math.degrees(math.sqrt(p.cov[8])) for p in poses],
            color="tab:green",
            label="σ heading [°]",
        )
        ax.set_xlabel("time [s]")
        ax.legend(loc="upper left")
        ax2.legend(loc="upper right")
        ax.set_title("filter uncertainty")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

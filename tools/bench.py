#!/usr/bin/env python3
"""Benchmark the estimator core against a plain numpy EKF and FilterPy, side by side.

    python tools/bench.py [--steps N] [--hours H] [--odo-hz 100] [--gps-hz 10]

Prints µs per predict and per update for:
- msd700d's filter as the daemon runs it (8 states: pose, yaw-rate and speed scales, GPS
  wander, wheel asymmetry; generated Jacobians) on its compiled core, and on the
  pure-Python fallback core,
- the research document's filter in numpy with numerical Jacobians (tools/document_ekf.py),
- FilterPy's ExtendedKalmanFilter driven with the 3-state arc model,
all on the same inputs; then one hour of a simulated drive (100 Hz odometry, 10 Hz
GGA + RMC) through ``msd700d replay``'s code path, next to the document's filter on the
same frames, and the budget of that replay per stage (tools/stage_budget.py).
This is a benchmark, not a test: the numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from document_ekf import DocumentEkf  # noqa: E402

from msd700d import config  # noqa: E402
from msd700d.fusion import augmented, motion  # noqa: E402
from msd700d.fusion.augmented import AugmentedEkf, AugmentedNoise  # noqa: E402

L2, L1 = 0.325, 0.3


def inputs(n: int, seed: int = 1) -> list[tuple[float, float, float, float, float]]:
    rng = np.random.default_rng(seed)
    vl = rng.uniform(0.2, 1.0, n)
    vr = vl + rng.uniform(-0.1, 0.1, n)
    dt = rng.uniform(0.018, 0.022, n)
    zx = rng.normal(0, 2, n)
    zy = rng.normal(0, 2, n)
    return list(zip(vl.tolist(), vr.tolist(), dt.tolist(), zx.tolist(), zy.tolist(), strict=True))


def best_of(fn, repeat: int = 5) -> float:
    """Best wall time of ``fn`` over ``repeat`` runs (the least disturbed one)."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_core(data, cls=AugmentedEkf) -> tuple[float, float]:
    """The daemon's filter: 8 states (pose, yaw-rate and speed scales, GPS wander, wheel
    asymmetry)."""
    e = cls(
        L2,
        L1,
        AugmentedNoise(0.003, 0.005, 1e-5, 0.03, 0.1),
        k_density=1e-6,
        c_density=0.0,
        asym_density=1e-8,
    )
    e.reset([0.0, 0.0, 0.5, 1.0, 1.0, 0.0, 0.0, 0.0], [4.0, 4.0, 0.1, 0.01, 1e-6, 1.0, 1.0, 2.5e-5])
    predict = e.predict
    update = e.update_position
    inv_l2 = 1.0 / L2
    prepared = [
        (0.5 * (vr + vl), (vr - vl) * inv_l2, dt, vl, vr, zx, zy) for vl, vr, dt, zx, zy in data
    ]

    def run_predict():
        for v, w, dt, vl, vr, _zx, _zy in prepared:
            predict(v, w, dt, vl, vr)

    def run_update():
        for _v, _w, _dt, _vl, _vr, zx, zy in prepared:
            update(zx, zy, 4.0)

    n = len(prepared)
    return best_of(run_predict) / n * 1e6, best_of(run_update) / n * 1e6


def bench_document(data) -> tuple[float, float]:
    n = len(data)
    doc = DocumentEkf(L2, L1)
    doc.step(1, 0.0, 0.0, 0.02, (0.0, 0.0))

    def run_predict():
        for vl, vr, dt, _zx, _zy in data:
            doc.step(0, vl, vr, dt, None)

    def run_both():
        for vl, vr, dt, zx, zy in data:
            doc.step(1, vl, vr, dt, (zx, zy))

    t_pred = best_of(run_predict, 3) / n * 1e6
    t_both = best_of(run_both, 3) / n * 1e6
    return t_pred, t_both - t_pred


def bench_filterpy(data) -> tuple[float, float] | None:
    try:
        from filterpy.kalman import ExtendedKalmanFilter
    except ImportError:
        return None

    class ArcEkf(ExtendedKalmanFilter):
        def predict_x(self, u=None):
            v, w, dt = u
            x, y, yaw = self.x[:, 0]
            self.x = np.array([motion.predict_state(x, y, yaw, v, w, dt)]).T

    def hx(x):
        return np.array([[x[0, 0] + L1 * math.cos(x[2, 0])], [x[1, 0] + L1 * math.sin(x[2, 0])]])

    def hj(x):
        yaw = x[2, 0]
        return np.array([[1.0, 0.0, -L1 * math.sin(yaw)], [0.0, 1.0, L1 * math.cos(yaw)]])

    f = ArcEkf(dim_x=3, dim_z=2)
    f.x = np.array([[0.0], [0.0], [0.5]])
    f.P = np.diag([4.0, 4.0, 0.1])
    r = np.eye(2) * 4.0
    zs = [np.array([[zx], [zy]]) for *_, zx, zy in data]

    def run_predict():
        for vl, vr, dt, _zx, _zy in data:
            v, w = motion.body_rates(vl, vr, L2)
            yaw = f.x[2, 0]
            f.F = np.array(motion.state_jacobian(yaw, v, w, dt))
            g = np.array(motion.input_jacobian(yaw, v, w, dt))
            sv, svw, sw = motion.wheel_input_covariance(vl, vr, L2, dt, 0.005, 0.01, 1e-5, 0.1)
            f.Q = g @ np.array([[sv, svw], [svw, sw]]) @ g.T
            f.predict(u=(v, w, dt))

    def run_update():
        for z in zs:
            f.update(z, hj, hx, R=r)

    n = len(data)
    return best_of(run_predict, 3) / n * 1e6, best_of(run_update, 3) / n * 1e6


def simulated_log(path: Path, hours: float, odo_hz: float, gps_hz: float) -> tuple[float, ...]:
    """A simulated drive (GGA + RMC per GPS epoch) as a raw log at ``path``; its datum."""
    import dataclasses

    from msd700d.sim import presets, simulate, write_log

    sc = presets.nominal(seed=3, duration_s=hours * 3600.0)
    sc = dataclasses.replace(
        sc,
        odo=dataclasses.replace(sc.odo, rate_hz=odo_hz),
        gps=dataclasses.replace(sc.gps, rate_hz=gps_hz),
    )
    run = simulate(sc)
    write_log(run, path)
    return run.datum


def bench_replay(hours: float, odo_hz: float, gps_hz: float) -> None:
    """The replay of a simulated drive: whole, per stage, and the document's filter on the
    same frames (both in this process, so start-up is not in either)."""
    from document_ekf import run_document_ekf
    from stage_budget import measure, table

    from msd700d.commands.replay import replay_file
    from msd700d.recording.rawlog import read_log

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "drive.log"
        datum = simulated_log(path, hours, odo_hz, gps_hz)
        cfg = config.from_dict({"datum": dict(zip(("lat", "lon", "alt"), datum, strict=True))})
        size = path.stat().st_size
        # CPU seconds, not wall: the machine may be shared.
        with open(os.devnull, "wb") as out:
            t0 = time.process_time()
            res = replay_file(str(path), cfg, out)
            elapsed = time.process_time() - t0
        t0 = time.process_time()
        run_document_ekf(read_log(path), datum)
        doc = time.process_time() - t0
        lines = path.read_bytes().splitlines(keepends=True)
    frames = res.frames
    print(
        f"replay of {hours:g} h simulated drive ({odo_hz:g} Hz odometry, {gps_hz:g} Hz GGA + "
        f"RMC: {frames} frames, {res.n_poses} poses, {size / 1e6:.1f} MB): {elapsed:.2f} s CPU, "
        f"{elapsed / frames * 1e6:.2f} µs per frame; the document's filter on the same "
        f"frames {doc:.2f} s: {elapsed / doc:.3f}×"
    )
    budget, n, _ = measure(lines, cfg, live=False)
    print(table(budget, n, elapsed, "replay loop, pipeline"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps per timing run")
    ap.add_argument("--hours", type=float, default=1.0, help="replayed drive length")
    ap.add_argument("--odo-hz", type=float, default=100.0, help="replayed odometry rate")
    ap.add_argument("--gps-hz", type=float, default=10.0, help="replayed GPS epoch rate")
    ap.add_argument("--no-replay", action="store_true")
    args = ap.parse_args(argv)

    print(
        f"# {platform.python_implementation()} {platform.python_version()} on "
        f"{platform.machine()}, numpy {np.__version__}"
    )
    data = inputs(args.steps)
    small = data[: max(args.steps // 10, 1000)]
    core = bench_core(data)
    py_core = bench_core(small, augmented.PyAugmentedEkf)
    doc = bench_document(small)
    fp = bench_filterpy(small)
    print(f"{'implementation':44} {'predict µs':>11} {'update µs':>10} {'step µs':>9} {'×ours':>7}")
    rows = [
        (f"msd700d filter ({augmented.N} states), {augmented.IMPLEMENTATION} core", core),
        (f"msd700d filter ({augmented.N} states), Python core", py_core),
        ("document filter (3 states), numpy, num. Jac.", doc),
    ]
    if fp is not None:
        rows.append(("FilterPy EKF, 3-state arc model", fp))
    base = core[0] + core[1]
    for name, (p, u) in rows:
        print(f"{name:44} {p:11.2f} {u:10.2f} {p + u:9.2f} {(p + u) / base:7.1f}")
    if not args.no_replay:
        bench_replay(args.hours, args.odo_hz, args.gps_hz)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

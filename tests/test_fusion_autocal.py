"""``calibrate auto``: stop → straight drive → stop found in the odometry, A→B run alone."""

import json
import math
from dataclasses import replace

import numpy as np

from msd700d import config
from msd700d.commands.replay import replay_frames
from msd700d.messages import Frame
from msd700d.protocol.control import parse_request
from msd700d.sim import presets, simulate
from msd700d.sim.route import arc, stop, straight


def _run(route=None, seed=5, duration=90.0):
    sc = replace(presets.nominal(seed=seed, duration_s=duration), calibrate=False)
    if route is not None:
        sc = replace(sc, route=route)
    run = simulate(sc)
    t_auto = run.frames[0].t + 2.5
    body = json.dumps({"cmd": "calibrate", "step": "auto"}).encode()
    assert parse_request(body)["step"] == "auto"
    frames = sorted([*run.frames, Frame(t_auto, "ctl", body)], key=lambda f: f.t)
    cfg = config.from_dict({"datum": run.datum_section(), "heading_aiding": {"enabled": False}})
    return run, replay_frames(frames, cfg, keep=True)


def test_auto_calibration_runs_a_to_b_by_itself():
    run, res = _run()
    est = res.pipeline.estimator
    assert est.calibrated
    cal = res.estimator["calibration"]
    assert cal["auto"]["state"] == "done", cal["auto"]
    assert cal["result"]["baseline_m"] > 15
    done = next(p.t for p in res.poses if p.calibrated)
    ps = [p for p in res.poses if done <= p.t < done + 5]
    _tx, _ty, tyaw = run.truth_at(np.array([p.t for p in ps]))
    err = np.degrees(np.abs((np.array([p.yaw for p in ps]) - tyaw + np.pi) % (2 * np.pi) - np.pi))
    # The heading is as good as the calibration says (its sigma allows for a wheel
    # asymmetry the odometry's turn A→B may hide).
    assert err.max() < 2.0 * cal["result"]["sigma_deg"] < 40.0


def test_a_turning_drive_is_not_taken_as_a_baseline():
    # Stop, a 90° arc, stop, then a straight drive and a stop: only the second counts.
    route = (
        stop(10.0),
        arc(0.6, 6.0, math.pi / 2),
        stop(10.0),
        straight(30.0, 0.7),
        stop(15.0),
    )
    _, res = _run(route=route, duration=85.0)
    cal = res.estimator["calibration"]
    assert res.pipeline.estimator.calibrated
    assert any("not a baseline" in e for e in res.pipeline.estimator.auto.events)
    assert cal["result"]["baseline_m"] > 15

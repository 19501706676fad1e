"""``msd700d export --mcap``: read back with the mcap reader, checked against replay."""

from __future__ import annotations

import io
import json
import math
import sys

import pytest

from msd700d import config
from msd700d.commands.cli import main
from msd700d.commands.replay import replay_file
from msd700d.protocol.pose_json import decode_pose
from msd700d.sim import presets, simulate, write_log
from msd700d.sinks import foxglove_messages as fm

reader = pytest.importorskip("mcap.reader")


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    run = simulate(presets.nominal(seed=5, duration_s=75))
    root = tmp_path_factory.mktemp("export")
    log = root / "run.log"
    write_log(run, log)
    cfg_path = root / "msd700d.toml"
    datum = run.datum_section()
    cfg_path.write_text("[datum]\n" + "".join(f"{k} = {v!r}\n" for k, v in datum.items()))
    return run, log, cfg_path


def _read(path):
    with open(path, "rb") as f:
        r = reader.make_reader(f)
        summary = r.get_summary()
        out = [
            (ch.topic, sch.name, msg.log_time, json.loads(msg.data))
            for sch, ch, msg in r.iter_messages(log_time_order=False)
        ]
    return summary, out


def test_export_is_replay_on_foxglove_channels(sim_log, tmp_path):
    run, log, cfg_path = sim_log
    out = tmp_path / "run.mcap"
    assert main(["export", str(log), "--config", str(cfg_path), "--mcap", str(out), "-q"]) == 0
    summary, msgs = _read(out)

    # Every channel is declared with its schema, JSON-encoded.
    topics = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert topics == {c.topic: c.schema for c in fm.CHANNELS}
    assert {ch.message_encoding for ch in summary.channels.values()} == {"json"}
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}

    # Log times from the log, in file order.
    times = [t for _, _, t, _ in msgs]
    assert times == sorted(times)
    assert times[0] >= round(run.frames[0].t * 1e9)

    # The fused fixes are replay's poses, one for one.
    replayed = io.BytesIO()
    replay_file(str(log), config.load(str(cfg_path)), replayed)
    poses = [decode_pose(line) for line in replayed.getvalue().splitlines()]
    by = {}
    for topic, _, _, m in msgs:
        by.setdefault(topic, []).append(m)
    fused, pose, tf = by["/fix/fused"], by["/pose"], by["/tf"]
    assert len(fused) == len(pose) == len(tf) == len(poses) > 3000
    for p, f, q, x in zip(poses, fused, pose, tf, strict=True):
        assert f["timestamp"]["sec"] + f["timestamp"]["nsec"] * 1e-9 == pytest.approx(
            p["t"], abs=1e-6
        )
        assert (f["latitude"], f["longitude"]) == pytest.approx((p["lat"], p["lon"]), abs=1e-9)
        c = f["position_covariance"]
        assert (c[0], c[1], c[4]) == pytest.approx(
            (p["cov"][0], p["cov"][1], p["cov"][4]), rel=1e-5, abs=1e-9
        )
        assert q["pose"]["position"]["x"] == pytest.approx(p["x"], abs=1e-4)
        assert 2 * math.atan2(x["rotation"]["z"], x["rotation"]["w"]) == pytest.approx(
            p["yaw"], abs=1e-5
        )
    assert fused[-1]["altitude"] != 0.0 and c[8] > 0  # the smoothed height and its variance

    # The raw frames, as text, one per frame of each stream; wheels and fixes decoded.
    n_gps, n_odo = len(run.stream("gps")), len(run.stream("odo"))
    assert len(by["/raw/gps"]) == n_gps and len(by["/raw/odo"]) == n_odo
    assert by["/raw/gps"][0]["text"].startswith("$")
    assert len(by["/odom/wheels"]) == n_odo
    assert 0 < len(by["/fix/raw"]) <= n_gps
    # Status about once a second of log time, calibration events as logs.
    span = poses[-1]["t"] - poses[0]["t"]
    assert abs(len(by["/status"]) - span) <= 2
    assert by["/status"][-1]["calibrated"] is True
    texts = [m["message"] for m in by["/log"]]
    assert any("calibrate" in t for t in texts) and any("heading calibrated" in t for t in texts)


def test_export_of_a_missing_log_says_why(tmp_path, capsys):
    missing = tmp_path / "missing.log"
    assert main(["export", str(missing), "--mcap", str(tmp_path / "x.mcap"), "-q"]) == 2
    assert "cannot export" in capsys.readouterr().err


def test_export_without_the_mcap_package_says_how_to_get_it(sim_log, tmp_path, capsys, monkeypatch):
    _, log, cfg_path = sim_log
    monkeypatch.setitem(sys.modules, "mcap.writer", None)
    out = tmp_path / "x.mcap"
    assert main(["export", str(log), "-c", str(cfg_path), "--mcap", str(out), "-q"]) == 2
    assert "msd700d[mcap]" in capsys.readouterr().err and not out.exists()

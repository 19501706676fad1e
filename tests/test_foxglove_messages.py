"""The Foxglove channels' messages (pure) and the config check for the live view."""

import importlib.util
import math

import pytest

from msd700d import config
from msd700d.messages import Command, GpsFix, Pose, WheelSpeeds
from msd700d.sinks import foxglove_messages as fm


def _pose(t, calibrated=False):
    return Pose(
        t,
        -6.89,
        107.61,
        3.0,
        4.0,
        math.pi / 2,
        0.0,
        (2.0, 0.5, 0, 0.5, 1.0, 0, 0, 0, 0.01),
        calibrated,
        0.1,
    )


def test_a_pose_on_the_map_and_in_3d():
    f = fm.fused_fix(_pose(12.5), (700.0, 2.0))
    assert f["timestamp"] == {"sec": 12, "nsec": 500_000_000}
    assert f["position_covariance"] == [2.0, 0.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0, 4.0]
    assert f["altitude"] == 700.0 and f["position_covariance_type"] == 3
    tf = fm.frame_transform(_pose(1.0))
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("enu", "base_link")
    q = tf["rotation"]
    assert (q["z"], q["w"]) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5)))  # facing north
    raw = fm.raw_fix(GpsFix(t=1.0, lat=1.0, lon=2.0))
    assert raw["position_covariance_type"] == 0 and raw["altitude"] == 0.0


def test_run_messages_status_once_a_second_and_events_as_logs():
    run = fm.RunMessages(offset=100.0)
    out = []
    for i in range(300):
        t = i * 0.01
        msgs = [WheelSpeeds(t, 0.5, 0.5, 0.01)]
        if i == 150:
            msgs.append(Command(t, {"cmd": "calibrate", "step": "finish"}))
        out += run.on_messages(msgs, [_pose(t, calibrated=i >= 200)], dict, lambda t: None)
    topics = [o[0] for o in out]
    assert topics.count("/status") == 3 and topics.count("/pose") == 300
    logs = [o[2]["message"] for o in out if o[0] == "/log"]
    assert logs == ["control: cmd=calibrate step=finish", "heading calibrated: 0.00°"]
    assert out[0][2]["timestamp"]["sec"] == 100  # the offset maps the clock


def test_every_channel_has_a_schema():
    for ch in fm.CHANNELS:
        assert fm.SCHEMAS[ch.schema]["title"] == ch.schema
        assert fm.schema_json(ch.schema).startswith(b"{")


def test_live_view_without_the_sdk_is_one_clear_config_error(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name.startswith("foxglove") else real(name, *a),
    )
    with pytest.raises(config.ConfigError) as e:
        config.from_dict({"output": {"foxglove": "127.0.0.1:8765"}})
    assert "output.foxglove" in str(e.value) and "msd700d[foxglove]" in str(e.value)
    assert config.from_dict({"output": {"foxglove": ""}}).output.foxglove == ""
    with pytest.raises(config.ConfigError, match="host:port"):
        config.from_dict({"output": {"foxglove": "8765"}})

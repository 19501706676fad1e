"""msd700ctl's human-readable status covers what an operator needs to see."""

from msd700d.commands.ctl import _fmt_status


def _port(**extra):
    return {
        "state": "waiting",
        "frames": 0,
        "silent": True,
        "last_error": "[Errno 2] No such file or directory: '/dev/msd700-motor'",
        "decoded": {"used": 0, "ignored": {}, "rejected": {"checksum": 3}},
        **extra,
    }


def test_status_text():
    st = {
        "version": "0.1.0",
        "uptime_s": 12.0,
        "pose": None,
        "fix": None,
        "gps_silent": True,
        "estimator": {
            "initialised": False,
            "calibrated": False,
            "calibration": {
                "state": "idle",
                "fixes_a": 0,
                "fixes_b": 0,
                "distance_m": 0.0,
                "dyaw_deg": 0.0,
                "result": None,
            },
        },
        "ports": {
            "gps": _port(),
            "odo": _port(
                rosserial={
                    "state": "negotiating",
                    "hardware_state_id": None,
                    "layout": None,
                    "last_time_request_age_s": None,
                }
            ),
        },
        "queue_depth": 0,
        "recording": {"active": False, "path": None, "error": "disk full"},
    }
    text = _fmt_status(st)
    assert "waiting for the first fix, heading NOT calibrated" in text
    assert "(SILENT)" in text and "rejected: checksum 3" in text
    assert "last error: [Errno 2] No such file" in text
    assert "rosserial negotiating" in text
    assert "NOT recording (disk full)" in text


def test_status_text_shows_the_learnt_scales_and_where_they_are_kept():
    st = {
        "version": "0.1.0",
        "filter_core": "c",
        "uptime_s": 5.0,
        "estimator": {
            "initialised": True,
            "calibrated": False,
            "yaw_rate_scale": 0.667,
            "effective_track_m": 0.487,
            "speed_scale": 1.031,
        },
        "learned_state": {
            "path": "/var/lib/msd700d/learned.json",
            "loaded": {"yaw_rate_scale": 0.667},
            "saves": 2,
            "error": None,
        },
    }
    text = _fmt_status(st)
    assert "filter core c" in text
    assert "yaw-rate scale 0.667 (effective track 0.487 m), speed scale 1.031" in text
    assert "kept in /var/lib/msd700d/learned.json (started from it, 2 saves)" in text
    st["learned_state"] |= {"loaded": None, "error": "is not JSON"}
    assert "(NOT used: is not JSON)" in _fmt_status(st)

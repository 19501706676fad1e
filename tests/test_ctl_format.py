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


def test_status_text_shows_the_asymmetry_a_bound_and_a_turn_at_standstill():
    est = {
        "initialised": True,
        "calibrated": True,
        "yaw_rate_scale": 1.5,
        "effective_track_m": 0.217,
        "speed_scale": 1.0,
        "wheel_asymmetry": -0.0183,
        "sigma_wheel_asymmetry": 0.0011,
        "at_bound": ["yaw_rate_scale"],
        "odometry_turning_at_standstill": {"windows": 12, "last_yaw_rate_deg_s": 7.05},
    }
    text = _fmt_status({"version": "0.1.0", "uptime_s": 5.0, "estimator": est})
    assert "wheel asymmetry -1.83 % (± 0.11 %)" in text
    assert "AT BOUND (held there, check the robot): yaw_rate_scale" in text
    assert "reports turning at standstill (12 s, last 7.05 °/s)" in text


def test_status_text_shows_the_heading_trust():
    from msd700d import config
    from msd700d.fusion.estimator import Estimator
    from msd700d.messages import GpsFix

    est = Estimator(config.from_dict({"datum": {"lat": -6.9, "lon": 107.6}}))
    est.handle(GpsFix(1.0, -6.9, 107.6, None, 1, 9, 0.9))
    est._reset_heading(1.0, "course", "one-sided", 0.3, 0.01)
    text = _fmt_status({"version": "0.1.0", "uptime_s": 2.0, "estimator": est.status()})
    assert "heading   trust reset, 1 resets (last course: one-sided)" in text


def test_status_text_shows_the_receiver_model_consistency_and_a_broken_wheel():
    est = {
        "initialised": True,
        "calibrated": True,
        "receiver_model": {
            "learning": True,
            "fixes": 300,
            "applied": True,
            "white_share": 0.05,
            "wander_share": 1.2,
            "wander_tau_s": 96.0,
            "at_bound": ["white"],
            "white_sigma_m": 0.45,
            "wander_sigma_m": 2.19,
        },
        "consistency": {
            "fixes": 100,
            "nis_per_dof": 1.62,
            "band_95": [0.81, 1.21],
            "verdict": "optimistic",
        },
        "odometry": "odometry side left implausible",
    }
    text = _fmt_status({"version": "0.1.0", "uptime_s": 1.0, "estimator": est})
    assert (
        "receiver  white 0.050 / wander 1.200 of the fix variance (0.45 m / 2.19 m), "
        "wander tau 96 s (learnt, 300 fixes, AT BOUND: white)"
    ) in text
    assert "fix NIS/dof 1.62 over 100 fixes (95 % band 0.81..1.21): optimistic" in text
    assert "odometry  odometry side left implausible  (pose from the fixes)" in text
    assert "the odometry's track is" not in text
    est["receiver_model"] |= {
        "dead_reckoning_ok": False,
        "dead_reckoning_heading_error_deg": -21.3,
        "dead_reckoning_scale_error": 0.012,
    }
    assert "track is -21.3° / +1.2 % off the fixes'" in _fmt_status({"estimator": est})
    est["consistency"] = {"fixes": 3, "nis_per_dof": None, "band_95": None, "verdict": "unknown"}
    assert "consistency  unknown yet (3 fixes)" in _fmt_status({"estimator": est})


def test_status_text_shows_ntrip_state_and_error():
    ntrip = {
        "state": "error",
        "caster": "caster.example:2101",
        "mountpoint": "MYBASE",
        "protocol": None,
        "last_error": "caster.example:2101/MYBASE: HTTP 401 Unauthorized: wrong user or password",
        "http_status": 401,
        "connects": 3,
        "bytes": 0,
        "frames": 0,
        "crc_errors": 0,
        "dropped_frames": 0,
        "last_correction_age_s": None,
        "message_types": {},
    }
    text = _fmt_status({"ntrip": ntrip})
    assert "ntrip     error from caster.example:2101/MYBASE: 0 frames" in text
    assert "last never" in text and "3 connects" in text
    assert "last error: caster.example:2101/MYBASE: HTTP 401 Unauthorized" in text
    streaming = {**ntrip, "state": "streaming", "protocol": "v1", "frames": 12, "bytes": 900}
    streaming |= {"last_correction_age_s": 0.25, "message_types": {"1005": 2, "1074": 10}}
    text = _fmt_status({"ntrip": streaming})
    assert "streaming from caster.example:2101/MYBASE (v1): 12 frames (1005 x2, 1074 x10)" in text
    assert "last 0.2 s ago" in text or "last 0.3 s ago" in text
    assert "ntrip" not in _fmt_status({"ntrip": {"state": "off"}})

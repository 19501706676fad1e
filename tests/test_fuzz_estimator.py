"""The estimator takes any sequence of well-formed messages without raising, and every
pose it gives is finite (hypothesis; both filter cores): odometry steps of any dt (none,
zero, tiny, the decoders' maximum), wheel speeds up to the limit, fixes anywhere near the
datum with any quality and sigma, epochs with or without speed and course, compass
headings, and the operator's commands in any order."""

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from msd700d import config
from msd700d.fusion import augmented, estimator
from msd700d.messages import Command, GpsEpoch, GpsFix, Heading, WheelSpeeds

LAT, LON = -6.8915, 107.6107
finite = st.floats(allow_nan=False, allow_infinity=False)
speed = st.floats(-3.0, 3.0)
dt = st.one_of(st.none(), st.just(0.0), st.floats(1e-6, 0.5))
odo = st.builds(lambda vl, vr, d: ("odo", vl, vr, d), speed, speed, dt)
fix = st.builds(
    lambda dn, de, q, sig: ("fix", dn, de, q, sig),
    st.floats(-1e-3, 1e-3),
    st.floats(-1e-3, 1e-3),
    st.sampled_from([0, 1, 2, 4, 5, 6, None]),
    st.one_of(st.none(), st.floats(0.01, 50.0)),
)
epoch = st.builds(
    lambda v, c: ("epoch", v, c),
    st.one_of(st.none(), st.floats(0.0, 5.0)),
    st.one_of(st.none(), st.floats(0.0, 359.99)),
)
compass = st.builds(lambda h, s: ("compass", h, s), st.floats(0.0, 359.99), st.floats(0.5, 90))
command = st.sampled_from(
    [{"cmd": "calibrate", "step": s} for s in ("a", "move", "b", "finish", "abort", "auto")]
    + [{"cmd": "set_heading", "deg": 123.0}, {"cmd": "reset"}, {"cmd": "status"}]
).map(lambda body: ("cmd", body))
events = st.lists(st.one_of(odo, odo, odo, odo, fix, epoch, compass, command), max_size=300)
# Receive times: usually 20 ms apart, sometimes equal, a step back (a log spliced by hand)
# or a long silence.
steps = st.lists(st.sampled_from([0.02, 0.02, 0.02, 0.0, -0.05, 7.0]), min_size=300, max_size=300)


def _run(seq, core, dts=None):
    cfg = config.from_dict({"datum": {"lat": LAT, "lon": LON, "alt": 0.0}, "gps": {"delay_s": 0.2}})
    est = estimator.Estimator(cfg, core)
    assert type(est.ekf) is core
    t = 100.0
    poses = []
    for i, ev in enumerate(seq):
        t += 0.02 if dts is None else dts[i]
        kind = ev[0]
        if kind == "odo":
            msg = WheelSpeeds(t, ev[1], ev[2], ev[3])
        elif kind == "fix":
            _, dn, de, q, sig = ev
            msg = GpsFix(
                t=t,
                lat=LAT + dn,
                lon=LON + de,
                alt=0.0,
                quality=q,
                satellites=8,
                hdop=1.0,
                sigma_lat=sig,
                sigma_lon=sig,
            )
        elif kind == "epoch":
            msg = GpsEpoch(
                t=t,
                utc=None,
                date=None,
                lat=LAT,
                lon=LON,
                alt=0.0,
                quality=1,
                satellites=8,
                hdop=1.0,
                speed_mps=ev[1],
                course_deg=ev[2],
            )
        elif kind == "compass":
            msg = Heading(t, ev[1], ev[2])
        else:
            msg = Command(t, ev[1])
        pose = est.handle(msg)
        if pose is not None:
            poses.append(pose)
    for p in poses:
        assert all(math.isfinite(v) for v in (p.x, p.y, p.yaw, p.heading, *p.cov)), p
    est.status()  # and the status renders
    return poses


CORES = [augmented.PyAugmentedEkf]
if augmented.IMPLEMENTATION == "c":
    CORES.append(augmented.CAugmentedEkf)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events)
def test_any_message_sequence_gives_finite_poses_on_each_core(seq):
    for core in CORES:
        _run(seq, core)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events, steps)
def test_receive_times_that_stall_step_back_or_jump(seq, dts):
    for core in CORES:
        _run(seq, core, dts)

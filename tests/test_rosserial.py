"""rosserial codec: frames built by hand from the format description, garbage, split reads,
wrong checksums, TopicInfo, HardwareState v1/v2, pulses → wheel speeds, the host's duties."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d import config
from msd700d.messages import Frame
from msd700d.pipeline import Decoders, Pipeline
from msd700d.protocol import rosserial as rs
from msd700d.protocol.rosserial_host import RosserialHost, time_reply


def hand_frame(topic: int, payload: bytes) -> bytes:
    """Straight from the wire description, independent of encode_frame."""
    n = len(payload)
    lo, hi = n % 256, n // 256
    tlo, thi = topic % 256, topic // 256
    lenchk = 255 - ((lo + hi) % 256)
    msgchk = 255 - ((tlo + thi + sum(payload)) % 256)
    return bytes([0xFF, 0xFE, lo, hi, lenchk, tlo, thi]) + payload + bytes([msgchk])


def hand_string(s: str) -> bytes:
    return struct.pack("<I", len(s)) + s.encode()


def hand_topic_info(tid: int, name: str, mtype: str, md5: str, size: int = 512) -> bytes:
    return (
        struct.pack("<H", tid)
        + hand_string(name)
        + hand_string(mtype)
        + hand_string(md5)
        + struct.pack("<i", size)
    )


def hand_state_v1(right: int, left: int, heading: float = 0.0) -> bytes:
    """22 fields: 8 ultrasonic floats, int32 right, int32 left, heading pitch roll,
    acc xyz, gyr xyz, mag xyz — 88 bytes."""
    out = b"".join(struct.pack("<f", 0.0) for _ in range(8))
    out += struct.pack("<i", right) + struct.pack("<i", left)
    out += struct.pack("<f", heading)
    out += b"".join(struct.pack("<f", float(i)) for i in range(11))
    return out


def hand_state_v2(right: int, left: int) -> bytes:
    return hand_state_v1(right, left) + struct.pack("<4f", 5.0, 0.1, 2.0, 0.5)


V1_MD5 = "83d55bb473af3c26f97964977e72f906"
V2_MD5 = "e499f21037386982b28d03e8aed8e043"
HW_INFO = hand_frame(0, hand_topic_info(125, "hardware_state", "msd700_msg/HardwareState", V1_MD5))


# -- framing ---------------------------------------------------------------------------------


def test_encode_matches_the_wire_description():
    assert rs.REQUEST_TOPICS == bytes.fromhex("fffe0000ff0000ff")
    payload = bytes(range(40))
    assert rs.encode_frame(125, payload) == hand_frame(125, payload)
    assert len(hand_state_v1(0, 0)) == 88 and len(hand_state_v2(0, 0)) == 104


def test_classify_good_and_each_bad_reason():
    good = hand_frame(125, b"abc")
    assert rs.classify(good) == rs.RawFrame(125, b"abc")
    bad_len = bytearray(good)
    bad_len[4] ^= 1
    assert rs.classify(bytes(bad_len)) == "length_checksum"
    bad_msg = bytearray(good)
    bad_msg[-2] ^= 1
    assert rs.classify(bytes(bad_msg)) == "checksum"
    assert rs.classify(good[:-2]) == "truncated"
    assert rs.classify(good[:3]) == "truncated"
    assert rs.classify(b"12.50\t3.00\t\r\n") == "text"
    assert rs.classify(b"\x00\x81\xff") == "garbage"
    huge = bytes([0xFF, 0xFE, 0x00, 0x08, 0xF7])  # 2048 bytes announced
    assert rs.classify(huge) == "length"


def test_splitter_garbage_text_and_frames():
    a, b = hand_frame(125, hand_state_v1(1, 2)), hand_frame(10, b"")
    stream = b"\x00\x13junk" + a + b"1.00\t2.00\t\r\n" + b
    sp = rs.FrameSplitter()
    units = sp.feed(stream)
    assert units == [b"\x00\x13junk", a, b"1.00\t2.00\t\r\n", b]
    assert sp.tally == {"used": 2, "rejected:garbage": 1, "rejected:text": 1}


def test_split_reads_byte_by_byte_give_the_same_units():
    stream = b"xx" + HW_INFO + hand_frame(125, hand_state_v1(7, 8)) + b"\xff" + rs.REQUEST_TOPICS
    whole = rs.FrameSplitter().feed(stream)
    sp = rs.FrameSplitter()
    pieces = [u for i in range(len(stream)) for u in sp.feed(stream[i : i + 1])]
    frames = [u for u in pieces if isinstance(rs.classify(u), rs.RawFrame)]
    assert frames == [u for u in whole if isinstance(rs.classify(u), rs.RawFrame)]
    assert len(frames) == 3
    assert b"".join(pieces) == stream


def test_bad_message_checksum_resyncs_inside_the_damaged_bytes():
    good = hand_frame(125, hand_state_v1(3, 4))
    damaged = bytearray(hand_frame(125, hand_state_v1(5, 6)))
    damaged[20] ^= 0x40
    sp = rs.FrameSplitter()
    units = sp.feed(bytes(damaged) + good)
    assert units == [bytes(damaged), good]
    assert sp.tally == {"rejected:checksum": 1, "used": 1}
    # Debug text after the damaged frame joins its unit; the reason stays the checksum.
    units = rs.FrameSplitter().feed(bytes(damaged) + b"1.0\t2.0\r\n" + good)
    assert [rs.classify(u) for u in units] == ["checksum", rs.classify(good)]


def test_lost_bytes_inside_a_frame_do_not_lose_the_next_one():
    cut = hand_frame(125, hand_state_v1(5, 6))
    cut = cut[:30] + cut[45:]  # 15 bytes lost on the wire
    good = hand_frame(125, hand_state_v1(3, 4))
    sp = rs.FrameSplitter()
    units = sp.feed(cut + good + good)
    assert units[1:] == [good, good]
    assert rs.classify(units[0]) == "truncated"
    assert b"".join(units) == cut + good + good


def test_false_header_with_bad_length_checksum_is_one_byte_of_resync():
    good = hand_frame(125, b"\x01\x02")
    noise = b"\xff\xfe\x10\x00\x00"  # length checksum should be 0xef
    units = rs.FrameSplitter().feed(noise + good)
    assert units == [noise, good]
    assert rs.classify(noise) == "length_checksum"


def test_absurd_length_is_not_waited_for():
    good = hand_frame(125, b"\x01\x02")
    noise = bytes([0xFF, 0xFE, 0xFF, 0x0F, 255 - (0xFF + 0x0F) % 256])  # 4095 bytes
    units = rs.FrameSplitter().feed(noise + good)
    assert units == [noise, good]


def test_incomplete_frame_is_held_back_then_flushed():
    good = hand_frame(125, hand_state_v1(1, 1))
    sp = rs.FrameSplitter()
    assert sp.feed(good[:50]) == []
    assert sp.pending == 50
    assert sp.flush() == [good[:50]]
    assert sp.pending == 0


@settings(max_examples=150, deadline=None)
@given(
    junk=st.lists(st.binary(max_size=30), min_size=4, max_size=4),
    cuts=st.lists(st.integers(min_value=0, max_value=400), max_size=12),
)
def test_every_byte_is_in_exactly_one_unit_and_frames_survive_noise(junk, cuts):
    frames = [hand_frame(125, hand_state_v1(i, -i)) for i in range(3)]
    # Noise without 0xff cannot start a header, so every frame must come through.
    junk = [j.replace(b"\xff", b"") for j in junk]
    stream = junk[0] + frames[0] + junk[1] + frames[1] + junk[2] + frames[2] + junk[3]
    sp = rs.FrameSplitter()
    units: list[bytes] = []
    prev = 0
    for c in [*sorted(set(cuts)), len(stream)]:
        units += sp.feed(stream[prev:c])
        prev = max(prev, c)
    units += sp.flush()
    assert b"".join(units) == stream
    assert [u for u in units if isinstance(rs.classify(u), rs.RawFrame)] == frames


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=600))
def test_arbitrary_bytes_never_raise_and_are_all_kept(data):
    sp = rs.FrameSplitter()
    units = sp.feed(data) + sp.flush()
    assert b"".join(units) == data
    dec = rs.RosserialDecoder()
    for u in units:
        dec.decode(1.0, u)
    assert dec.tally.frames == len(units)


# -- messages ---------------------------------------------------------------------------------


def test_topic_info_parse_and_encode():
    payload = hand_topic_info(125, "hardware_state", "msd700_msg/HardwareState", V1_MD5, 512)
    info = rs.parse_topic_info(payload)
    assert info == rs.TopicInfo(125, "hardware_state", "msd700_msg/HardwareState", V1_MD5, 512)
    assert rs.encode_topic_info(info) == payload
    assert rs.parse_topic_info(payload[:-1]) is None
    assert rs.parse_topic_info(payload + b"\x00") is None
    assert rs.parse_topic_info(struct.pack("<HI", 1, 1000)) is None


def test_hardware_state_v1_and_v2():
    s1 = rs.decode_hardware_state(hand_state_v1(-12, 34, 271.5), rs.HARDWARE_STATE_V1)
    assert s1 is not None
    assert (s1.right_pulses, s1.left_pulses, s1.heading_deg) == (-12, 34, 271.5)
    assert s1.mag == (8.0, 9.0, 10.0) and s1.uwb is None
    s2 = rs.decode_hardware_state(hand_state_v2(1, 2), rs.HARDWARE_STATE_V2)
    assert s2 is not None and s2.uwb == pytest.approx((5.0, 0.1, 2.0, 0.5))
    assert rs.decode_hardware_state(hand_state_v2(1, 2), rs.HARDWARE_STATE_V1) is None
    assert rs.encode_hardware_state(s1, rs.HARDWARE_STATE_V1) == hand_state_v1(-12, 34, 271.5)


def test_time_reply_encodes_wall_clock():
    frame = time_reply(1_700_000_000.25)
    got = rs.classify(frame)
    assert isinstance(got, rs.RawFrame) and got.topic == 10
    assert struct.unpack("<II", got.payload) == (1_700_000_000, 250_000_000)
    assert frame == hand_frame(10, struct.pack("<II", 1_700_000_000, 250_000_000))


# -- the decoder ------------------------------------------------------------------------------


def _v(pulses: int, dt: float, r: float = 0.0275, cpr: float = 1980.0) -> float:
    return pulses / cpr * 2 * math.pi * r / dt


def test_pulses_to_wheel_speeds_with_arrival_dt():
    dec = rs.RosserialDecoder()
    assert dec.decode(0.0, HW_INFO) == []
    assert dec.hardware_id == 125 and dec.layout is rs.HARDWARE_STATE_V1
    first = dec.decode(1.00, hand_frame(125, hand_state_v1(100, 50)))
    assert len(first) == 1 and first[0].dt is None  # no interval yet
    (s,) = dec.decode(1.02, hand_frame(125, hand_state_v1(100, 50)))
    assert s.dt == pytest.approx(0.02)
    assert s.v_right == pytest.approx(_v(100, 0.02))
    assert s.v_left == pytest.approx(_v(50, 0.02))
    (gap,) = dec.decode(1.60, hand_frame(125, hand_state_v1(1, 1)))  # beyond max_dt 0.5
    assert gap.dt is None
    assert dec.tally == {"ignored:topic_info": 1, "used": 3}


def test_frames_in_one_read_carry_their_pulses_forward():
    dec = rs.RosserialDecoder()
    dec.decode(0.0, HW_INFO)
    dec.decode(1.00, hand_frame(125, hand_state_v1(0, 0)))
    (a,) = dec.decode(1.04, hand_frame(125, hand_state_v1(20, 20)))
    assert dec.decode(1.04, hand_frame(125, hand_state_v1(30, 30))) == []  # same read
    (b,) = dec.decode(1.06, hand_frame(125, hand_state_v1(10, 10)))
    assert b.v_left == pytest.approx(_v(40, 0.02))  # 30 carried + 10
    distance = a.v_left * a.dt + b.v_left * b.dt
    assert distance == pytest.approx(_v(60, 1.0))  # every pulse counted once
    assert dec.tally["ignored:coalesced"] == 1


def test_side_mapping_signs_and_geometry():
    dec = rs.RosserialDecoder(
        wheel_radius_m=0.05, counts_per_rev=1000, swap_sides=True, invert_left=True
    )
    dec.decode(0.0, HW_INFO)
    dec.decode(1.0, hand_frame(125, hand_state_v1(0, 0)))
    (s,) = dec.decode(1.1, hand_frame(125, hand_state_v1(right=200, left=100)))
    # swap: left wheel = firmware "right" (200), then inverted; right wheel = 100.
    assert s.v_left == pytest.approx(-_v(200, 0.1, 0.05, 1000))
    assert s.v_right == pytest.approx(_v(100, 0.1, 0.05, 1000))


def test_v2_by_md5_unknown_type_and_by_length_fallback():
    dec = rs.RosserialDecoder()
    info = hand_topic_info(126, "/hardware_state", "msd700_msgs/HardwareState", V2_MD5)
    dec.decode(0.0, hand_frame(0, info))
    assert dec.layout is rs.HARDWARE_STATE_V2
    assert dec.decode(1.0, hand_frame(126, hand_state_v1(1, 1))) == []
    assert dec.tally["rejected:length"] == 1
    assert len(dec.decode(1.1, hand_frame(126, hand_state_v2(1, 1)))) == 1

    odd = rs.RosserialDecoder()
    odd.decode(0.0, hand_frame(0, hand_topic_info(125, "hardware_state", "x/Other", "f" * 32)))
    assert odd.decode(1.0, hand_frame(125, b"\x00" * 92)) == []
    assert odd.tally["rejected:unknown_message"] == 1
    assert any("92 bytes" in n for n in odd.problems)
    assert len(odd.decode(1.1, hand_frame(125, hand_state_v1(1, 1)))) == 1  # by length

    late = rs.RosserialDecoder()  # a log that starts after the negotiation
    assert len(late.decode(1.0, hand_frame(125, hand_state_v1(1, 1)))) == 1
    assert late.decode(1.1, hand_frame(130, b"\x00" * 10)) == []
    assert late.tally == {"used": 1, "ignored:topic": 1}


def test_range_time_requests_logs_and_rejections_all_counted():
    dec = rs.RosserialDecoder()
    units = [
        HW_INFO,
        hand_frame(
            1, hand_topic_info(100, "hardware_command", "msd700_msgs/HardwareCommand", "0" * 32)
        ),
        hand_frame(10, struct.pack("<II", 0, 0)),
        hand_frame(7, struct.pack("<B", 2) + hand_string("Message from device dropped")),
        hand_frame(0, b"\x01\x02"),
        b"12.0\t3.0\t\r\n",
        b"\x00\x01",
    ]
    for u in units:
        assert dec.decode(0.5, u) == []
    dec.decode(1.0, hand_frame(125, hand_state_v1(0, 0)))
    assert dec.decode(1.02, hand_frame(125, hand_state_v1(10**6, 0))) == []
    assert dec.tally == {
        "ignored:topic_info": 1,
        "ignored:subscriber_info": 1,
        "ignored:time_request": 1,
        "ignored:log": 1,
        "rejected:topic_info": 1,
        "ignored:text": 1,
        "rejected:garbage": 1,
        "used": 1,
        "rejected:range": 1,
    }
    assert any("Message from device dropped" in n for n in dec.notes)


def test_pipeline_picks_the_rosserial_decoder_and_replays_units():
    cfg = config.from_dict({"odometry": {"protocol": "rosserial", "counts_per_rev": 2400}})
    dec = Decoders(cfg)
    assert isinstance(dec.odo, rs.RosserialDecoder)
    dec.decode(Frame(0.0, "odo", HW_INFO))
    dec.decode(Frame(1.0, "odo", hand_frame(125, hand_state_v1(0, 0))))
    (s,) = dec.decode(Frame(1.05, "odo", hand_frame(125, hand_state_v1(240, 240))))
    assert s.v_left == pytest.approx(_v(240, 0.05, 0.0275, 2400))
    with pytest.raises(config.ConfigError):
        config.from_dict({"odometry": {"protocol": "rosserial", "wheel_radius_m": 0}})


# -- the host ---------------------------------------------------------------------------------


def test_host_requests_topics_answers_time_and_syncs():
    host = RosserialHost(request_interval_s=1.0, silence_s=2.0)
    out = host.on_open(10.0)
    assert out.send == [rs.REQUEST_TOPICS] and host.state == "negotiating"
    assert host.tick(10.5).send == []
    assert host.tick(11.0).send == [rs.REQUEST_TOPICS]  # retry until announced
    burst = (
        hand_frame(10, struct.pack("<II", 0, 0)) + HW_INFO + hand_frame(125, hand_state_v1(1, 1))
    )
    out = host.on_bytes(11.2, burst[:30], wall=1_700_000_000.5)
    assert out.send == [time_reply(1_700_000_000.5)]
    out = host.on_bytes(11.21, burst[30:], wall=1_700_000_000.51)
    assert out.send == [] and host.state == "synced" and host.hardware_id == 125
    assert len(out.units) == 2  # TopicInfo, HardwareState; the replies are not units
    assert host.tick(12.5).send == []


def test_host_renegotiates_after_silence_and_on_reopen():
    host = RosserialHost(request_interval_s=1.0, silence_s=2.0)
    host.on_open(0.0)
    host.on_bytes(0.1, HW_INFO, wall=0.0)
    assert host.state == "synced"
    host.on_bytes(1.0, hand_frame(125, hand_state_v1(1, 1)), wall=0.0)
    assert host.tick(2.9).send == []
    assert host.tick(3.0).send == [rs.REQUEST_TOPICS]  # 2 s silent
    assert host.state == "negotiating" and host.counts["renegotiations"] == 1
    host.on_bytes(3.2, HW_INFO, wall=0.0)
    assert host.state == "synced"
    half = hand_frame(125, hand_state_v1(1, 1))[:40]
    host.on_bytes(3.3, half, wall=0.0)
    out = host.on_open(4.0)  # reconnect: the torn frame is handed out, topics requested
    assert out.units == [half] and out.send == [rs.REQUEST_TOPICS]
    assert host.counts["topic_requests"] == 3


# -- compass (optional, off by default) ---------------------------------------------------------


def hand_state_heading(heading: float, pitch: float = 1.0) -> bytes:
    out = b"".join(struct.pack("<f", 0.0) for _ in range(8)) + struct.pack("<ii", 5, 5)
    return out + struct.pack("<3f", heading, pitch, 0.0) + struct.pack("<9f", *([0.0] * 9))


def test_compass_is_off_by_default_and_decimated_with_offset_when_on():
    off = rs.RosserialDecoder()
    on = rs.RosserialDecoder(compass_sigma_deg=8.0, compass_offset_deg=181.0, compass_rate_hz=2)
    got = []
    for i in range(30):  # 1.5 s at 20 Hz
        unit = hand_frame(125, hand_state_heading(270.0))
        assert all(isinstance(m, rs.WheelSpeeds) for m in off.decode(1.0 + i * 0.05, unit))
        got += [m for m in on.decode(1.0 + i * 0.05, unit) if isinstance(m, rs.Heading)]
    assert [round(c.t, 2) for c in got] == [1.0, 1.5, 2.0, 2.5][: len(got)] and len(got) == 3
    assert got[0].heading_deg == pytest.approx(91.0) and got[0].sigma_deg == 8.0
    assert on.tally == {"used": 30}  # one key per frame, compass or not
    dead = rs.RosserialDecoder(compass_sigma_deg=8.0)
    assert len(dead.decode(1.0, hand_frame(125, hand_state_heading(0.0, pitch=0.0)))) == 1
    assert dead.compass_counts == {"skipped:no_sensor": 1}


def test_compass_messages_pass_the_pipeline_without_poses():
    cfg = config.from_dict({"odometry": {"protocol": "rosserial", "compass_enabled": True}})
    pipe = Pipeline(cfg)
    assert pipe.decoders.odo.compass_sigma_deg == 10.0
    unit = hand_frame(125, hand_state_heading(45.0))
    assert pipe.feed(Frame(1.0, "odo", unit)) == []  # no fix yet: no pose, no error
    assert pipe.decoders.odo.compass_counts["sent"] == 1


def test_older_v0_layout_by_md5():
    # ros_msd700_msgs/HardwareState of older firmware: float32[] distances, int32 right, left.
    payload = struct.pack("<I", 3) + struct.pack("<3f", 1.0, 2.0, 3.0) + struct.pack("<ii", 40, -20)
    s = rs.decode_hardware_state(payload, rs.HARDWARE_STATE_V0)
    assert s is not None and (s.right_pulses, s.left_pulses) == (40, -20)
    assert math.isnan(s.heading_deg)
    assert rs.decode_hardware_state(payload[:-1], rs.HARDWARE_STATE_V0) is None
    assert (
        rs.decode_hardware_state(struct.pack("<I", 10**6) + payload[4:], rs.HARDWARE_STATE_V0)
        is None
    )
    dec = rs.RosserialDecoder(compass_sigma_deg=5.0)
    info = hand_topic_info(
        125, "hardware_state", "ros_msd700_msgs/HardwareState", "175a063e8d408168abc6b783eb7af198"
    )
    dec.decode(0.0, hand_frame(0, info))
    assert dec.layout is rs.HARDWARE_STATE_V0
    dec.decode(1.0, hand_frame(125, payload))
    (w,) = dec.decode(1.1, hand_frame(125, payload))  # no compass from a record without one
    assert w.v_right == pytest.approx(_v(40, 0.1)) and w.v_left == pytest.approx(_v(-20, 0.1))
    assert dec.compass_counts == {"skipped:range": 2}


def test_other_topics_are_noted_and_reserved_ids_refused():
    dec = rs.RosserialDecoder()
    dec.decode(0.0, hand_frame(0, hand_topic_info(126, "imu", "sensor_msgs/Imu", "a" * 32)))
    dec.decode(0.1, hand_frame(0, hand_topic_info(10, "hardware_state", "x/HardwareState", V1_MD5)))
    assert dec.hardware_id is None
    assert any("'imu'" in n for n in dec.notes)
    assert any("reserved id 10" in n for n in dec.problems)
    assert dec.decode(0.2, hand_frame(10, bytes(8))) == []  # still a time request
    assert dec.tally["ignored:time_request"] == 1
    host = RosserialHost()
    host.on_open(0.0)
    host.on_bytes(0.1, hand_frame(0, hand_topic_info(10, "hardware_state", "x", V1_MD5)), 0.0)
    assert host.state == "negotiating"

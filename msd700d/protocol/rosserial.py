"""rosserial, as the MSD700 motor controller speaks it: frames in, :class:`WheelSpeeds` out.

The firmware is a rosserial node (see docs/rosserial.md). A frame on the wire is::

    ff fe  len_lo len_hi  lenchk  topic_lo topic_hi  payload[len]  msgchk
    lenchk = 255 - (len_lo + len_hi) % 256
    msgchk = 255 - (topic_lo + topic_hi + sum(payload)) % 256

Three layers, all pure (time arrives with each call):

:class:`FrameSplitter`
    bytes in any chunking → *units*: each unit is either one complete frame whose two
    checksums hold, or a run of bytes that is not one (noise, the firmware's debug prints,
    a frame with a bad checksum). Units are what the raw log records in the ``odo``
    stream, so every byte received is logged exactly once. Resync: a header whose length
    checksum fails, whose length is absurd or whose message checksum fails is not
    skipped whole; scanning restarts one byte after its ``ff``, so a good frame inside
    the damaged bytes is still found.
:func:`classify`
    one unit → a :class:`RawFrame` or the reason it is not one. The decoder uses it, so
    replay (which feeds recorded units) rejects exactly what live decoding rejected.
:class:`RosserialDecoder`
    units → TopicInfo bookkeeping and HardwareState → :class:`WheelSpeeds`.

HardwareState layouts (little-endian, float32 unless noted), told apart by the md5 in the
publisher's TopicInfo, else by payload length:

- v1 ``msd700_msg/HardwareState`` (also ``ros_msd700_msgs/``), md5 83d55bb4…, 22 fields,
  88 bytes: 8 ultrasonic distances, int32 right/left pulse deltas, heading, pitch, roll,
  acc xyz, gyr xyz, mag xyz.
- v2 ``msd700_msgs/HardwareState``, md5 e499f210…, 26 fields, 104 bytes: v1 + uwb_dist,
  uwb_deviation, uwb_rho, uwb_theta.

Wheel values are pulses counted since the previous publish; the firmware sends no clock,
so dt is the difference of the frames' receive times, with the gap rules of the text
protocols (first sample or a gap beyond ``max_dt``: dt=None).
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass

from msd700d.messages import Heading, WheelSpeeds
from msd700d.protocol.tally import Tally

__all__ = [
    "HARDWARE_STATE_V0",
    "HARDWARE_STATE_V1",
    "HARDWARE_STATE_V2",
    "ID_LOG",
    "ID_PUBLISHER",
    "ID_SUBSCRIBER",
    "ID_TIME",
    "ID_TX_STOP",
    "MAX_PAYLOAD",
    "REQUEST_TOPICS",
    "FrameSplitter",
    "HardwareState",
    "MessageLayout",
    "RawFrame",
    "RosserialDecoder",
    "TopicInfo",
    "classify",
    "decode_hardware_state",
    "decode_time",
    "encode_frame",
    "encode_hardware_state",
    "encode_log",
    "encode_time",
    "encode_topic_info",
    "parse_log",
    "parse_topic_info",
]

# Topic ids of rosserial's own messages (rosserial_msgs/TopicInfo constants).
ID_PUBLISHER = 0  # host → device: "send your topics"; device → host: a publisher's TopicInfo
ID_SUBSCRIBER = 1  # device → host: a subscriber's TopicInfo
ID_SERVICE_SERVER = 2
ID_SERVICE_CLIENT = 4
ID_PARAMETER_REQUEST = 6
ID_LOG = 7
ID_TIME = 10  # device → host: time request (empty Time); host → device: the time
ID_TX_STOP = 11
FIRST_USER_ID = 100  # user topics start here (publishers at 100 + MAX_SUBSCRIBERS)

HEADER = b"\xff\xfe"  # sync byte + protocol version 2 (rosserial since hydro)
OVERHEAD = 8  # header (5) + topic (2) + message checksum (1)
#: Longest payload accepted. The Arduino Mega's rosserial buffers are 512 bytes; a header
#: announcing more is taken for noise that happened to pass the length checksum.
MAX_PAYLOAD = 1024

_MAX_NOTES = 100
_PRINTABLE = frozenset(range(0x20, 0x7F)) | {0x09, 0x0A, 0x0D}


def _checksum(data: bytes | bytearray | memoryview) -> int:
    return 255 - (sum(data) % 256)


def encode_frame(topic: int, payload: bytes = b"") -> bytes:
    """One frame for ``topic`` carrying ``payload`` (both checksums filled in)."""
    if not 0 <= topic <= 0xFFFF:
        raise ValueError(f"topic id must be 0..65535, got {topic!r}")
    n = len(payload)
    if n > 0xFFFF:
        raise ValueError(f"payload of {n} bytes does not fit a rosserial frame")
    lo, hi = n & 0xFF, n >> 8
    body = struct.pack("<H", topic) + payload
    return bytes((0xFF, 0xFE, lo, hi, 255 - (lo + hi) % 256)) + body + bytes((_checksum(body),))


#: The host's topic request: topic 0, empty payload (ff fe 00 00 ff 00 00 ff).
REQUEST_TOPICS = encode_frame(ID_PUBLISHER)
#: The host's "stop talking" (sent by rosserial hosts on shutdown).
TX_STOP = encode_frame(ID_TX_STOP)


@dataclass(frozen=True, slots=True)
class RawFrame:
    """A frame whose checksums hold."""

    topic: int
    payload: bytes


def classify(unit: bytes, max_payload: int = MAX_PAYLOAD) -> RawFrame | str:
    """One unit from :class:`FrameSplitter` → the frame, or why it is not one.

    Reasons: ``text`` (printable bytes: the firmware's debug prints share the port),
    ``garbage`` (other bytes outside a frame), ``length_checksum``, ``length`` (beyond
    ``max_payload``), ``truncated`` (fewer bytes than announced: bytes were lost and the
    next frame started inside), ``checksum`` (message checksum; the unit may go on with
    the bytes up to the next header), ``overlong`` (a good frame with bytes after it; the
    splitter never makes such units).
    """
    if len(unit) < 2 or unit[0] != 0xFF or unit[1] != 0xFE:
        return "text" if unit and all(b in _PRINTABLE for b in unit) else "garbage"
    if len(unit) < 5:
        return "truncated"
    lo, hi = unit[2], unit[3]
    if (lo + hi + unit[4]) % 256 != 255:
        return "length_checksum"
    n = lo | hi << 8
    if n > max_payload:
        return "length"
    end = n + OVERHEAD
    if len(unit) < end:
        return "truncated"
    if sum(unit[5:end]) % 256 != 255:
        return "checksum"  # (the splitter appends what follows, up to the next header)
    if len(unit) > end:
        return "overlong"
    return RawFrame(unit[5] | unit[6] << 8, bytes(unit[7 : 7 + n]))


class FrameSplitter:
    """Split a byte stream into units (see the module docstring); memory stays bounded.

    A header waiting for the rest of its frame is kept; everything before it is handed
    out at once, so text and noise never wait. ``tally`` counts the units handed out:
    ``used`` for good frames, ``rejected:<reason>`` (see :func:`classify`) otherwise.
    """

    __slots__ = ("_buf", "bytes_in", "max_payload", "tally")

    def __init__(self, max_payload: int = MAX_PAYLOAD) -> None:
        if not 0 <= max_payload <= 0xFFFF:
            raise ValueError(f"max_payload must be 0..65535, got {max_payload!r}")
        self.max_payload = max_payload
        self._buf = bytearray()
        self.tally = Tally()
        self.bytes_in = 0

    @property
    def pending(self) -> int:
        """Bytes held back (the start of a frame not complete yet)."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[bytes]:
        """The units completed by ``data``, in stream order."""
        self.bytes_in += len(data)
        buf = self._buf
        buf += data
        out: list[bytes] = []
        n = len(buf)
        junk = 0  # start of the current run of non-frame bytes
        i = 0  # where the search for the next header starts
        keep = n  # buf[keep:] is held back for the next feed
        limit = self.max_payload
        while True:
            j = buf.find(HEADER, i)
            if j < 0:
                keep = n - 1 if n > junk and buf[n - 1] == 0xFF else n  # a header may follow
                break
            if n - j < 5:
                keep = j
                break
            lo, hi = buf[j + 2], buf[j + 3]
            size = lo | hi << 8
            if (lo + hi + buf[j + 4]) % 256 != 255 or size > limit:
                self._junk(buf, junk, j, out)  # the bad header starts a unit of its own
                junk, i = j, j + 1
                continue
            end = j + OVERHEAD + size
            if end > n:
                keep = j
                break
            if sum(buf[j + 5 : end]) % 256 == 255:
                self._junk(buf, junk, j, out)
                out.append(bytes(buf[j:end]))
                self.tally.used()
                junk = i = end
                continue
            self._junk(buf, junk, j, out)  # bad message checksum: resync inside it
            junk, i = j, j + 1
        self._junk(buf, junk, keep, out)
        del buf[:keep]
        return out

    def flush(self) -> list[bytes]:
        """Hand out what is held back (e.g. when the port closes) as a unit."""
        out: list[bytes] = []
        self._junk(self._buf, 0, len(self._buf), out)
        self._buf.clear()
        return out

    def _junk(self, buf: bytearray, start: int, end: int, out: list[bytes]) -> None:
        if end > start:
            unit = bytes(buf[start:end])
            out.append(unit)
            reason = classify(unit, self.max_payload)
            self.tally.rejected(reason if isinstance(reason, str) else "overlong")


# -- rosserial's own messages --------------------------------------------------------------


class _Reader:
    """Sequential little-endian reads; IndexError/struct.error on running out."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def take(self, fmt: str) -> tuple[int, ...]:
        size = struct.calcsize(fmt)
        if self.pos + size > len(self.data):
            raise ValueError("message too short")
        vals = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += size
        return vals

    def string(self) -> str:
        (n,) = self.take("<I")
        if self.pos + n > len(self.data):
            raise ValueError("string runs past the message")
        raw = self.data[self.pos : self.pos + n]
        self.pos += n
        return raw.decode("utf-8", errors="replace")


def _string(s: str) -> bytes:
    raw = s.encode()
    return struct.pack("<I", len(raw)) + raw


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """rosserial_msgs/TopicInfo: how the device announces a publisher or subscriber."""

    topic_id: int
    topic_name: str
    message_type: str
    md5sum: str
    buffer_size: int


def encode_topic_info(info: TopicInfo) -> bytes:
    """TopicInfo payload (what the device sends on topic 0 or 1)."""
    return (
        struct.pack("<H", info.topic_id)
        + _string(info.topic_name)
        + _string(info.message_type)
        + _string(info.md5sum)
        + struct.pack("<i", info.buffer_size)
    )


def parse_topic_info(payload: bytes) -> TopicInfo | None:
    """TopicInfo from a payload, or None if it is malformed (short, trailing bytes)."""
    r = _Reader(payload)
    try:
        (topic_id,) = r.take("<H")
        name, mtype, md5 = r.string(), r.string(), r.string()
        (size,) = r.take("<i")
    except ValueError:
        return None
    if r.pos != len(payload):
        return None
    return TopicInfo(topic_id, name, mtype, md5, size)


def encode_time(sec: int, nsec: int) -> bytes:
    """std_msgs/Time payload (uint32 sec, uint32 nsec): the host's reply to a request."""
    return struct.pack("<II", sec & 0xFFFFFFFF, nsec)


def decode_time(payload: bytes) -> tuple[int, int] | None:
    if len(payload) != 8:
        return None
    sec, nsec = struct.unpack("<II", payload)
    return sec, nsec


def encode_log(level: int, text: str) -> bytes:
    """rosserial_msgs/Log payload (uint8 level, string msg)."""
    return struct.pack("<B", level) + _string(text)


def parse_log(payload: bytes) -> tuple[int, str] | None:
    r = _Reader(payload)
    try:
        (level,) = r.take("<B")
        text = r.string()
    except ValueError:
        return None
    return level, text


# -- HardwareState ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """One known HardwareState version."""

    name: str
    md5sum: str
    size: int
    fmt: str


HARDWARE_STATE_V1 = MessageLayout("v1", "83d55bb473af3c26f97964977e72f906", 88, "<8f2i12f")
HARDWARE_STATE_V2 = MessageLayout("v2", "e499f21037386982b28d03e8aed8e043", 104, "<8f2i16f")
#: An older ``ros_msd700_msgs/HardwareState``: float32[] ch_ultrasonic_distances (uint32
#: count + floats), int32 right/left pulse deltas; no IMU. Variable length (size 0),
#: recognised by md5 only.
HARDWARE_STATE_V0 = MessageLayout("v0", "175a063e8d408168abc6b783eb7af198", 0, "")
_MAX_V0_DISTANCES = 64
_BY_MD5 = {m.md5sum: m for m in (HARDWARE_STATE_V0, HARDWARE_STATE_V1, HARDWARE_STATE_V2)}
_BY_SIZE = {m.size: m for m in (HARDWARE_STATE_V1, HARDWARE_STATE_V2)}


@dataclass(frozen=True, slots=True)
class HardwareState:
    """The fields msd700d uses (the ultrasonic distances are always 0 and dropped)."""

    right_pulses: int
    left_pulses: int
    heading_deg: float  # CMPS12 bearing, degrees
    pitch_deg: float
    roll_deg: float
    acc: tuple[float, float, float]
    gyr: tuple[float, float, float]  # deg/s as the firmware sends them (x/y not swapped)
    mag: tuple[float, float, float]
    uwb: tuple[float, float, float, float] | None = None  # dist, deviation, rho, theta (v2)


def decode_hardware_state(payload: bytes, layout: MessageLayout) -> HardwareState | None:
    """A HardwareState payload of ``layout``; None if the length does not match."""
    if layout is HARDWARE_STATE_V0:
        return _decode_v0(payload)
    if len(payload) != layout.size:
        return None
    v = struct.unpack(layout.fmt, payload)
    return HardwareState(
        right_pulses=v[8],
        left_pulses=v[9],
        heading_deg=v[10],
        pitch_deg=v[11],
        roll_deg=v[12],
        acc=(v[13], v[14], v[15]),
        gyr=(v[16], v[17], v[18]),
        mag=(v[19], v[20], v[21]),
        uwb=(v[22], v[23], v[24], v[25]) if len(v) > 22 else None,
    )


def _decode_v0(payload: bytes) -> HardwareState | None:
    if len(payload) < 12:
        return None
    (n,) = struct.unpack_from("<I", payload)
    if n > _MAX_V0_DISTANCES or len(payload) != 4 + 4 * n + 8:
        return None
    right, left = struct.unpack_from("<ii", payload, 4 + 4 * n)
    nan = math.nan
    return HardwareState(right, left, nan, nan, nan, (nan,) * 3, (nan,) * 3, (nan,) * 3)


def encode_hardware_state(state: HardwareState, layout: MessageLayout) -> bytes:
    """HardwareState payload (the fake firmware uses it)."""
    if layout is HARDWARE_STATE_V0:
        return struct.pack("<I8f2i", 8, *([0.0] * 8), state.right_pulses, state.left_pulses)
    tail: tuple[float, ...] = ()
    if layout.size == HARDWARE_STATE_V2.size:
        tail = state.uwb if state.uwb is not None else (0.0, 0.0, 0.0, 0.0)
    return struct.pack(
        layout.fmt,
        *([0.0] * 8),
        state.right_pulses,
        state.left_pulses,
        state.heading_deg,
        state.pitch_deg,
        state.roll_deg,
        *state.acc,
        *state.gyr,
        *state.mag,
        *tail,
    )


def layout_for(info: TopicInfo) -> MessageLayout | None:
    """The layout a publisher announces, by md5 (the package name varies between repos)."""
    return _BY_MD5.get(info.md5sum)


# -- the decoder ---------------------------------------------------------------------------


class RosserialDecoder:
    """Units (see :class:`FrameSplitter`) → :class:`WheelSpeeds`; one tally key per unit.

    Tally keys: ``used`` (a HardwareState that gave a sample);
    ``ignored:topic_info`` / ``ignored:subscriber_info`` (announcements, learnt),
    ``ignored:time_request``, ``ignored:log``, ``ignored:topic`` (another topic),
    ``ignored:text`` (the firmware's debug prints), ``ignored:coalesced`` (a HardwareState
    received within ``min_dt`` of the previous one, e.g. in the same read: its pulses are
    carried into the next sample, so no distance is lost and no absurd speed is made);
    ``rejected:<framing reason>`` (see :func:`classify`), ``rejected:topic_info``
    (malformed), ``rejected:unknown_message`` (the hardware_state topic announces a type
    of unknown md5 and its payload length is neither 88 nor 104), ``rejected:length``
    (payload length differs from the announced type's), ``rejected:range``.

    The hardware_state publisher id is learnt from TopicInfo, never assumed. Until one is
    seen (a log that starts after the negotiation), a user topic with an 88- or 104-byte
    payload is taken for HardwareState by its length. ``notes`` collects one line per
    notable event (a topic learnt, an unknown type, a device log message) for the edge
    to log (``problems``: what is wrong, e.g. an unknown type); the decoder does no I/O.

    Speeds: ``pulses / counts_per_rev * 2π·wheel_radius_m / dt`` per wheel, after the
    side mapping (``swap_sides``: the firmware's "right" is our left) and the signs.
    """

    def __init__(
        self,
        *,
        wheel_radius_m: float = 0.0275,
        counts_per_rev: float = 1980.0,
        swap_sides: bool = False,
        invert_left: bool = False,
        invert_right: bool = False,
        topic: str = "hardware_state",
        max_dt: float = 0.5,
        min_dt: float = 0.004,
        max_wheel_speed: float = 5.0,
        compass_sigma_deg: float | None = None,
        compass_offset_deg: float = 0.0,
        compass_rate_hz: float = 2.0,
    ) -> None:
        for name, val in (
            ("wheel_radius_m", wheel_radius_m),
            ("counts_per_rev", counts_per_rev),
            ("max_dt", max_dt),
            ("max_wheel_speed", max_wheel_speed),
        ):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a positive number, got {val!r}")
        if not (math.isfinite(min_dt) and 0 <= min_dt < max_dt):
            raise ValueError(f"min_dt must be in [0, max_dt), got {min_dt!r}")
        if compass_sigma_deg is not None and not (
            math.isfinite(compass_sigma_deg) and compass_sigma_deg > 0
        ):
            raise ValueError(f"compass_sigma_deg must be > 0, got {compass_sigma_deg!r}")
        if not (math.isfinite(compass_rate_hz) and compass_rate_hz > 0):
            raise ValueError(f"compass_rate_hz must be > 0, got {compass_rate_hz!r}")
        self.compass_sigma_deg = compass_sigma_deg
        self.compass_offset_deg = compass_offset_deg
        self._compass_period = 1.0 / compass_rate_hz
        self._last_compass_t: float | None = None
        #: Compass samples: sent, or skipped by reason (not per frame: see ``tally``).
        self.compass_counts: Counter[str] = Counter()
        self.metres_per_count = 2.0 * math.pi * wheel_radius_m / counts_per_rev
        self.swap_sides = swap_sides
        self.sign_left = -1 if invert_left else 1
        self.sign_right = -1 if invert_right else 1
        self.topic = topic
        self.max_dt = max_dt
        self.min_dt = min_dt
        self.max_wheel_speed = max_wheel_speed
        self.tally = Tally()
        self.topics: dict[int, TopicInfo] = {}
        self.hardware_id: int | None = None
        self.layout: MessageLayout | None = None
        self.last_state: HardwareState | None = None
        self.notes: list[str] = []  # for the edge's log: information …
        self.problems: list[str] = []  # … and warnings
        self._warned: set[str] = set()
        self._last_t: float | None = None
        self._carry = (0, 0)  # (left, right) pulses not yet turned into a sample

    def reset(self) -> None:
        """Forget the time anchor (reconnect): the next sample has dt=None."""
        self._last_t = None
        self._carry = (0, 0)

    def _note(self, key: str | None, text: str, problem: bool = False) -> None:
        """Queue a line for the edge to log (``problems`` as warnings): once per ``key``
        (None: every time), at most ``_MAX_NOTES`` waiting (replay never drains them)."""
        if key is not None:
            if key in self._warned:
                return
            self._warned.add(key)
        queue = self.problems if problem else self.notes
        if len(queue) < _MAX_NOTES:
            queue.append(text)

    def decode(self, t: float, unit: bytes) -> list[WheelSpeeds | Heading]:
        """Decode one unit received at ``t`` (seconds, monotonic)."""
        tally = self.tally
        frame = classify(unit)
        if isinstance(frame, str):
            if frame == "text":
                tally.ignored("text")
            else:
                tally.rejected(frame)
            return []
        topic = frame.topic
        if topic == self.hardware_id:
            return self._hardware_state(t, frame.payload, self.layout)
        if topic in (ID_PUBLISHER, ID_SUBSCRIBER):
            self._topic_info(frame.payload, topic == ID_PUBLISHER)
            return []
        if topic == ID_TIME:
            tally.ignored("time_request")
            return []
        if topic == ID_LOG:
            log = parse_log(frame.payload)
            if log is not None:
                self._note(None, f"device log (level {log[0]}): {log[1][:200]}")
            tally.ignored("log")
            return []
        if topic >= FIRST_USER_ID and self.hardware_id is None and topic not in self.topics:
            layout = _BY_SIZE.get(len(frame.payload))
            if layout is not None:
                self._note(
                    f"by_length:{topic}",
                    f"topic {topic} not announced yet: its {len(frame.payload)}-byte "
                    f"payloads are taken for HardwareState {layout.name} by their length",
                )
                return self._hardware_state(t, frame.payload, layout)
        tally.ignored("topic")
        return []

    def _topic_info(self, payload: bytes, publisher: bool) -> None:
        info = parse_topic_info(payload)
        if info is None:
            self.tally.rejected("topic_info")
            return
        self.tally.ignored("topic_info" if publisher else "subscriber_info")
        if not publisher:
            return
        self.topics[info.topic_id] = info
        if info.topic_name.lstrip("/") != self.topic.lstrip("/"):
            self._note(
                f"other:{info.topic_id}:{info.topic_name}",
                f"device publishes {info.topic_name!r} (topic {info.topic_id}, "
                f"{info.message_type}); odometry is read from {self.topic!r}",
            )
            return
        if info.topic_id < FIRST_USER_ID:  # would shadow rosserial's own topics
            self._note(
                f"bad_id:{info.topic_id}",
                f"{info.topic_name} announced with reserved id {info.topic_id}: ignored",
                problem=True,
            )
            return
        layout = layout_for(info)
        if self.hardware_id != info.topic_id or self.layout is not layout:
            self._note(
                None,
                f"{info.topic_name} is topic {info.topic_id}: {info.message_type} "
                f"md5 {info.md5sum} ({layout.name if layout else 'unknown layout'})",
            )
        self.hardware_id = info.topic_id
        self.layout = layout
        if layout is None:
            self._note(
                f"unknown:{info.md5sum}",
                f"{info.topic_name} announces {info.message_type} md5 {info.md5sum}, not a "
                "known HardwareState: payloads of 88/104 bytes are read by length, others "
                "rejected",
                problem=True,
            )

    def _hardware_state(
        self, t: float, payload: bytes, layout: MessageLayout | None
    ) -> list[WheelSpeeds | Heading]:
        tally = self.tally
        if layout is None:
            layout = _BY_SIZE.get(len(payload))
            if layout is None:
                tally.rejected("unknown_message")
                self._note(
                    f"unknown_len:{len(payload)}",
                    f"hardware_state payload of {len(payload)} bytes: no known layout",
                    problem=True,
                )
                return []
        state = decode_hardware_state(payload, layout)
        if state is None:
            tally.rejected("length")
            self._note(
                f"len:{len(payload)}",
                f"hardware_state payload of {len(payload)} bytes does not fit {layout.name}",
                problem=True,
            )
            return []
        self.last_state = state
        right, left = state.right_pulses, state.left_pulses
        if self.swap_sides:
            left, right = right, left
        left = self.sign_left * left + self._carry[0]
        right = self.sign_right * right + self._carry[1]
        last = self._last_t
        dt: float | None = None
        if last is not None:
            diff = t - last  # NaN compares false: no dt
            if 0.0 <= diff < self.min_dt:
                self._carry = (left, right)
                tally.ignored("coalesced")
                return []
            if self.min_dt <= diff <= self.max_dt:
                dt = diff
        self._last_t = t
        self._carry = (0, 0)
        out: list[WheelSpeeds | Heading]
        if dt is None:
            # Pulses over an interval we cannot trust: anchor time, do not integrate.
            out = [WheelSpeeds(t, 0.0, 0.0, None)]
        else:
            k = self.metres_per_count / dt
            v_left, v_right = left * k, right * k
            if abs(v_left) > self.max_wheel_speed or abs(v_right) > self.max_wheel_speed:
                tally.rejected("range")
                return []
            out = [WheelSpeeds(t, v_left, v_right, dt)]
        tally.used()
        if self.compass_sigma_deg is not None:
            compass = self._compass(t, state, self.compass_sigma_deg)
            if compass is not None:
                out.append(compass)
        return out

    def _compass(self, t: float, s: HardwareState, sigma: float) -> Heading | None:
        counts = self.compass_counts
        last = self._last_compass_t
        if last is not None and 0.0 <= t - last < self._compass_period:
            return None  # decimated: successive readings are not independent
        h = s.heading_deg
        if not (math.isfinite(h) and 0.0 <= h < 360.0):
            counts["skipped:range"] += 1
            return None
        if h == 0.0 and s.pitch_deg == 0.0 and s.roll_deg == 0.0:
            # The firmware returns 0 for every register when the I2C read fails.
            counts["skipped:no_sensor"] += 1
            return None
        self._last_compass_t = t
        counts["sent"] += 1
        return Heading(t, (h + self.compass_offset_deg) % 360.0, sigma)

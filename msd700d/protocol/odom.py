"""Motor-controller text protocols: framed lines -> :class:`WheelSpeeds`.

Two protocols, chosen by ``[odometry] protocol`` in the config:

``odom`` (default)
    ``$ODOM,<t_ms>,<v_left>,<v_right>*hh`` — ``t_ms`` is the controller's millisecond
    counter (uint32, wraps at 2**32), the speeds are wheel surface speeds in m/s, ``hh``
    is the NMEA-style XOR of the characters between ``$`` and ``*`` (two hex digits).
    dt is taken from the controller's counter, so serial jitter does not enter the
    integration.

``csv``
    ``<v_left>,<v_right>`` — no controller time; dt comes from receive times.

Both decoders take one framed line (no terminator) per call and return zero or one
:class:`WheelSpeeds`. Every call increments exactly one key of ``decoder.tally``. A
sample whose interval cannot be trusted (the first one, a gap beyond ``max_dt``, time
going backwards) carries ``dt=None``: the estimator re-anchors instead of integrating
blindly. Nothing here raises on input; only bad constructor arguments raise.
"""

from __future__ import annotations

import math
import re
from typing import Any, Literal

from msd700d.messages import WheelSpeeds
from msd700d.protocol.checksum import xor_checksum
from msd700d.protocol.tally import Tally

__all__ = [
    "DECODERS",
    "CsvOdomDecoder",
    "OdomDecoder",
    "encode_csv",
    "encode_odom",
]

_U32 = 1 << 32
_TRAILING_WS = b" \t\r\n"
# A number as the controller prints it. nan/inf are syntactically accepted so they can be
# rejected for what they are (non-finite) rather than as a syntax error. Python's float()
# alone would also accept "1_0" and inner whitespace, which no controller sends.
_NUMBER = re.compile(
    rb"[-+]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|inf|infinity)", re.IGNORECASE
)
_UINT = re.compile(rb"\d{1,10}")
_HEX2 = re.compile(rb"[0-9A-Fa-f]{2}")
_NAME = re.compile(rb"[A-Z][A-Z0-9]{1,9}")
# The line as a healthy controller sends it (no garbage, no exponent, no blanks): one
# match instead of the general path's five. A line it matches gives exactly what the
# general path gives: the form is a subset of what that path accepts, and everything but
# the plain success goes on to the general path to be counted.
_CANONICAL = re.compile(rb"\$ODOM,(\d{1,10}),([-+]?\d+\.?\d*),([-+]?\d+\.?\d*)\*([0-9A-Fa-f]{2})")


# XOR of the characters between ``$`` and ``*``; the name is kept for this module's users.


def canonical_odom_py(line: bytes) -> tuple[int, float, float] | None:
    """(t_ms, v_left, v_right) of a line in the canonical form with a right checksum,
    else None (the general path then decides, and counts)."""
    m = _CANONICAL.fullmatch(line)
    if m is None:
        return None
    f_ms, f_left, f_right, hh = m.groups()
    if int(hh, 16) != xor_checksum(line[1:-3]):
        return None
    return int(f_ms), float(f_left), float(f_right)


try:  # the same in C (protocol/_fastcodec.c), held to this one by the tests
    from ._fastcodec import canonical_odom
except ImportError:  # pragma: no cover - built wherever a C compiler is
    canonical_odom = canonical_odom_py


def encode_odom(t_ms: int, v_left: float, v_right: float) -> bytes:
    """One ``$ODOM`` line without terminator, with checksum.

    ``t_ms`` is reduced modulo 2**32, as the controller's counter wraps; speeds are
    written with 4 decimals (0.1 mm/s). Non-finite speeds are written as ``nan``/``inf``
    so fakes can exercise the decoder's rejection.
    """
    body = b"ODOM,%d,%.4f,%.4f" % (t_ms % _U32, v_left, v_right)
    return b"$%s*%02X" % (body, xor_checksum(body))


def encode_csv(v_left: float, v_right: float) -> bytes:
    """One ``csv`` protocol line without terminator."""
    return b"%.4f,%.4f" % (v_left, v_right)


def _check_limits(max_dt: float, max_wheel_speed: float) -> None:
    if not (math.isfinite(max_dt) and max_dt > 0):
        raise ValueError(f"max_dt must be a positive number of seconds, got {max_dt!r}")
    if not (math.isfinite(max_wheel_speed) and max_wheel_speed > 0):
        raise ValueError(f"max_wheel_speed must be a positive m/s value, got {max_wheel_speed!r}")


def _speeds(
    tally: Tally, f_left: bytes, f_right: bytes, limit: float
) -> tuple[float, float] | None:
    """Parse and range-check two speed fields; count and return None when bad."""
    if _NUMBER.fullmatch(f_left) is None or _NUMBER.fullmatch(f_right) is None:
        tally.rejected("syntax")
        return None
    v_left = float(f_left)
    v_right = float(f_right)
    if not (math.isfinite(v_left) and math.isfinite(v_right)):
        tally.rejected("non_finite")
        return None
    if abs(v_left) > limit or abs(v_right) > limit:
        tally.rejected("range")
        return None
    return v_left, v_right


class _LineDecoder:
    """What both text protocols share: their limits and their tally."""

    def __init__(
        self,
        *,
        max_dt: float = 0.5,
        max_wheel_speed: float = 5.0,
        require_checksum: bool = True,
    ) -> None:
        _check_limits(max_dt, max_wheel_speed)
        self.max_dt = max_dt
        self.max_wheel_speed = max_wheel_speed
        self.require_checksum = require_checksum
        self.tally = Tally()


class OdomDecoder(_LineDecoder):
    """Decoder for the ``odom`` protocol (``$ODOM,<t_ms>,<v_left>,<v_right>*hh``).

    Tally keys: ``used``; ``ignored:empty``, ``ignored:sentence`` (another ``$XXX``
    sentence with a valid checksum: not for us); ``rejected:syntax``,
    ``rejected:checksum``, ``rejected:no_checksum``, ``rejected:non_finite``,
    ``rejected:range``, ``rejected:duplicate`` (same ``t_ms`` as the previous sample).

    dt = (t_ms - previous t_ms) mod 2**32 / 1000 against the last *accepted* sample, so a
    rejected line's interval is covered by the next good sample instead of being lost.
    The first sample, or a difference beyond ``max_dt`` (lost lines, or a controller
    restart whose counter jumped back to 0), gives ``dt=None``.
    """

    def __init__(self, **limits: Any) -> None:
        super().__init__(**limits)
        self._last_ms: int | None = None
        self._max_ms = self.max_dt * 1000.0  # compared with integer millisecond differences

    def reset(self) -> None:
        """Forget the time anchor (e.g. after a reconnect): the next sample has dt=None."""
        self._last_ms = None

    def decode(self, t: float, line: bytes) -> list[WheelSpeeds]:
        """Decode one framed line received at ``t`` (seconds, monotonic)."""
        parsed = canonical_odom(line)
        if parsed is not None:
            ws = self.canonical(t, *parsed)
            if ws is not None:
                return [ws]
        return self._decode_general(t, line)

    def canonical(self, t: float, t_ms: int, v_left: float, v_right: float) -> WheelSpeeds | None:
        """The sample of a canonical line's numbers (``canonical_odom``), counted as used;
        None, counting nothing, when the general path must decide (and count): a speed
        beyond the limit or not finite, a duplicate, a counter beyond 32 bits."""
        dt = self.canonical_dt(t_ms, v_left, v_right)
        return None if dt is False else WheelSpeeds(t, v_left, v_right, dt)

    def canonical_dt(
        self, t_ms: int, v_left: float, v_right: float
    ) -> float | Literal[False] | None:
        """:meth:`canonical` without its message: the sample's ``dt`` (None: the first
        sample or a gap), counted as used, or False when the general path must decide.
        ``msd700d replay`` takes the numbers straight to ``Estimator.on_wheel_speeds``."""
        limit = self.max_wheel_speed
        # inf fails these comparisons and goes to the general path, as do a
        # duplicate and a counter beyond 32 bits.
        if -limit <= v_left <= limit and -limit <= v_right <= limit and t_ms < _U32:
            last = self._last_ms
            if last is None:
                self._last_ms = t_ms
                self.tally["used"] += 1  # Tally.used, inline: once per sample
                return None
            diff = (t_ms - last) % _U32
            if diff:
                self._last_ms = t_ms
                self.tally["used"] += 1
                return diff / 1000.0 if diff <= self._max_ms else None
        return False

    def _decode_general(self, t: float, line: bytes) -> list[WheelSpeeds]:
        """Every line the canonical form does not cover, with its tally reason."""
        tally = self.tally
        line = line.rstrip(_TRAILING_WS)
        if not line:
            tally.ignored("empty")
            return []
        # The last '$' starts the sentence: leading garbage (a torn first line after the
        # port opens) is skipped, and the checksum still vouches for what follows.
        start = line.rfind(b"$")
        if start < 0:
            tally.rejected("syntax")
            return []
        star = line.rfind(b"*")
        if star > start:
            body = line[start + 1 : star]
            hh = line[star + 1 :]
            if _HEX2.fullmatch(hh) is None:
                tally.rejected("syntax")
                return []
            if int(hh, 16) != xor_checksum(body):
                tally.rejected("checksum")
                return []
        else:
            body = line[start + 1 :]
            if self.require_checksum:
                tally.rejected("no_checksum")
                return []
        fields = body.split(b",")
        if fields[0] != b"ODOM":
            if _NAME.fullmatch(fields[0]) is not None:
                tally.ignored("sentence")
            else:
                tally.rejected("syntax")
            return []
        if len(fields) != 4 or _UINT.fullmatch(fields[1]) is None:
            tally.rejected("syntax")
            return []
        t_ms = int(fields[1])
        if t_ms >= _U32:
            tally.rejected("range")
            return []
        speeds = _speeds(tally, fields[2], fields[3], self.max_wheel_speed)
        if speeds is None:
            return []
        last = self._last_ms
        dt: float | None = None
        if last is not None:
            diff = (t_ms - last) % _U32
            if diff == 0:
                tally.rejected("duplicate")
                return []
            if diff <= self._max_ms:
                dt = diff / 1000.0
        self._last_ms = t_ms
        tally.used()
        return [WheelSpeeds(t, speeds[0], speeds[1], dt)]


class CsvOdomDecoder(_LineDecoder):
    """Decoder for the ``csv`` protocol (``<v_left>,<v_right>``), dt from receive times.

    Tally keys: ``used``; ``ignored:empty``; ``rejected:syntax``, ``rejected:non_finite``,
    ``rejected:range``. The first sample, a receive-time gap beyond ``max_dt`` or time
    going backwards gives ``dt=None``. Two lines stamped with the same receive time (read
    in one chunk) are both used, the second with ``dt=0.0``: the text cannot tell a
    duplicate from a new sample, and the total integrated time stays right.

    ``require_checksum`` is accepted for a uniform interface; the protocol has none.
    """

    def __init__(self, **limits: Any) -> None:
        super().__init__(**limits)
        self._last_t: float | None = None

    def reset(self) -> None:
        """Forget the time anchor: the next sample has dt=None."""
        self._last_t = None

    def decode(self, t: float, line: bytes) -> list[WheelSpeeds]:
        """Decode one framed line received at ``t`` (seconds, monotonic)."""
        tally = self.tally
        line = line.strip(_TRAILING_WS)
        if not line:
            tally.ignored("empty")
            return []
        fields = line.split(b",")
        if len(fields) != 2:
            tally.rejected("syntax")
            return []
        speeds = _speeds(
            tally,
            fields[0].strip(_TRAILING_WS),
            fields[1].strip(_TRAILING_WS),
            self.max_wheel_speed,
        )
        if speeds is None:
            return []
        last = self._last_t
        dt: float | None = None
        if last is not None:
            diff = t - last  # NaN compares false below: no dt
            if 0.0 <= diff <= self.max_dt:
                dt = diff
        self._last_t = t
        tally.used()
        return [WheelSpeeds(t, speeds[0], speeds[1], dt)]


#: Protocol name (config ``[odometry] protocol``) -> decoder class.
DECODERS: dict[str, type[OdomDecoder] | type[CsvOdomDecoder]] = {
    "odom": OdomDecoder,
    "csv": CsvOdomDecoder,
}

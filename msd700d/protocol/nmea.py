"""NMEA 0183 sentences -> :class:`GpsFix` (at once) and :class:`GpsEpoch` (when closed).

One framed line per :meth:`NmeaDecoder.decode` call. Each line increments exactly one key
of ``decoder.tally``:

``used``
    a GGA, RMC, GLL, GNS, GST, GSA, VTG or ZDA sentence that was merged into an epoch;
``ignored:no_fix``
    a well-formed position or course sentence whose own flags say it is not a measured
    fix: GGA quality 0 (invalid), 6 (estimated / dead reckoning), 7 (manual), 8
    (simulator) or an empty position; RMC/GLL status V or mode N/E/M/S; GNS without a
    measured constellation; VTG mode N. Its time, status, quality and satellite count
    still go into the epoch; its position does not (the estimator does its own dead
    reckoning, so a receiver's extrapolation must not be fused as a fix);
``ignored:<TYPE>``
    a well-formed standard sentence we have no use for (GSV, TXT, VDM …);
``ignored:proprietary`` / ``ignored:unknown``
    ``$P…`` sentences / addresses that are not ``<talker><type>`` with 5 letters;
``rejected:<reason>``
    ``garbage`` (no ``$``/``!``), ``no_checksum``, ``checksum`` (wrong or malformed
    ``*hh``), ``syntax`` (bad address, too few fields), ``field`` (a field that does not
    parse or is out of range: a time of 25 h, a latitude of 95°, a signed latitude with
    a hemisphere letter, an empty hemisphere …).

Framing is the caller's (:class:`~msd700d.protocol.framing.LineFramer`); this module
only has to cope with what a line can hold. Leading garbage and a ``$$`` prefix are
skipped by starting at the *last* ``$`` (or ``!``) of the line, as gpsd's packetizer
does: in the captures, glued lines are a truncated sentence followed by a complete one.
If that candidate fails its checksum, earlier ``$`` positions are tried, so a complete
sentence followed by a torn one is not lost. One line yields at most one sentence.

Epochs: sentences with the same UTC time of day (to the millisecond) form one epoch,
and a sentence with another time closes it — or, once an epoch closed that way has
shown the receiver's cycle (its sentence types), the epoch's own last sentence of that
cycle closes it, a receiver period sooner (its course reaches the estimator when it is
complete). A sentence that comes for an epoch already closed that way (the cycle grew:
a GST every few epochs) gets an epoch of its own with that time, without a second
:class:`GpsFix`, and the cycle is learnt again. Sentences without a time (GSA, VTG, or a
timed type with an empty time field) join the current epoch. The
first valid position of an epoch is emitted at once as a :class:`GpsFix` carrying what
the epoch knows so far, so the estimator never waits for the epoch to close; later
positions of the same epoch only refine the :class:`GpsEpoch` emitted when the epoch
closes, or on :meth:`NmeaDecoder.flush`. Within an epoch the last
valid position wins, like gpsd's last report of a cycle.

Dates come from RMC (``ddmmyy``; ``yy`` < 80 is 20yy, else 19yy: gpsd's century 2000
with its fold at 2080) or ZDA. The last date is carried to later
epochs, advancing a day when the time of day falls back by more than 12 h (midnight).

Pure: no I/O, no clock; ``t`` (receive time) comes with every line.
"""

from __future__ import annotations

import datetime as _dt
import math
import re
from collections.abc import Callable

from msd700d.messages import GpsEpoch, GpsFix, Message
from msd700d.protocol.checksum import xor_checksum
from msd700d.protocol.tally import Tally

__all__ = ["KMH_TO_MPS", "KNOTS_TO_MPS", "SENTENCE_TYPES", "NmeaDecoder", "nmea_latlon"]

KNOTS_TO_MPS = 1852.0 / 3600.0
KMH_TO_MPS = 1.0 / 3.6
SENTENCE_TYPES = ("GGA", "RMC", "GLL", "GNS", "GST", "GSA", "VTG", "ZDA")

_HEXDIGITS = "0123456789abcdefABCDEF"
# Two hex digits in either case -> value: one dict lookup validates and converts.
_HEX: dict[bytes, int] = {(a + b).encode(): int(a + b, 16) for a in _HEXDIGITS for b in _HEXDIGITS}

# Mode indicator (RMC/GLL/VTG field, GNS per-system string) -> GGA-style quality.
_MODE_QUALITY = {65: 1, 68: 2, 80: 3, 82: 4, 70: 5, 69: 6, 77: 7, 83: 8}  # A D P R F E M S
_N = 78  # ord("N"): mode "data not valid"
# Qualities that are not measurements: 0 invalid, 6 estimated (dead reckoning), 7 manual
# input, 8 simulator. The estimator does its own dead reckoning from odometry; fusing
# the receiver's extrapolation as if it were a fix would count the same motion twice.
_NOT_MEASURED = frozenset((0, 6, 7, 8))
# Preference among GNS per-system modes: RTK fixed > float > PPS > DGPS > GPS > the rest.
_GNS_RANK = {0: 0, 8: 1, 7: 2, 6: 3, 1: 4, 2: 5, 3: 6, 5: 7, 4: 8}
_NOT_MEASURED_MODES = frozenset((b"N", b"E", b"M", b"S"))  # RMC/GLL/VTG mode indicator

USED = "used"
NO_FIX = "ignored:no_fix"
R_GARBAGE = "rejected:garbage"
R_NOCK = "rejected:no_checksum"
R_CK = "rejected:checksum"
R_SYNTAX = "rejected:syntax"
R_FIELD = "rejected:field"
I_PROP = "ignored:proprietary"
I_UNKNOWN = "ignored:unknown"

_HALF_DAY = 43200.0
_MAX_ROUTES = 256

Handler = Callable[[float, list[bytes], list[Message]], str]


def nmea_latlon(value: bytes, hemi: bytes, pos: bytes, neg: bytes, max_deg: float) -> float:
    """``[d]ddmm.mmmm`` + hemisphere -> signed degrees, computed as gpsd does
    (``modf(v / 100)`` then ``d + m / 60``) so results agree with gpsd bit for bit
    up to float parsing. Raises ValueError on anything out of range; a negative
    magnitude (seen with a hemisphere letter from a Unicore UM981) and a value without
    degree digits (decimal degrees from a misconfigured device?) are rejected rather
    than guessed at."""
    if hemi == pos:
        sign = 1.0
    elif hemi == neg:
        sign = -1.0
    else:
        raise ValueError("hemisphere")
    dot = value.find(b".")
    if (dot if dot >= 0 else len(value)) < 3:
        # "37.352387": no degree digits. Either degree-less (non-conforming) or, as
        # misconfigured devices send, decimal degrees; both readings cannot be told
        # apart, so neither is guessed.
        raise ValueError("no degrees")
    x = float(value)
    if not 0.0 <= x < 18100.0:  # also false for nan
        raise ValueError("range")
    q = x / 100.0
    d = int(q)
    m = 100.0 * (q - d)  # q - d is exactly modf's fractional part
    if m >= 60.0:
        raise ValueError("minutes")
    deg = d + m / 60.0
    if deg > max_deg:
        raise ValueError("range")
    return sign * deg


def _tod(f: bytes) -> float:
    """``hhmmss[.sss]`` -> seconds since midnight (ValueError if malformed)."""
    n = len(f)
    if n < 6 or not f[:6].isdigit():
        raise ValueError("time")
    if n > 6 and (f[6] != 46 or (n > 7 and not f[7:].isdigit())):
        raise ValueError("time")
    h = (f[0] - 48) * 10 + f[1] - 48
    mi = (f[2] - 48) * 10 + f[3] - 48
    s = float(f[4:])
    if h > 23 or mi > 59 or s >= 61.0:
        raise ValueError("time")
    return h * 3600 + mi * 60 + s


def _opt_float(f: bytes) -> float | None:
    if not f:
        return None
    v = float(f)
    if not math.isfinite(v):
        raise ValueError("non-finite")
    return v


def _opt_nonneg(f: bytes) -> float | None:
    v = _opt_float(f)
    if v is not None and v < 0.0:
        raise ValueError("negative")
    return v


def _opt_int(f: bytes) -> int | None:
    if not f:
        return None
    if not f.isdigit():
        raise ValueError("int")
    return int(f)


def _next_day(date: tuple[int, int, int]) -> tuple[int, int, int]:
    d = _dt.date(*date) + _dt.timedelta(days=1)
    return (d.year, d.month, d.day)


class _Epoch:
    """Mutable accumulator for the sentences of one epoch.

    Unset fields fall back to the class attributes below, so opening an epoch (once per
    receiver cycle) assigns five attributes instead of twenty-five.
    """

    fix_sent = False
    own_date = False
    late = False  # sentences of an epoch already closed early (see NmeaDecoder._cycle)
    lat: float | None = None
    lon: float | None = None
    alt: float | None = None
    geoid_sep: float | None = None
    gga_quality: int | None = None
    gns_quality: int | None = None
    status_quality: int | None = None
    gga_sats: int | None = None
    gns_sats: int | None = None
    gsa_sats: int | None = None
    hdop: float | None = None
    gsa_hdop: float | None = None
    speed: float | None = None
    course: float | None = None
    sigma_lat: float | None = None
    sigma_lon: float | None = None
    sigma_alt: float | None = None
    status: str | None = None
    mode: str | None = None

    def __init__(
        self, t: float, utc: float | None, key: int | None, date: tuple[int, int, int] | None
    ) -> None:
        self.t = t
        self.utc = utc
        self.key = key
        self.date = date
        self.sentences: list[str] = []

    def quality(self) -> int | None:
        if self.gga_quality is not None:
            return self.gga_quality
        if self.gns_quality is not None:
            return self.gns_quality
        return self.status_quality

    def satellites(self) -> int | None:
        if self.gga_sats is not None:
            return self.gga_sats
        if self.gns_sats is not None:
            return self.gns_sats
        return self.gsa_sats

    def best_hdop(self) -> float | None:
        return self.hdop if self.hdop is not None else self.gsa_hdop

    # The messages are built with the fields spelt out rather than from a shared dict
    # unpacked with **: that halves the cost of building them (~2.5 µs each, twice an
    # epoch), a tenth of a GPS line's decode. Positionally, in the dataclass's field
    # order (the comments name them): keywords cost ~1.2 µs more a message here.

    def fix(self, t: float, lat: float, lon: float, talker: str, sentence: str) -> GpsFix:
        """The epoch's position ``lat``/``lon`` as a GpsFix received at ``t``."""
        return GpsFix(
            t,
            lat,
            lon,
            self.alt,
            self.quality(),
            self.satellites(),
            self.best_hdop(),  # hdop
            self.utc,
            self.date,
            self.speed,  # speed_mps
            self.course,  # course_deg
            self.sigma_lat,
            self.sigma_lon,
            self.sigma_alt,
            talker,
            sentence,
            self.geoid_sep,
        )

    def epoch(self) -> GpsEpoch:
        """Everything the epoch knows, as the GpsEpoch that closes it."""
        return GpsEpoch(
            self.t,
            self.utc,
            self.date,
            self.lat,
            self.lon,
            self.alt,
            self.quality(),
            self.satellites(),
            self.best_hdop(),  # hdop
            self.speed,  # speed_mps
            self.course,  # course_deg
            self.sigma_lat,
            self.sigma_lon,
            self.sigma_alt,
            self.status,
            self.mode,
            tuple(self.sentences),
        )


class NmeaDecoder:
    """Decode framed NMEA 0183 lines; see the module docstring for the rules.

    ``require_checksum=False`` accepts a sentence without ``*hh``; a present but wrong
    checksum is always rejected.
    """

    def __init__(self, *, require_checksum: bool = True) -> None:
        self.require_checksum = require_checksum
        self.tally = Tally()
        self._ep: _Epoch | None = None
        # The sentence types of the last epoch closed by the next one's time (sorted):
        # an epoch holding them all is closed at once, not a receiver period later when
        # the next epoch's first sentence arrives. Its course is then fused that much
        # sooner: after a spin whose turn is not known, the heading stays 50-100° off
        # until it is (docs/accuracy.md, "Spins"). None until learnt, and after a
        # sentence came for an epoch closed early (the receiver's cycle grew).
        self._cycle: list[str] | None = None
        self._early_key: int | None = None  # the time key of the epoch closed early
        self._early_utc: float | None = None  # and its time of day
        self._date: tuple[int, int, int] | None = None  # last known date
        self._date_utc: float | None = None  # time of day of the epoch that date is for
        self._last_ddmmyy = b""
        self._last_ddmmyy_date: tuple[int, int, int] | None = None
        self._routes: dict[bytes, str | Handler] = {}
        # Caches of the last parsed field (valid only after a successful parse).
        self._tod_field = self._lat_field = self._lon_field = b"\xff"
        self._lat_hemi = self._lon_hemi = b""
        self._tod_value = self._lat_value = self._lon_value = 0.0
        self._handlers = {
            b"GGA": self._gga,
            b"RMC": self._rmc,
            b"GLL": self._gll,
            b"GNS": self._gns,
            b"GST": self._gst,
            b"GSA": self._gsa,
            b"VTG": self._vtg,
            b"ZDA": self._zda,
        }

    # ------------------------------------------------------------------ boundary

    def decode(self, t: float, line: bytes) -> list[Message]:
        """Decode one line (no terminator) received at ``t``; never raises on input."""
        out: list[Message] = []
        self.tally[self._line(t, line, out)] += 1
        ep = self._ep
        cycle = self._cycle
        if (
            ep is not None
            and cycle is not None
            and len(ep.sentences) == len(cycle)
            and ep.key is not None
            and sorted(ep.sentences) == cycle
        ):
            self._early_key = ep.key
            self._early_utc = ep.utc
            self._close(out)
        return out

    def flush(self, t: float) -> list[Message]:
        """Close the open epoch (end of input); returns its :class:`GpsEpoch`, if any.
        ``t`` is unused except as the documented end time: epochs carry the receive time
        of their first sentence."""
        del t
        out: list[Message] = []
        self._close(out)
        return out

    # ------------------------------------------------------------------ framing

    def _line(self, t: float, line: bytes, out: list[Message]) -> str:
        i = line.rfind(b"$")
        if i < 0:
            i = line.rfind(b"!")  # AIS and other encapsulated sentences
            if i < 0:
                return R_GARBAGE
        f = self._fields(line, i)
        if type(f) is str:
            # The last start failed: a complete sentence may precede a torn one.
            first_reason = f
            k = i
            while k > 0:
                k = max(line.rfind(b"$", 0, k), line.rfind(b"!", 0, k))
                if k < 0:
                    break
                f = self._fields(line, k)
                if type(f) is not str:
                    break
            if type(f) is str:
                return first_reason
        return self._sentence(t, f, out)  # type: ignore[arg-type]

    def _fields(self, line: bytes, i: int) -> list[bytes] | str:
        s = line.find(b"*", i)
        if s < 0:
            if self.require_checksum:
                return R_NOCK
            return line[i + 1 :].rstrip(b" \t").split(b",")
        want = _HEX.get(line[s + 1 : s + 3])
        if want is None:
            return R_CK
        body = line[i + 1 : s]
        if xor_checksum(body) != want:
            return R_CK
        return body.split(b",")

    def _sentence(self, t: float, f: list[bytes], out: list[Message]) -> str:
        route = self._routes.get(f[0])
        if route is None:
            route = self._route(f[0])
        if type(route) is str:
            return route
        try:
            return route(t, f, out)  # type: ignore[operator]
        except (ValueError, IndexError, OverflowError):
            return R_FIELD

    def _route(self, addr: bytes) -> str | Handler:
        """The handler of an address, or the tally key if it has none (cached: a
        receiver uses a handful of addresses; the cache is bounded for garbage)."""
        route: str | Handler
        if addr[:1] == b"P":  # whatever follows: $P is reserved for manufacturers
            route = I_PROP
        elif len(addr) == 5 and addr.isalpha() and addr.isupper():
            typ = addr[2:]
            handler = self._handlers.get(typ)
            route = handler if handler is not None else "ignored:" + typ.decode("ascii")
        elif addr.isalnum() and addr.isupper() and addr.isascii():
            route = I_UNKNOWN
        else:
            route = R_SYNTAX
        if len(self._routes) < _MAX_ROUTES:
            self._routes[addr] = route
        return route

    # ------------------------------------------------------------------ epochs

    def _epoch_at(self, t: float, tod: float | None, out: list[Message]) -> _Epoch:
        """The epoch a sentence with time of day ``tod`` (None: no time) belongs to,
        closing the current one if the time differs."""
        ep = self._ep
        if tod is None:
            if ep is None:
                if self._early_key is not None:
                    # After an epoch closed early, before the next one's time: its own.
                    return self._late_epoch(t)
                ep = self._ep = _Epoch(t, None, None, self._date)
            return ep
        key = round(tod * 1000.0)
        if ep is not None:
            if ep.key == key:
                return ep
            if ep.key is None:  # time-less sentences opened it: adopt this time
                ep.key = key
                ep.utc = tod
                if not ep.own_date:
                    ep.date = self._carry_date(tod)
                return ep
            if not ep.late:
                self._cycle = sorted(ep.sentences)
            self._close(out)
        elif key == self._early_key:
            return self._late_epoch(t)
        self._early_key = None
        ep = self._ep = _Epoch(t, tod, key, self._carry_date(tod))
        return ep

    def _late_epoch(self, t: float) -> _Epoch:
        """A sentence of the epoch closed early: the receiver sends more than the cycle
        learnt. It goes into an epoch of its own with that time, whose position is not
        sent as a second GpsFix; early closing stops until an epoch closed by the next
        one's time has shown the cycle again."""
        self._cycle = None
        ep = self._ep = _Epoch(t, self._early_utc, self._early_key, self._date)
        ep.fix_sent = True
        ep.late = True
        return ep

    def _carry_date(self, tod: float) -> tuple[int, int, int] | None:
        date = self._date
        if date is None:
            return None
        last = self._date_utc
        if last is not None and tod < last - _HALF_DAY:
            date = self._date = _next_day(date)
        self._date_utc = tod
        return date

    def _set_date(self, ep: _Epoch, date: tuple[int, int, int]) -> None:
        ep.date = date
        ep.own_date = True
        self._date = date
        self._date_utc = ep.utc

    def _close(self, out: list[Message]) -> None:
        ep = self._ep
        if ep is None:
            return
        self._ep = None
        out.append(ep.epoch())

    def _position(
        self, t: float, ep: _Epoch, lat: float, lon: float, f0: bytes, out: list[Message]
    ) -> None:
        """A valid position was merged into ``ep``: emit the epoch's one GpsFix."""
        ep.lat = lat
        ep.lon = lon
        if ep.fix_sent:
            return
        ep.fix_sent = True
        out.append(ep.fix(t, lat, lon, f0[:2].decode("ascii"), f0[2:].decode("ascii")))

    # ------------------------------------------------------------------ sentences
    # Each handler parses every field into locals first (raising ValueError /
    # IndexError on bad input) and only then touches decoder state, so a rejected
    # sentence changes nothing.

    def _gga(self, t: float, f: list[bytes], out: list[Message]) -> str:
        # GGA,time,lat,N,lon,E,quality,sats,hdop,alt,M,sep,M,age,station
        if len(f) < 7:
            return R_SYNTAX
        tod = self._time(f[1]) if f[1] else None
        quality = _opt_int(f[6]) or 0  # empty: no fix (some receivers while searching)
        sats = _opt_int(f[7]) if len(f) > 7 else None
        hdop = _opt_nonneg(f[8]) if len(f) > 8 else None
        alt = _opt_float(f[9]) if len(f) > 9 else None
        sep = _opt_float(f[11]) if len(f) > 11 else None
        valid = quality not in _NOT_MEASURED and bool(f[2] or f[4])
        if valid:
            lat = self._lat(f[2], f[3])
            lon = self._lon(f[4], f[5])
        ep = self._epoch_at(t, tod, out)
        ep.sentences.append("GGA")
        ep.gga_quality = quality
        if sats is not None:
            ep.gga_sats = sats
        if hdop is not None:
            ep.hdop = hdop
        if not valid:
            return NO_FIX
        if alt is not None:
            ep.alt = alt + sep if sep is not None else alt
            ep.geoid_sep = sep
        self._position(t, ep, lat, lon, f[0], out)
        return USED

    def _rmc(self, t: float, f: list[bytes], out: list[Message]) -> str:
        # RMC,time,status,lat,N,lon,E,knots,course,ddmmyy,magvar,E,mode[,navstatus]
        if len(f) < 10:
            return R_SYNTAX
        tod = self._time(f[1]) if f[1] else None
        status = f[2]
        mode = f[12][:1] if len(f) > 12 else b""
        valid = status == b"A" and mode not in _NOT_MEASURED_MODES and bool(f[3] or f[5])
        if status not in (b"A", b"V"):
            return R_FIELD
        date = None
        if valid:
            lat = self._lat(f[3], f[4])
            lon = self._lon(f[5], f[6])
            speed = _opt_nonneg(f[7])
            course = _opt_float(f[8])
            # A void RMC's date is not trusted: receivers send junk dates while
            # searching (gp-320fw cold boot), as gpsd also assumes.
            if f[9]:
                date = self._ddmmyy(f[9])
        ep = self._epoch_at(t, tod, out)
        ep.sentences.append("RMC")
        ep.status = status.decode("ascii")
        if mode:
            ep.mode = mode.decode("ascii")
        if not valid:
            return NO_FIX
        ep.status_quality = _MODE_QUALITY.get(mode[0], 1) if mode else 1
        if date is not None and ep.utc is not None:
            self._set_date(ep, date)
        if speed is not None:
            ep.speed = speed * KNOTS_TO_MPS
        if course is not None:
            ep.course = course
        self._position(t, ep, lat, lon, f[0], out)
        return USED

    def _gll(self, t: float, f: list[bytes], out: list[Message]) -> str:
        # GLL,lat,N,lon,E,time,status[,mode]
        if len(f) < 5:
            return R_SYNTAX
        tod = self._time(f[5]) if len(f) > 5 and f[5] else None
        status = f[6] if len(f) > 6 else b""
        mode = f[7][:1] if len(f) > 7 else b""
        valid = status == b"A" and mode not in _NOT_MEASURED_MODES and bool(f[1] or f[3])
        if valid:
            lat = self._lat(f[1], f[2])
            lon = self._lon(f[3], f[4])
        ep = self._epoch_at(t, tod, out)
        ep.sentences.append("GLL")
        if not valid:
            return NO_FIX
        if ep.status_quality is None:
            ep.status_quality = _MODE_QUALITY.get(mode[0], 1) if mode else 1
        self._position(t, ep, lat, lon, f[0], out)
        return USED

    def _gns(self, t: float, f: list[bytes], out: list[Message]) -> str:
        # GNS,time,lat,N,lon,E,modes,sats,hdop,alt(MSL),sep,age,station[,navstatus]
        if len(f) < 7:
            return R_SYNTAX
        tod = self._time(f[1]) if f[1] else None
        modes = f[6]
        # One mode character per constellation ("AAN"); the best one describes the fix.
        quality = 0
        for c in modes:
            q = _MODE_QUALITY.get(c)
            if q is None:
                if c != _N:
                    raise ValueError("mode")
            elif _GNS_RANK[q] > _GNS_RANK[quality]:
                quality = q
        sats = _opt_int(f[7]) if len(f) > 7 else None
        hdop = _opt_nonneg(f[8]) if len(f) > 8 else None
        alt = _opt_float(f[9]) if len(f) > 9 else None
        sep = _opt_float(f[10]) if len(f) > 10 else None
        valid = quality not in _NOT_MEASURED and bool(f[2] or f[4])
        if valid:
            lat = self._lat(f[2], f[3])
            lon = self._lon(f[4], f[5])
        ep = self._epoch_at(t, tod, out)
        ep.sentences.append("GNS")
        if modes:
            ep.mode = modes.decode("ascii")
        ep.gns_quality = quality
        if sats is not None:
            ep.gns_sats = sats
        if hdop is not None and ep.hdop is None:
            ep.hdop = hdop
        if not valid:
            return NO_FIX
        if alt is not None and ep.alt is None:
            ep.alt = alt + sep if sep is not None else alt
            ep.geoid_sep = sep
        self._position(t, ep, lat, lon, f[0], out)
        return USED

    def _gst(self, t: float, f: list[bytes], out: list[Message]) -> str:
        # GST,time,rms,major,minor,orientation,sigma_lat,sigma_lon,sigma_alt
        if len(f) < 9:
            return R_SYNTAX
        tod = self._time(f[1]) if f[1] else None
        s_lat = _opt_nonneg(f[6])
        s_lon = _opt_nonneg(f[7])
        s_alt = _opt_nonneg(f[8])
        ep = self._epoch_at(t, tod, out)
        ep.sentences.append("GST")
        if s_lat is not None:
            ep.sigma_lat = s_lat
        if s_lon is not None:
            ep.sigma_lon = s_lon
        if s_alt is not None:
            ep.sigma_alt = s_alt
        return USED

    def _gsa(self, t: float, f: list[bytes], out: list[Message]) -> str:
        # GSA,A/M,fixtype,prn x12,pdop,hdop,vdop[,system]
        n = len(f)
        if n < 18:
            return R_SYNTAX
        if f[2] not in (b"1", b"2", b"3", b""):
            return R_FIELD
        # 12 PRN slots (+ a system id since NMEA 4.1); a few receivers send more slots.
        last_prn = 15 if n == 19 else n - 3
        used = 0
        for prn in f[3:last_prn]:
            if prn:
                used += 1
        hdop = _opt_nonneg(f[last_prn + 1])
        ep = self._epoch_at(t, None, out)
        ep.sentences.append("GSA")
        if f[2] != b"1":
            ep.gsa_sats = (ep.gsa_sats or 0) + used
        if hdop is not None:
            ep.gsa_hdop = hdop
        return USED

    def _vtg(self, t: float, f: list[bytes], out: list[Message]) -> str:
        # VTG,course,T,course_mag,M,knots,N[,kmh,K[,mode]]; NMEA 1.x: VTG,course,mag,knots,kmh
        n = len(f)
        if n >= 7 and f[2] in (b"T", b""):  # km/h and mode are missing in some
            course = _opt_float(f[1])
            kmh = _opt_nonneg(f[7]) if n > 7 else None
            knots = _opt_nonneg(f[5])
            mode = f[9][:1] if n > 9 else b""
        elif n == 5:
            course = _opt_float(f[1])
            knots = _opt_nonneg(f[3])
            kmh = _opt_nonneg(f[4])
            mode = b""
        else:
            return R_SYNTAX
        ep = self._epoch_at(t, None, out)
        ep.sentences.append("VTG")
        if mode == b"N":
            return NO_FIX
        if kmh is not None:
            ep.speed = kmh * KMH_TO_MPS
        elif knots is not None:
            ep.speed = knots * KNOTS_TO_MPS
        if course is not None:
            ep.course = course
        return USED

    def _zda(self, t: float, f: list[bytes], out: list[Message]) -> str:
        # ZDA,time,day,month,year,zone_h,zone_m
        if len(f) < 5:
            return R_SYNTAX
        tod = self._time(f[1]) if f[1] else None
        date = None
        if f[2] and f[3] and f[4]:
            y = _opt_int(f[4])
            if y is None or len(f[4]) != 4:
                raise ValueError("year")
            d = _dt.date(y, _opt_int(f[3]) or 0, _opt_int(f[2]) or 0)
            date = (d.year, d.month, d.day)
        ep = self._epoch_at(t, tod, out)
        ep.sentences.append("ZDA")
        if date is not None and ep.utc is not None:
            self._set_date(ep, date)
        return USED

    # One-entry caches: the sentences of an epoch repeat its time and usually its
    # position strings (GGA, RMC, GLL, GST, ZDA), so each is parsed once per epoch.

    def _time(self, f: bytes) -> float:
        if f != self._tod_field:
            self._tod_value = _tod(f)
            self._tod_field = f
        return self._tod_value

    def _lat(self, v: bytes, hemi: bytes) -> float:
        if v != self._lat_field or hemi != self._lat_hemi:
            self._lat_value = nmea_latlon(v, hemi, b"N", b"S", 90.0)
            self._lat_field = v
            self._lat_hemi = hemi
        return self._lat_value

    def _lon(self, v: bytes, hemi: bytes) -> float:
        if v != self._lon_field or hemi != self._lon_hemi:
            self._lon_value = nmea_latlon(v, hemi, b"E", b"W", 180.0)
            self._lon_field = v
            self._lon_hemi = hemi
        return self._lon_value

    def _ddmmyy(self, f: bytes) -> tuple[int, int, int]:
        if f == self._last_ddmmyy and self._last_ddmmyy_date is not None:
            return self._last_ddmmyy_date
        if len(f) != 6 or not f.isdigit():
            raise ValueError("date")
        yy = int(f[4:6])
        # gpsd: century 2000 + yy, folded back 100 years from 2080 on.
        year = 2000 + yy if yy < 80 else 1900 + yy
        d = _dt.date(year, int(f[2:4]), int(f[0:2]))
        date = (d.year, d.month, d.day)
        self._last_ddmmyy = f
        self._last_ddmmyy_date = date
        return date


_SENTENCE = re.compile(rb"\$([A-Z][A-Z0-9]{2,9},[\x20-\x7e]*?)\*([0-9A-Fa-f]{2})")


def looks_like_nmea(data: bytes) -> bool:
    """True if ``data`` holds a complete checksummed NMEA sentence (the serial port's baud
    probe: a wrong baud rate yields no sentence whose checksum matches)."""
    return any(xor_checksum(m.group(1)) == int(m.group(2), 16) for m in _SENTENCE.finditer(data))

"""NmeaDecoder: sentence parsing, checksum policy, epoch merging, robustness."""

from __future__ import annotations

import csv
import math
from functools import reduce
from pathlib import Path

import pynmea2
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msd700d.messages import GpsEpoch, GpsFix, Message
from msd700d.protocol.checksum import xor_checksum as _xor
from msd700d.protocol.framing import LineFramer
from msd700d.protocol.nmea import KNOTS_TO_MPS, NmeaDecoder, nmea_latlon

DATA = Path(__file__).resolve().parent / "data"


def ck(body: str) -> bytes:
    """``$body*hh`` with a correct checksum."""
    raw = body.encode()
    return b"$%s*%02X" % (raw, reduce(lambda a, b: a ^ b, raw, 0))


def run(lines: list[bytes], dec: NmeaDecoder | None = None, flush: bool = True) -> list[Message]:
    dec = dec or NmeaDecoder()
    out: list[Message] = []
    for i, line in enumerate(lines):
        out += dec.decode(float(i), line)
    if flush:
        out += dec.flush(float(len(lines)))
    return out


def fixes(msgs: list[Message]) -> list[GpsFix]:
    return [m for m in msgs if isinstance(m, GpsFix)]


def epochs(msgs: list[Message]) -> list[GpsEpoch]:
    return [m for m in msgs if isinstance(m, GpsEpoch)]


def key_of(line: bytes, **kw: bool) -> str:
    dec = NmeaDecoder(**kw)
    dec.decode(0.0, line)
    assert dec.tally.frames == 1
    (key,) = dec.tally
    return key


GGA = "GPGGA,123519.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"
RMC = "GPRMC,123519.00,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W,A"


# --------------------------------------------------------------------------- checksum


@given(st.binary(max_size=600))
def test_xor_fold_equals_a_bytewise_xor(data: bytes) -> None:
    assert _xor(data) == reduce(lambda a, b: a ^ b, data, 0)


def test_checksum_is_required_by_default() -> None:
    assert key_of(b"$" + GGA.encode()) == "rejected:no_checksum"
    assert key_of(ck(GGA)) == "used"


def test_wrong_checksum_is_always_rejected() -> None:
    bad = ck(GGA)[:-2] + b"00"
    assert key_of(bad) == "rejected:checksum"
    assert key_of(bad, require_checksum=False) == "rejected:checksum"
    assert key_of(ck(GGA)[:-1]) == "rejected:checksum"  # torn "*4"
    assert key_of(ck(GGA)[:-2] + b"zz") == "rejected:checksum"


def test_missing_checksum_accepted_when_not_required() -> None:
    dec = NmeaDecoder(require_checksum=False)
    out = run([b"$" + GGA.encode() + b"  "], dec)
    assert dec.tally == {"used": 1}
    assert fixes(out)[0].lat == pytest.approx(48.1173)


def test_lowercase_checksum_digits_are_accepted() -> None:
    assert key_of(ck(GGA).lower()[:1] + ck(GGA)[1:-2] + ck(GGA)[-2:].lower()) == "used"


# --------------------------------------------------------------------------- framing quirks


def test_leading_garbage_and_double_dollar_are_skipped() -> None:
    assert key_of(b"\xb5b\x01\x07xx" + ck(GGA)) == "used"
    assert key_of(b"$" + ck(GGA)) == "used"  # st-teseo-liv4f style "$$GNGSA..."


def test_torn_sentence_followed_by_a_complete_one() -> None:
    line = b"$GPGGA,0301" + ck(RMC)
    out = run([line])
    assert [f.sentence for f in fixes(out)] == ["RMC"]


def test_complete_sentence_followed_by_a_torn_one() -> None:
    line = ck(GGA) + b"$GPRMC,1235"
    out = run([line])
    assert [f.sentence for f in fixes(out)] == ["GGA"]


def test_no_start_character_is_garbage() -> None:
    assert key_of(b"GPGGA,1,2,3") == "rejected:garbage"
    assert key_of(b"") == "rejected:garbage"


def test_ignored_and_unknown_sentences_are_counted_by_type() -> None:
    dec = NmeaDecoder()
    lines = [
        ck("GPGSV,3,3,09,24,03,046,"),
        ck("GNTXT,01,01,02,ANTENNA OK"),
        ck("PGRME,15.0,M,45.0,M,25.0,M"),
        ck("PSRFTXTVersion GSW3.2.2"),  # proprietary with spaces in the "address"
        ck("GPR00,A,B,C"),
        b"!AIVDM,1,1,,B,139QcE7P?w<tSF0l4Q@>4?wv0l08,0*02",
        ck("GP GGA,1"),
    ]
    run(lines, dec)
    assert dec.tally == {
        "ignored:GSV": 1,
        "ignored:TXT": 1,
        "ignored:proprietary": 2,
        "ignored:unknown": 1,
        "ignored:VDM": 1,
        "rejected:syntax": 1,
    }


@pytest.mark.parametrize("talker", ["GP", "GN", "GL", "GA", "GB", "BD", "QZ", "GI", "IN"])
def test_any_talker(talker: str) -> None:
    out = run([ck(talker + GGA[2:])])
    (fix,) = fixes(out)
    assert fix.talker == talker
    assert fix.sentence == "GGA"


# --------------------------------------------------------------------------- lat/lon


def gpsd_latlon(v: str, hemi: str) -> float:
    """gpsd's do_lat_lon(): modf(v / 100), then d + m / 60, sign by hemisphere."""
    x = float(v)
    frac, d = math.modf(x / 100.0)
    deg = d + 100.0 * frac / 60.0
    return -deg if hemi in "SW" else deg


@pytest.mark.parametrize(
    ("value", "hemi", "gpsd_printed"),
    [
        # values and gpsd's JSON output ("%.9f") from gpsd's own regression logs
        ("2037.72792", "N", "20.628798667"),
        ("08704.08478", "W", "-87.068079667"),
        ("2037.7279", "N", "20.628798333"),
        ("4624.2760975", "N", "46.404601625"),
        ("11701.2447959", "W", "-117.020746599"),
        ("0000.0000", "N", "0.000000000"),
        ("8959.9999999", "S", "-89.999999998"),
        ("17959.9999", "E", "179.999998333"),
    ],
)
def test_latlon_matches_gpsd(value: str, hemi: str, gpsd_printed: str) -> None:
    pos, neg, lim = (b"N", b"S", 90.0) if hemi in "NS" else (b"E", b"W", 180.0)
    got = nmea_latlon(value.encode(), hemi.encode(), pos, neg, lim)
    assert got == gpsd_latlon(value, hemi)  # same arithmetic, bit for bit
    assert abs(got - float(gpsd_printed)) < 1e-9


@pytest.mark.parametrize(
    ("value", "hemi"),
    [
        ("-0214.41467156", "W"),  # Unicore UM981 GLL: sign and hemisphere
        ("0214.4", ""),
        ("0214.4", "X"),
        ("4875.0", "N"),  # 75 minutes
        ("9100.0", "N"),
        ("nan", "N"),
        ("inf", "N"),
        ("", "N"),
        ("12a4.5", "N"),
        ("37.352387", "N"),  # decimal degrees, or 0°37'? Not guessed.
    ],
)
def test_latlon_rejects_bad_values(value: str, hemi: str) -> None:
    with pytest.raises(ValueError):
        nmea_latlon(value.encode(), hemi.encode(), b"N", b"S", 90.0)


def test_signed_longitude_with_hemisphere_rejects_the_sentence() -> None:
    line = ck("GNGLL,5327.03598945,N,-0214.41467156,W,130058.00,A,A")
    assert key_of(line) == "rejected:field"


# --------------------------------------------------------------------------- per sentence


def test_gga_fields() -> None:
    (fix,) = fixes(run([ck(GGA)]))
    assert (fix.lat, fix.lon) == pytest.approx((48.1173, 11.516666666))
    assert fix.alt == pytest.approx(545.4 + 46.9)  # ellipsoidal: MSL + geoid separation
    assert (fix.quality, fix.satellites, fix.hdop) == (1, 8, 0.9)
    assert fix.utc == pytest.approx(12 * 3600 + 35 * 60 + 19)
    assert fix.date is None  # no RMC/ZDA seen yet


def test_gga_without_geoid_separation_gives_msl_altitude() -> None:
    (fix,) = fixes(run([ck("GPGGA,123519,4807.038,N,01131.000,E,2,08,0.9,545.4,M,,M,,")]))
    assert fix.alt == pytest.approx(545.4)
    assert fix.quality == 2


def test_rmc_fields() -> None:
    out = run([ck(RMC)])
    (fix,) = fixes(out)
    assert fix.speed_mps == pytest.approx(22.4 * 1852 / 3600)
    assert fix.course_deg == pytest.approx(84.4)
    assert fix.date == (1994, 3, 23)
    assert fix.quality == 1  # mode A
    (ep,) = epochs(out)
    assert (ep.status, ep.mode) == ("A", "A")


def test_rmc_mode_maps_to_quality() -> None:
    line = ck("GNRMC,092542.00,A,4846.40086,N,00854.72491,E,0.01,,200420,,,R")
    assert fixes(run([line]))[0].quality == 4


def test_vtg_speed_in_kmh_and_course() -> None:
    out = run([ck(GGA), ck("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K,A")])
    (ep,) = epochs(out)
    assert ep.speed_mps == pytest.approx(10.2 / 3.6)
    assert ep.course_deg == pytest.approx(54.7)


def test_vtg_old_and_truncated_forms() -> None:
    (ep,) = epochs(run([ck(GGA), ck("GPVTG,054.7,034.4,005.5,010.2")]))
    assert ep.speed_mps == pytest.approx(10.2 / 3.6)
    (ep,) = epochs(run([ck(GGA), ck("GPVTG,,T,,M,0.50,N")]))
    assert ep.speed_mps == pytest.approx(0.5 * KNOTS_TO_MPS)
    assert ep.course_deg is None


def test_gll_and_gns() -> None:
    (fix,) = fixes(run([ck("GPGLL,4916.45,N,12311.12,W,225444,A,A")]))
    assert (fix.lat, fix.lon) == pytest.approx((49.274166666, -123.185333333))
    gns = "GNGNS,213713.000,4111.59903,N,11156.54809,W,AANN,13,0.93,01482.5,-016.5,,"
    (fix,) = fixes(run([ck(gns)]))
    assert (fix.quality, fix.satellites, fix.hdop) == (1, 13, 0.93)
    assert fix.alt == pytest.approx(1482.5 - 16.5)
    (fix,) = fixes(run([ck(gns.replace("AANN", "ARNN"))]))
    assert fix.quality == 4  # the best constellation's mode


def test_gst_gsa_zda() -> None:
    out = run(
        [
            ck("GPZDA,123519.00,23,03,1994,00,00"),
            ck("GPGST,123519.00,0.006,0.023,0.020,273.6,0.023,0.020,0.031"),
            ck("GNGSA,A,3,02,,,07,,09,24,26,,,,,1.6,1.5,1.0,1"),
            ck("GNGSA,A,3,68,69,,,,,,,,,,,1.6,1.5,1.0,2"),
            ck(RMC.replace(",A,A", ",A,A")),
        ]
    )
    (ep,) = epochs(out)
    assert (ep.sigma_lat, ep.sigma_lon, ep.sigma_alt) == (0.023, 0.020, 0.031)
    assert ep.satellites == 7  # 5 + 2 PRNs over both GSAs (no GGA)
    assert ep.hdop == 1.5
    assert ep.date == (1994, 3, 23)
    assert ep.sentences == ("ZDA", "GST", "GSA", "GSA", "RMC")
    (fix,) = fixes(out)  # fields of earlier sentences of the epoch are in the fix
    assert fix.sigma_lat == 0.023
    assert fix.satellites == 7


# --------------------------------------------------------------------------- validity


@pytest.mark.parametrize(
    "body",
    [
        "GPGGA,123519,4807.038,N,01131.000,E,0,00,,,M,,M,,",  # quality 0
        "GPGGA,123519,4807.038,N,01131.000,E,6,04,9.9,545.4,M,46.9,M,,",  # dead reckoning
        "GPGGA,123519,,,,,1,08,0.9,,M,,M,,",  # empty position
        "GPGGA,123519,4807.038,N,01131.000,E,,2,60.0,160.0,M,,M,,",  # empty quality
        "GPRMC,123519,V,4807.038,N,01131.000,E,,,230394,,",
        "GPRMC,123519,A,4807.038,N,01131.000,E,,,230394,,,N",
        "GPRMC,123519,A,4807.038,N,01131.000,E,,,230394,,,E",  # estimated
        "GPGLL,4916.45,N,12311.12,W,225444,V,N",
        "GPGLL,4916.45,N,12311.12,W,225444,A,N",
        "GNGNS,213713.000,4111.59903,N,11156.54809,W,NNNN,00,,,,,",
    ],
)
def test_invalid_position_gives_no_fix(body: str) -> None:
    dec = NmeaDecoder()
    out = run([ck(body)], dec)
    assert fixes(out) == []
    assert dec.tally == {"ignored:no_fix": 1}
    (ep,) = epochs(out)  # the epoch still exists and says what the receiver said
    assert ep.lat is None


def test_void_rmc_date_is_not_trusted() -> None:
    out = run([ck("GPRMC,235949.00,V,0000.0000,N,00000.0000,E,,,161206,,,N"), ck(GGA)])
    assert fixes(out)[0].date is None


# --------------------------------------------------------------------------- epochs


def test_fix_is_emitted_at_the_first_position_and_only_once() -> None:
    dec = NmeaDecoder()
    first = dec.decode(0.0, ck(GGA))
    assert [type(m) for m in first] == [GpsFix]  # at once, not at the end of the epoch
    assert dec.decode(0.1, ck("GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1")) == []
    assert dec.decode(0.2, ck(RMC)) == []  # same epoch: no second fix
    nxt = dec.decode(1.0, ck(GGA.replace("123519.00", "123520.00")))
    assert [type(m) for m in nxt] == [GpsEpoch, GpsFix]
    ep = nxt[0]
    assert isinstance(ep, GpsEpoch)
    assert ep.sentences == ("GGA", "GSA", "RMC")
    assert ep.date == (1994, 3, 23)
    assert ep.speed_mps == pytest.approx(22.4 * KNOTS_TO_MPS)
    assert (ep.quality, ep.satellites, ep.hdop) == (1, 8, 0.9)  # GGA's, not GSA's
    assert ep.t == 0.0
    nxt_fix = nxt[1]
    assert isinstance(nxt_fix, GpsFix)
    assert nxt_fix.date == (1994, 3, 23)  # carried from the previous epoch
    assert nxt_fix.t == 1.0
    assert dec.tally == {"used": 4}
    (last,) = dec.flush(2.0)
    assert isinstance(last, GpsEpoch)
    assert dec.flush(2.0) == []


def _at(body: str, tod: str) -> bytes:
    return ck(body.replace("123519.00", tod))


def test_an_epoch_holding_the_last_cycles_sentences_closes_at_once() -> None:
    """Once an epoch closed by the next one's time has shown the receiver's cycle (here
    GGA + RMC), the next epoch is closed by its last sentence, not a period later by the
    next epoch's first: its course reaches the estimator a receiver period sooner."""
    dec = NmeaDecoder()
    assert [type(m) for m in dec.decode(0.0, _at(GGA, "123519.00"))] == [GpsFix]
    assert dec.decode(0.1, _at(RMC, "123519.00")) == []  # no cycle known yet
    assert [type(m) for m in dec.decode(1.0, _at(GGA, "123520.00"))] == [GpsEpoch, GpsFix]
    (ep,) = dec.decode(1.1, _at(RMC, "123520.00"))  # the cycle is complete: closed now
    assert isinstance(ep, GpsEpoch) and ep.utc == 45320.0 and ep.t == 1.0
    assert ep.sentences == ("GGA", "RMC") and ep.course_deg == 84.4
    assert [type(m) for m in dec.decode(2.0, _at(GGA, "123521.00"))] == [GpsFix]
    (last,) = dec.flush(3.0)  # the open epoch of 12:35:21, GGA only so far
    assert isinstance(last, GpsEpoch) and last.sentences == ("GGA",)
    assert dec.tally == {"used": 5}


def test_a_sentence_for_an_epoch_closed_early_is_kept_without_a_second_fix() -> None:
    """A receiver whose cycle grew (a GST every few epochs): the GST of an epoch already
    closed by its GGA + RMC gets an epoch of its own with that time, no second GpsFix,
    and early closing waits until an epoch closed by the next one's time shows the
    cycle again."""
    gst = "GPGST,123519.00,1.2,0.9,0.8,45.0,0.9,0.8,1.6"

    def cycle(tod: str, *bodies: str) -> list[bytes]:
        return [_at(b, tod) for b in bodies]

    lines = [
        *cycle("123519.00", GGA, RMC),
        *cycle("123520.00", GGA, RMC, gst),
        *cycle("123521.00", GGA, RMC, gst),
        *cycle("123522.00", GGA, RMC, gst),
    ]
    out = run(lines, flush=True)
    assert len(fixes(out)) == 4  # one an epoch, the late GST adds none
    eps = epochs(out)
    assert [e.utc for e in eps] == [45319.0, 45320.0, 45320.0, 45321.0, 45322.0]
    assert eps[2].sentences == ("GST",) and eps[2].sigma_lat == 0.9
    # 12:35:21 waited for the next epoch's time (cycle unknown again) and taught the
    # cycle GGA + RMC + GST; 12:35:22 closed at its GST (before the flush).
    assert eps[3].sentences == ("GGA", "RMC", "GST")
    assert eps[4].sentences == ("GGA", "RMC", "GST")
    dec = NmeaDecoder()
    both = [*cycle("123519.00", GGA, RMC, gst), *cycle("123520.00", GGA, RMC, gst)]
    msgs = [dec.decode(float(i), line) for i, line in enumerate(both)]
    assert [type(m) for m in msgs[-1]] == [GpsEpoch]  # closed by its own GST


def test_last_position_of_an_epoch_wins_in_the_epoch() -> None:
    # ac12: GGA with 5 decimals, then RMC of the same time with 4 (gpsd reports the RMC).
    out = run(
        [
            ck("GPGGA,193221.00,2037.72792,N,08704.08478,W,1,04,1.7,-30.40,M,-13.9,M,,"),
            ck("GPRMC,193221.00,A,2037.7279,N,08704.0848,W,00.1,201.8,231207,01,W,A"),
        ]
    )
    assert fixes(out)[0].lat == gpsd_latlon("2037.72792", "N")
    assert epochs(out)[0].lat == gpsd_latlon("2037.7279", "N")


def test_sentence_without_time_joins_the_current_epoch() -> None:
    out = run([ck("GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1"), ck(GGA)])
    (ep,) = epochs(out)
    assert ep.sentences == ("GSA", "GGA")
    assert ep.utc == pytest.approx(45319.0)


def test_two_digit_years_like_gpsd() -> None:
    def year(yy: str) -> int:
        (fix,) = fixes(run([ck(RMC.replace("230394", "2303" + yy))]))
        assert fix.date is not None
        return fix.date[0]

    assert [year(y) for y in ("94", "79", "80", "00", "23", "99")] == [
        1994,
        2079,
        1980,
        2000,
        2023,
        1999,
    ]


def test_zda_date_is_used_for_the_epoch_and_carried() -> None:
    dec = NmeaDecoder()
    out = run(
        [
            ck("GPZDA,123519.00,01,01,2104,00,00"),
            ck(GGA),
            ck(GGA.replace("123519.00", "123520.00")),
        ],
        dec,
    )
    assert [f.date for f in fixes(out)] == [(2104, 1, 1), (2104, 1, 1)]


def test_date_carries_over_midnight() -> None:
    out = run(
        [
            ck("GPRMC,235959.00,A,4807.038,N,01131.000,E,0.0,0.0,311299,,,A"),
            ck("GPGGA,000000.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),
            ck("GPGGA,000001.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),
        ]
    )
    assert [f.date for f in fixes(out)] == [(1999, 12, 31), (2000, 1, 1), (2000, 1, 1)]


def test_time_going_back_a_little_does_not_change_the_date() -> None:
    out = run(
        [
            ck("GPRMC,194124,A,4426.1200,N,07140.5159,W,5.2,79.0,160906,15.8,W"),
            ck("GPGGA,194111,4426.1203,N,07140.5121,W,2,10,0.9,268.4,M,,,,"),
        ]
    )
    assert [f.date for f in fixes(out)] == [(2006, 9, 16), (2006, 9, 16)]


@pytest.mark.parametrize(
    "body",
    [
        "GPGGA,256000,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",
        "GPGGA,12:35:19,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",
        "GPGGA,123519,4807.038,N,01131.000,E,1,x8,0.9,545.4,M,46.9,M,,",
        "GPGGA,123519,4807.038,N,01131.000,E,1,08,-0.9,545.4,M,46.9,M,,",
        "GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,nan,M,46.9,M,,",
        "GPRMC,123519,A,4807.038,N,01131.000,E,0,0,2208-1,,,A",  # Telit HE910
        "GPRMC,123519,A,4807.038,N,01131.000,E,0,0,320394,,,A",
        "GPRMC,123519,X,4807.038,N,01131.000,E,0,0,230394,,,A",
        "GPZDA,123519.00,30,02,2020,00,00",
        "GNGNS,213713.000,4111.59903,N,11156.54809,W,AXNN,13,0.93,01482.5,-016.5,,",
        "GPGSA,A,7,04,05,,09,12,,,24,,,,,2.5,1.3,2.1",
    ],
)
def test_bad_fields_are_rejected(body: str) -> None:
    assert key_of(ck(body)) == "rejected:field"


@pytest.mark.parametrize("body", ["GPGGA,123519,4807.038", "GPGSA,A,1,,,,", "GPRMC,1,A"])
def test_short_sentences_are_syntax_errors(body: str) -> None:
    assert key_of(ck(body)) == "rejected:syntax"


def test_rejected_sentence_does_not_touch_the_epoch() -> None:
    dec = NmeaDecoder()
    run([ck(GGA)], dec, flush=False)
    bad = ck("GPRMC,123520.00,A,4807.038,N,01131.000,E,0,0,320394,,,A")  # bad date
    assert dec.decode(1.0, bad) == []  # does not close the epoch of 12:35:19
    (ep,) = dec.flush(2.0)
    assert isinstance(ep, GpsEpoch)
    assert ep.sentences == ("GGA",)


# --------------------------------------------------------------------------- robustness


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=120), max_size=30))
def test_arbitrary_lines_never_raise_and_count_once(lines: list[bytes]) -> None:
    for require in (True, False):
        dec = NmeaDecoder(require_checksum=require)
        run(lines, dec)
        assert dec.tally.frames == len(lines)


FIELD = st.one_of(
    st.sampled_from(["", "A", "V", "N", "S", "E", "W", "T", "M", "K", "0", "1", "-1"]),
    st.from_regex(r"[0-9]{1,6}(\.[0-9]{0,8})?", fullmatch=True),
    st.text(alphabet="0123456789.-+eE:naif ", max_size=12),
)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(["GGA", "RMC", "GLL", "GNS", "GST", "GSA", "VTG", "ZDA"]),
    st.lists(FIELD, max_size=22),
    st.booleans(),
)
def test_checksummed_sentences_with_random_fields_never_raise(
    typ: str, fields: list[str], require: bool
) -> None:
    dec = NmeaDecoder(require_checksum=require)
    line = ck(",".join(["GN" + typ, *fields]))
    out = run([line, line.replace(b"GN", b"GP", 1)], dec)
    assert dec.tally.frames == 2
    for m in out:
        if isinstance(m, GpsFix):
            assert -90.0 <= m.lat <= 90.0
            assert -180.0 <= m.lon <= 180.0


REAL = [
    GGA,
    RMC,
    "GNGNS,213713.000,4111.59903,N,11156.54809,W,AANN,13,0.93,01482.5,-016.5,,",
    "GPGLL,4916.45,N,12311.12,W,225444,A,A",
    "GPGST,172814.0,0.006,0.023,0.020,273.6,0.023,0.020,0.031",
    "GNGSA,A,3,02,,,07,,09,24,26,,,,,1.6,1.5,1.0,1",
    "GPVTG,054.7,T,034.4,M,005.5,N,010.2,K,A",
    "GPZDA,123519.00,23,03,1994,00,00",
]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(REAL), st.data())
def test_real_sentences_with_one_field_mutated_never_raise(body: str, data: st.DataObject) -> None:
    fields = body.split(",")
    i = data.draw(st.integers(min_value=1, max_value=len(fields) - 1))
    fields[i] = data.draw(FIELD)
    cut = data.draw(st.integers(min_value=2, max_value=len(fields)))
    dec = NmeaDecoder()
    out = run([ck(",".join(fields[:cut])), ck(body)], dec)
    assert dec.tally.frames == 2
    assert fixes(out) or body.startswith(("GPGST", "GNGSA", "GPVTG", "GPZDA"))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=2000))
def test_framer_and_decoder_on_arbitrary_bytes(data: bytes) -> None:
    framer = LineFramer(max_line=256)
    dec = NmeaDecoder()
    n = 0
    for line in framer.feed(data) + framer.flush():
        dec.decode(0.0, line)
        n += 1
    assert dec.tally.frames == n == framer.tally["used"]


def test_split_reads_give_the_same_messages() -> None:
    stream = b"\x00\x00junk\r\n" + b"\r\n".join(
        [
            ck(GGA),
            ck("GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1"),
            ck(RMC),
            ck(GGA.replace("123519.00", "123520.00")),
            b"$GPGGA,12352",
        ]
    )

    def decode(chunks: list[bytes]) -> list[Message]:
        framer, dec, out = LineFramer(), NmeaDecoder(), []
        for c in chunks:
            for line in framer.feed(c):
                out += dec.decode(0.0, line)
        for line in framer.flush():
            out += dec.decode(0.0, line)
        return out + dec.flush(0.0)

    whole = decode([stream])
    assert decode([stream[i : i + 1] for i in range(len(stream))]) == whole
    assert len(fixes(whole)) == 2
    assert len(epochs(whole)) == 2


# --------------------------------------------------------------------------- shared data


def test_pynmea2_sentences_decode_or_are_rejected_with_a_reason() -> None:
    with open(DATA / "pynmea2" / "test_sentences.tsv", newline="") as fh:
        rows = list(csv.DictReader(fh, delimiter="\t"))
    assert len(rows) == 137
    compared = 0
    for row in rows:
        text = row["sentence"]
        dec = NmeaDecoder()
        out = run([text.encode()], dec)
        assert dec.tally.frames == 1, row["source"]
        (key,) = dec.tally
        assert key == "used" or key.startswith(("ignored:", "rejected:")), key
        for fix in fixes(out):
            # pynmea2 must accept what we accept (we ignore junk after "*hh", it does not)
            ref = pynmea2.parse(text[: text.rfind("*") + 3], check=True)
            assert ref.latitude == pytest.approx(fix.lat, abs=1e-9), row["source"]
            assert ref.longitude == pytest.approx(fix.lon, abs=1e-9), row["source"]
            compared += 1
    assert compared >= 8


def test_navsat_driver_log_gives_120_rtk_fixes() -> None:
    framer, dec = LineFramer(), NmeaDecoder()
    out: list[Message] = []
    data = (DATA / "nmea_misc" / "nmea_navsat_driver" / "nmea.log").read_bytes()
    for line in framer.feed(data) + framer.flush():
        out += dec.decode(0.0, line)
    out += dec.flush(0.0)
    got = fixes(out)
    assert len(got) == 120
    assert all(48.7733 <= f.lat <= 48.7734 for f in got)
    assert {f.quality for f in got} == {4}
    assert dec.tally == {"used": 240}
    assert all(f.date == (2020, 4, 20) for f in got)


def test_unicore_signed_gll_is_rejected_but_gga_and_rmc_are_used() -> None:
    framer, dec = LineFramer(), NmeaDecoder()
    data = (DATA / "nmea_misc" / "pynmeagps" / "pygpsdata-um981.log").read_bytes()
    out: list[Message] = []
    for line in framer.feed(data) + framer.flush():
        out += dec.decode(0.0, line)
    out += dec.flush(0.0)
    assert dec.tally == {"used": 3, "rejected:field": 2}
    assert all(e.lon is not None and e.lon < -2.2 for e in epochs(out))


@pytest.mark.parametrize(
    "path", sorted((DATA / "nmea_misc").glob("*/*.log")) if DATA.is_dir() else []
)
def test_misc_captures_count_every_line(path: Path) -> None:
    framer, dec = LineFramer(), NmeaDecoder()
    lines = framer.feed(path.read_bytes()) + framer.flush()
    out: list[Message] = []
    for line in lines:
        out += dec.decode(0.0, line)
    out += dec.flush(0.0)
    assert dec.tally.frames == len(lines)
    assert len(fixes(out)) <= len(epochs(out))


def test_the_epochs_messages_carry_each_field_where_its_name_says() -> None:
    """The decoder builds GpsFix and GpsEpoch positionally: every field must land in
    its own name (distinct values, so a swap shows)."""
    import dataclasses

    from msd700d.protocol.nmea import _Epoch

    ep = _Epoch(10.0, 3600.5, 3600500, (2024, 3, 14))
    values = {
        "alt": 11.0, "gga_quality": 4, "gga_sats": 17, "hdop": 0.7, "speed": 1.25,
        "course": 33.0, "sigma_lat": 0.01, "sigma_lon": 0.02, "sigma_alt": 0.03,
        "geoid_sep": 5.5, "status": "A", "mode": "R", "lat": 47.1, "lon": 8.2,
    }  # fmt: skip
    for k, v in values.items():
        setattr(ep, k, v)
    ep.sentences.extend(["GGA", "RMC"])
    fix = ep.fix(12.0, 47.5, 8.5, "GN", "GGA")
    want_fix = {
        "t": 12.0, "lat": 47.5, "lon": 8.5, "alt": 11.0, "quality": 4, "satellites": 17,
        "hdop": 0.7, "utc": 3600.5, "date": (2024, 3, 14), "speed_mps": 1.25,
        "course_deg": 33.0, "sigma_lat": 0.01, "sigma_lon": 0.02, "sigma_alt": 0.03,
        "talker": "GN", "sentence": "GGA", "geoid_sep": 5.5,
    }  # fmt: skip
    assert dataclasses.asdict(fix) == want_fix
    want_epoch = {
        "t": 10.0, "utc": 3600.5, "date": (2024, 3, 14), "lat": 47.1, "lon": 8.2,
        "alt": 11.0, "quality": 4, "satellites": 17, "hdop": 0.7, "speed_mps": 1.25,
        "course_deg": 33.0, "sigma_lat": 0.01, "sigma_lon": 0.02, "sigma_alt": 0.03,
        "status": "A", "mode": "R", "sentences": ("GGA", "RMC"),
    }  # fmt: skip
    assert dataclasses.asdict(ep.epoch()) == want_epoch

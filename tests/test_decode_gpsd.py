"""``msd700d decode`` against gpsd's expected output for its regression captures.

Every fix gpsd reports for a capture (gpsd_oracle.py's last TPV per time) must come out
of ``run_decode --csv`` with the same lat/lon to 1e-7°. What is compared, and why:

- Only gpsd reports that follow a standard NMEA sentence present in the log count. In
  ``mixed/`` captures gpsd also decodes the binary protocols (UBX, CASIC, Ashtech) and
  echoes NMEA it generates itself; in ericsson-gru04-02 it takes a position from the
  proprietary ``$PERC,GPavp`` sentence. We decode neither, by design.
- Epochs of ours that gpsd does not report are classified; each class has a reason:
  ``final`` (gpsd does not report a log's last cycle), ``segment-end`` (the last
  cycle before the log's time jumps: spliced captures), ``undated`` (gpsd reported the
  fix without time because the date came later in the epoch), ``startup`` (the first
  cycles, before gpsd's end-of-cycle detector has locked in), ``binary`` (gpsd's
  reports for that time came from binary packets), and per-file counts below for
  receivers whose cycles gpsd reports once where they carry two fixes.
- bundg_zeus_9 (a chartplotter re-emitting NMEA) stamps sentences of one cycle with two
  different seconds; gpsd reports at its learned end of cycle and so shows another
  sentence of the same epoch than the last one we merge. Those epochs must equal the
  position of a sentence of the same UTC time in the log.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import os
import re
import threading
from collections import defaultdict
from pathlib import Path
from types import ModuleType

import pytest

from msd700d.commands.decode import run_decode
from msd700d.messages import GpsFix
from msd700d.protocol.nmea import NmeaDecoder

DATA = Path(__file__).resolve().parent / "data"
GPSD = DATA / "gpsd"

TOL = 1e-7
# gpsd "corrected" the pre-2017 dates of these logs by 1024 weeks.
WKRO = {"neo-m8n.log", "rst39.log", "tcp-torture.log"}
STARTUP_EPOCHS = 5
# Dated fixes of ours gpsd never reports, beyond the automatic classes: (count, reason).
CYCLE_SUPPRESSED = {
    "garmin48.log": (
        3,
        "two fixes per output cycle (RMC+GGA at even seconds, GLL at odd seconds); gpsd"
        " reports once per cycle, at its learned end of cycle (GLL)",
    ),
    "bundg_zeus_9.log": (
        1,
        "GLL is stamped with the next second, so this epoch's cycle end carries another"
        " time and gpsd reports it under that time",
    ),
}
# Epochs where gpsd shows an earlier sentence of the same UTC time than our last one.
SAME_EPOCH_ALTERNATIVE = {"bundg_zeus_9.log": 38}
# Captures where gpsd also takes positions from what we do not decode: binary protocols
# (mixed/) and the proprietary $PERC,GPavp (Ericsson GRU 04).
NON_NMEA_SOURCES = {
    "ericsson-gru04-02-70sec.log",
    *(f"mixed/{p.name}" for p in (GPSD / "mixed").glob("*.log")),
}


def _load_oracle() -> ModuleType:
    spec = importlib.util.spec_from_file_location("gpsd_oracle", GPSD / "gpsd_oracle.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _captures() -> list[Path]:
    if not GPSD.is_dir():
        return []
    return sorted([*GPSD.glob("*.log"), *GPSD.glob("mixed/*.log")])


def _decode_csv(path: Path) -> list[dict[str, str]]:
    out, err = io.StringIO(), io.StringIO()
    assert run_decode(str(path), csv=True, out=out, err=err) == 0
    return list(csv.DictReader(io.StringIO(out.getvalue())))


def _log_lines(path: Path) -> set[str]:
    """The log's lines as gpsd echoes them (82 chars, one "$" of a "$$" prefix)."""
    lines = set()
    for raw in re.split(rb"[\r\n\x00]+", path.read_bytes()):
        line = raw.strip().decode("latin-1")
        lines.add(line[:82])
        if line.startswith("$$"):
            lines.add(line[1:83])
    return lines


def _positions_by_utc(path: Path) -> dict[int, set[tuple[float, float]]]:
    """Every position sentence of the log decoded on its own, by UTC time (ms)."""
    found: dict[int, set[tuple[float, float]]] = defaultdict(set)
    for line in re.split(rb"[\r\n\x00]+", path.read_bytes()):
        for m in NmeaDecoder().decode(0.0, line):
            if isinstance(m, GpsFix) and m.utc is not None:
                found[round(m.utc * 1000)].add((m.lat, m.lon))
    return found


class Result:
    def __init__(self) -> None:
        self.want = 0
        self.matched = 0
        self.missing: list[str] = []
        self.mismatched: list[str] = []
        self.alternative = 0
        self.non_nmea = 0
        self.extra: dict[str, int] = defaultdict(int)
        self.unexplained: list[str] = []


_RESULTS: dict[Path, Result] = {}


def compare(path: Path, orc: ModuleType) -> Result:
    """Our decode of ``path`` against gpsd's fixes (cached: two tests use it)."""
    if path not in _RESULTS:
        _RESULTS[path] = _compare(path, orc)
    return _RESULTS[path]


def _compare(path: Path, orc: ModuleType) -> Result:
    res = Result()
    name = str(path.relative_to(GPSD))
    undo = path.name in WKRO
    chk = str(path) + ".chk"
    parse = orc._parse_time
    want = {round(parse(r["time"]), 3): r for r in orc.per_epoch(orc.tpvs(chk, True, undo))}
    untimed = {
        (round(float(r["lat"]), 7), round(float(r["lon"]), 7))
        for r in orc.tpvs(chk, fix_only=True)
        if not r["time"]
    }
    ours = _log_lines(path)
    rows = [r for r in _decode_csv(path) if r["time"] and r["lat"]]
    got: dict[float, dict[str, str]] = {}
    order: list[float] = []
    for r in rows:
        t = round(parse(r["time"]), 3)
        got[t] = r  # like the oracle: a time seen twice keeps its last row
        order.append(t)
    res.want = len(want)
    by_utc: dict[int, set[tuple[float, float]]] | None = None
    for t, w in want.items():
        g = got.get(t)
        wl, wo = float(w["lat"]), float(w["lon"])
        if g is not None and abs(float(g["lat"]) - wl) <= TOL and abs(float(g["lon"]) - wo) <= TOL:
            res.matched += 1
            continue
        if by_utc is None:
            by_utc = _positions_by_utc(path)
        alts = by_utc.get(round((t % 86400) * 1000), set())
        from_nmea = any(abs(a - wl) <= TOL and abs(o - wo) <= TOL for a, o in alts)
        src = w["after_sentence"]
        foreign = src not in ours or src.startswith("$P")
        if foreign and not from_nmea and name in NON_NMEA_SOURCES:
            res.non_nmea += 1
        elif g is not None and from_nmea and name in SAME_EPOCH_ALTERNATIVE:
            res.alternative += 1
        elif g is None:
            res.missing.append(w["time"])
        else:
            res.mismatched.append(f"{w['time']} gpsd {wl},{wo} ours {g['lat']},{g['lon']}")
    for i, t in enumerate(order):
        if t in want:
            continue
        r = got[t]
        nxt = order[i + 1] if i + 1 < len(order) else None
        if nxt is None:
            res.extra["final"] += 1
        elif not 0 < nxt - t <= 10:
            res.extra["segment-end"] += 1
        elif (round(float(r["lat"]), 7), round(float(r["lon"]), 7)) in untimed:
            res.extra["undated"] += 1
        elif i < STARTUP_EPOCHS:
            res.extra["startup"] += 1
        else:
            res.unexplained.append(r["time"])
    return res


@pytest.fixture(scope="module")
def oracle() -> ModuleType:
    return _load_oracle()


@pytest.mark.parametrize(
    "path",
    [p for p in _captures() if Path(str(p) + ".chk").is_file()],
    ids=lambda p: str(p.relative_to(GPSD)),
)
def test_every_gpsd_fix_comes_out_the_same(path: Path, oracle: ModuleType) -> None:
    name = str(path.relative_to(GPSD))
    res = compare(path, oracle)
    assert res.missing == [], f"{len(res.missing)} gpsd fixes missing"
    assert res.mismatched == []
    assert res.alternative == SAME_EPOCH_ALTERNATIVE.get(name, 0)
    expected_unexplained = CYCLE_SUPPRESSED.get(name, (0, ""))[0]
    assert len(res.unexplained) == expected_unexplained, res.unexplained
    assert res.matched + res.alternative + res.non_nmea == res.want


def test_the_comparison_covers_real_fixes(oracle: ModuleType) -> None:
    """Guard against a comparison that passes because it compares nothing."""
    results = [compare(p, oracle) for p in _captures() if Path(str(p) + ".chk").is_file()]
    nmea = sum(r.want - r.non_nmea for r in results)
    matched = sum(r.matched for r in results)
    assert len(results) == 106
    assert nmea > 1800
    assert matched == nmea - sum(SAME_EPOCH_ALTERNATIVE.values())
    assert sum(r.non_nmea for r in results) < 400


def test_capture_without_expected_output_still_decodes() -> None:
    path = GPSD / "mixed" / "ublox-zed-f9p_hpg1.11.log"
    rows = _decode_csv(path)
    dated = [r for r in rows if r["time"] and r["lat"]]
    assert len(dated) >= 150  # 160 GGA epochs among the first 300 kB of UBX
    assert all(-45.9 < float(r["lat"]) < -45.8 for r in dated)


def test_csv_is_accepted_by_the_oracle_compare(
    oracle: ModuleType, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mine = tmp_path / "mine.csv"
    with open(mine, "w") as out:
        assert run_decode(str(GPSD / "ac12.log"), csv=True, out=out, err=io.StringIO()) == 0
    assert oracle.main([str(GPSD / "ac12.log.chk"), "--compare", str(mine)]) == 0
    assert "matched: 7  missing: 0  extra: 0  mismatched: 0" in capsys.readouterr().out


# --------------------------------------------------------------------------- run_decode


def ck(body: str) -> str:
    x = 0
    for c in body.encode():
        x ^= c
    return f"${body}*{x:02X}"


GGA1 = ck("GPGGA,123519.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")
RMC1 = ck("GPRMC,123519.00,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W,A")
GGA2 = ck("GPGGA,123520.00,4807.040,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")


def decode_text(tmp_path: Path, content: bytes, csv_out: bool) -> tuple[int, str, str]:
    path = tmp_path / "capture.log"
    path.write_bytes(content)
    out, err = io.StringIO(), io.StringIO()
    rc = run_decode(str(path), csv=csv_out, out=out, err=err)
    return rc, out.getvalue(), err.getvalue()


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    out, err = io.StringIO(), io.StringIO()
    missing = tmp_path / "nope.log"
    assert run_decode(str(missing), csv=True, out=out, err=err) == 2
    assert str(missing) in err.getvalue()
    assert "cannot read" in err.getvalue()
    assert out.getvalue() == ""


def test_directory_is_a_clear_error(tmp_path: Path) -> None:
    err = io.StringIO()
    assert run_decode(str(tmp_path), csv=False, out=io.StringIO(), err=err) == 2
    assert "cannot read" in err.getvalue()


def test_plain_capture_csv_and_summary(tmp_path: Path) -> None:
    content = (
        f"# a comment\n\x00\x00{GGA1}\r\n{RMC1}\r\n$GPGSV,1,1,00*79\r\n{GGA1[:-1]}0\r\n{GGA2}"
    ).encode()
    rc, out, err = decode_text(tmp_path, content, csv_out=True)
    assert rc == 0
    rows = list(csv.DictReader(io.StringIO(out)))
    assert [r["time"] for r in rows] == ["1994-03-23T12:35:19.000Z", "1994-03-23T12:35:20.000Z"]
    assert rows[0]["tod"] == "12:35:19.000"
    assert rows[0]["lat"] == "48.117300000"
    assert rows[0]["lon"] == "11.516666667"
    assert rows[0]["alt"] == "592.300"
    assert (rows[0]["quality"], rows[0]["satellites"], rows[0]["hdop"]) == ("1", "8", "0.90")
    assert rows[0]["speed"] == f"{22.4 * 1852 / 3600:.3f}"
    assert rows[0]["course"] == "84.40"
    assert rows[1]["speed"] == ""  # GGA-only epoch: unknown, not zero
    assert "5 GPS lines, 1 comment lines" in err
    assert "sentences used: 3" in err
    assert "ignored: 1 (GSV 1)" in err
    assert "rejected: 1 (checksum 1)" in err
    assert "epochs: 2, with position: 2, with position and date: 2" in err


def test_table_output_is_aligned_and_shows_time_of_day_without_date(tmp_path: Path) -> None:
    rc, out, _ = decode_text(tmp_path, f"{GGA1}\n{GGA2}\n".encode(), csv_out=False)
    assert rc == 0
    header, first, second = out.splitlines()
    assert header.split() == ["utc", "lat", "lon", "alt", "q", "sats", "hdop", "speed", "course"]
    assert first.split()[:3] == ["12:35:19.000", "48.117300000", "11.516666667"]
    assert first.split()[-2:] == ["-", "-"]
    assert len(first) == len(second)
    assert first.index("48.117300000") == second.index("48.117333333")


def test_raw_log_uses_only_gps_lines_and_unescapes(tmp_path: Path) -> None:
    txt = ck("GPTXT,01,01,02,back\\slash")
    content = (
        "# msd700d-log 1\n"
        "# started 2026-01-01\n"
        f"100.000001 gps \\x00\\x00{GGA1}\n"
        "100.010000 odo $ODOM,1,0.5,0.5*00\n"
        '100.020000 ctl {"cmd": "calibrate", "step": "a"}\n'
        f"100.030000 gps {txt.replace(chr(92), chr(92) * 2)}\n"
        "100.040000 gps bad\\qescape\n"
        "nonsense\n"
        f"101.000000 gps {GGA2}\n"
        f"101.500000 gps {RMC1}"  # torn last line: ignored by the reader
    ).encode()
    rc, out, err = decode_text(tmp_path, content, csv_out=True)
    assert rc == 0
    rows = list(csv.DictReader(io.StringIO(out)))
    assert [r["tod"] for r in rows] == ["12:35:19.000", "12:35:20.000"]
    assert rows[0]["time"] == ""  # the RMC with the date was the torn line
    assert "3 GPS lines, 2 comment lines" in err
    assert "skipped malformed log lines (escape): 1" in err
    assert "skipped malformed log lines (fields): 1" in err
    assert "ignored torn last line: 1" in err
    assert "skipped stream:ctl: 1" in err
    assert "skipped stream:odo: 1" in err
    assert "ignored: 1 (TXT 1)" in err  # the unescaped backslash kept its checksum


def test_raw_log_of_another_version_is_refused(tmp_path: Path) -> None:
    rc, _, err = decode_text(tmp_path, b"# msd700d-log 2\n1.0 gps $GPGGA*00\n", csv_out=True)
    assert rc == 2
    assert "version" in err


def test_input_may_be_a_pipe(tmp_path: Path) -> None:
    fifo = tmp_path / "gps.fifo"
    os.mkfifo(fifo)
    data = f"{GGA1}\r\n{GGA2}\r\n".encode()

    def writer() -> None:
        with open(fifo, "wb") as fh:
            fh.write(data)

    th = threading.Thread(target=writer)
    th.start()
    out, err = io.StringIO(), io.StringIO()
    assert run_decode(str(fifo), csv=True, out=out, err=err) == 0
    th.join(timeout=10)
    assert len(out.getvalue().splitlines()) == 3

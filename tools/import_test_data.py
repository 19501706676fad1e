#!/usr/bin/env python3
"""Copy the third-party test data the tests need into tests/data/, trimmed, with the
upstream licences beside it (a fresh clone has no shared folder to read from).

    python tools/import_test_data.py SHARED_DATA_DIR

gpsd's ``.chk`` files are trimmed to what the comparison reads: each TPV report (its
fields that gpsd_oracle.py lists) and the echoed sentence just before it; the SKY/GST/...
reports and the other echoed sentences are dropped. The captures themselves are copied
whole, but for one without gpsd output whose head is enough (HEADS). Run it again after
updating the upstream data; the result is committed.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

DEST = Path(__file__).resolve().parents[1] / "tests" / "data"
TPV_FIELDS = ("class", "time", "lat", "lon", "mode", "status", "altHAE", "altMSL", "speed",
              "track", "climb", "eph", "epv")  # fmt: skip
COPY_WHOLE = (
    "gpsd/COPYING",
    "gpsd/gpsd_oracle.py",
    "pynmea2/LICENSE",
    "pynmea2/ORIGIN.md",
    "pynmea2/test_sentences.tsv",
    "nmea_misc/ORIGIN.md",
    "nmea_misc/nmea_navsat_driver/LICENSE.txt",
    "nmea_misc/nmea_navsat_driver/nmea.log",
    "nmea_misc/pynmeagps/LICENSE",
    "nmea_misc/pynmeagps/pygpsdata-um981.log",
)


# Captures with no gpsd output to compare with, kept for the decoder alone: their first
# bytes (cut at a line end) are enough for what the tests check.
HEADS = {"gpsd/mixed/ublox-zed-f9p_hpg1.11.log": 300_000}


def trim_chk(src: Path) -> bytes:
    out: list[bytes] = []
    last: bytes | None = None
    for raw in src.read_bytes().splitlines():
        if not raw:
            continue
        if raw.startswith(b"{"):
            try:
                obj = json.loads(raw)
            except ValueError:
                continue
            if obj.get("class") != "TPV":
                continue
            if last is not None:
                out.append(last)
                last = None
            keep = {k: obj[k] for k in TPV_FIELDS if k in obj}
            out.append(json.dumps(keep, separators=(",", ":")).encode())
        else:
            last = raw
    return b"\n".join(out) + b"\n"


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        sys.stderr.write(__doc__ or "")
        return 2
    src = Path(argv[0])
    for rel in COPY_WHOLE:
        (DEST / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src / rel, DEST / rel)
    gpsd = src / "gpsd"
    for log in sorted([*gpsd.glob("*.log"), *gpsd.glob("mixed/*.log")]):
        chk = log.with_name(log.name + ".chk")
        if not chk.exists():  # nothing to compare with
            continue
        rel = log.relative_to(src)
        (DEST / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(log, DEST / rel)
        (DEST / rel).with_name(log.name + ".chk").write_bytes(trim_chk(chk))
    for rel, size in HEADS.items():
        head = (src / rel).read_bytes()[:size]
        (DEST / rel).write_bytes(head[: head.rfind(b"\n") + 1])
    print(f"test data written to {DEST}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

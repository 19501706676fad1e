"""A fake serial device at a symlinked path (see msd700d.transport.pty.FakePty).

The class lives in the package so tests, tools and the simulator import it the same
way; this module re-exports it for scripts in tools/. Run directly, it publishes a pty at
PATH and copies stdin to it, e.g. ``tools/fakepty.py /tmp/gps0 < capture.nmea``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from msd700d.transport.pty import FakePty

__all__ = ["FakePty"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("path", help="symlink to create for the pty's slave side")
    ap.add_argument("--rate", type=float, default=0.0, help="lines per second (0: as fast)")
    args = ap.parse_args(argv)
    with FakePty(args.path) as fake:
        print(f"{args.path} -> {fake.slave_path}", file=sys.stderr)
        for line in sys.stdin.buffer:
            fake.write(line)
            if args.rate > 0:
                time.sleep(1.0 / args.rate)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""Play a raw log onto fake serial ports: hardware-in-the-loop without the hardware.

    python tools/playlog.py LOG --gps /tmp/gps0 --odo /tmp/odo0 [--speed 2] [--control SOCK]

Publishes a pseudo-terminal at each path given (a symlink, as udev would make) and writes
the log's ``gps`` and ``odo`` frames to them at their recorded times (÷ ``--speed``), as
the receiver and the motor controller sent them: NMEA / ``$ODOM`` lines with CR LF, a
rosserial controller's binary frames as they are (``--rosserial``, or a ``--config``
whose ``odometry.protocol`` is ``rosserial``). ``ctl`` frames (the operator's calibration
commands) go to the daemon's control socket with ``--control``, and are skipped without;
with it, playing starts once that daemon reports both its ports open.
The ports behave like lines with flow control: a reader that falls behind delays the
play rather than losing bytes (after 5 s stuck, a frame's rest is dropped and counted).
Point a daemon's ``gps.device`` / ``odometry.device`` at the paths — or any other program
that reads serial ports. Playing faster than real time into msd700d, start the daemon with
``MSD700D_CLOCK_SPEED`` set to the same ``--speed`` (transport/clock.py): its stamps then
advance at the log's rate, and its time-valued settings (``gps.delay_s``) keep their
meaning. When the log is played the ports stay open, quiet, until
SIGINT/SIGTERM (``--exit`` to close them at the end instead); a summary goes to stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from msd700d import config
from msd700d.recording.rawlog import LogStats, read_log
from msd700d.sim.hil import ControlClient, play
from msd700d.transport.pty import FakePty


class _Ports:
    """The fake devices by stream; frames of a stream without one are counted, not sent."""

    def __init__(self, paths: dict[str, str | None]) -> None:
        self.ptys = {s: FakePty(p) for s, p in paths.items() if p}
        self.skipped: Counter[str] = Counter()
        self._sink = _Sink()

    def device(self, stream: str) -> FakePty:
        pty = self.ptys.get(stream)
        if pty is None:
            self.skipped[stream] += 1
            return self._sink  # type: ignore[return-value]
        return pty

    def close(self) -> None:
        for pty in self.ptys.values():
            pty.close()


class _Sink:
    def write(self, data: bytes) -> int:
        return 0


async def _run(args: argparse.Namespace) -> int:
    rosserial = args.rosserial
    if args.config:
        rosserial = rosserial or config.load(args.config).odometry.protocol == "rosserial"
    stats = LogStats()
    frames = list(read_log(args.log, stats))
    ports = _Ports({"gps": args.gps, "odo": args.odo})
    for stream, pty in ports.ptys.items():
        print(f"{stream}: {pty.link} -> {pty.slave_path}", file=sys.stderr)
    control = await ControlClient.connect(args.control) if args.control else None
    if control is not None:
        # Bytes written before the daemon opens a port are flushed by the open, as on real
        # hardware: start once it reports both ports open.
        await control.wait_ports_open(timeout=args.open_timeout)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    replies: list[bool] = []
    dropped: Counter[str] = Counter()
    ctl = [f for f in frames if f.stream == "ctl"]
    try:
        player = asyncio.create_task(
            play(
                frames if control else [f for f in frames if f.stream != "ctl"],
                ports,
                speed=args.speed,
                control=control,
                on_reply=lambda q, r: replies.append(bool(r.get("ok"))),
                raw=("odo",) if rosserial else (),
                lossless=True,
                dropped=dropped,
            )
        )
        stopper = asyncio.create_task(stop.wait())
        await asyncio.wait([player, stopper], return_when=asyncio.FIRST_COMPLETED)
        if player.done():
            played = Counter(f.stream for f in frames if control or f.stream != "ctl")
            for stream, n in ports.skipped.items():
                played[stream] -= n
            skipped = dict(ports.skipped)
            if ctl and not control:
                skipped["ctl"] = len(ctl)
            print(
                f"played {dict(played)} of {stats.frames} frames"
                f" (control commands accepted: {sum(replies)} of {len(replies)});"
                f" skipped (no port / no --control): {skipped};"
                f" bad log lines: {dict(stats.bad)};"
                f" bytes dropped (a reader stalled > 5 s): {dict(dropped)}",
                file=sys.stderr,
            )
            if not args.exit:
                await stopper
        else:
            player.cancel()
            print("stopped before the end of the log", file=sys.stderr)
        stopper.cancel()
    finally:
        # Closing a pty discards what its reader has not read yet: let it catch up first
        # (three empty checks in a row: the kernel moves written bytes to the reader's
        # queue a moment after the write).
        give_up, empty = loop.time() + 5.0, 0
        while empty < 3 and loop.time() < give_up:
            await asyncio.sleep(0.01)
            empty = 0 if any(p.pending() for p in ports.ptys.values()) else empty + 1
        if control is not None:
            await control.close()
        ports.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", help="an msd700d raw log")
    ap.add_argument("--gps", help="path of the fake GPS port (a symlink to a pty)")
    ap.add_argument("--odo", help="path of the fake motor-controller port")
    ap.add_argument("--speed", type=float, default=1.0, help="playback speed (2 = twice)")
    ap.add_argument("--control", help="the daemon's control socket, for the ctl frames")
    ap.add_argument("--config", help="the robot's config (its odometry.protocol)")
    ap.add_argument(
        "--open-timeout", type=float, default=30.0, help="with --control: wait this long (s)"
    )
    ap.add_argument("--rosserial", action="store_true", help="odo frames are rosserial")
    ap.add_argument("--exit", action="store_true", help="close the ports when played")
    args = ap.parse_args(argv)
    if not (args.gps or args.odo):
        ap.error("give --gps and/or --odo")
    if not args.speed > 0:
        ap.error(f"--speed must be positive, got {args.speed}")
    try:
        return asyncio.run(_run(args))
    except (OSError, TimeoutError, config.ConfigError) as e:
        print(f"playlog: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

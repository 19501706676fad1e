"""The cost of each stage of the frame → pose path, measured on the real components.

    read → frame → decode → filter → pose → encode → send → record

Each stage runs alone over the same frames, in order, timed in CPU seconds, with the
outputs of the stage before it prepared up front, so its time is that stage's alone:

- read: the log's lines from the file (replay) — the live daemon's reads are in its
  remainder (the event loop, the syscalls, the wake-ups), which the caller gets by
  subtracting this budget from what it measured as a whole;
- frame: a log line → ``Frame`` (replay: a canonical ``$ODOM`` line → its numbers by
  ``odo_log_line``, as ``msd700d replay`` does, any other plain line → its frame by
  ``log_line``, the rest by ``LineReader.feed``),
  or a received chunk of one line → its line (live: ``LineFramer.feed``);
- decode: ``Decoders.decode`` (NMEA, odometry, control; replay: all but the canonical
  samples, whose dt ``odo_sample`` takes in the next stage);
- filter: ``Estimator.handle`` of every message (replay: a canonical sample's numbers by
  ``fusion.odo_sample`` as ``msd700d replay`` runs it: its dt, the estimator's sample and
  the pose in one compiled call), the pose building taken out;
- pose: ``Estimator._pose`` once per pose (replay: ``fusion.odo_sample.pose``, the
  compiled sample's own pose builder);
- encode: ``encode_pose`` once per pose;
- send: one datagram per pose to a UDP socket on this host (live only);
- record: ``LogWriter.write`` of every frame to a file (live only).

Used by tools/bench.py (replay) and tools/bench_live.py (the daemon). A benchmark, not
a test: the numbers depend on the machine.
"""

from __future__ import annotations

import gc
import socket
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from msd700d.config import Config
from msd700d.fusion.estimator import Estimator
from msd700d.fusion.odo_sample import odo_sample
from msd700d.fusion.odo_sample import pose as build_pose
from msd700d.messages import Frame
from msd700d.pipeline import Decoders
from msd700d.protocol.framing import LineFramer
from msd700d.protocol.odom import OdomDecoder
from msd700d.protocol.pose_json import encode_pose
from msd700d.recording.rawlog import (
    LineReader,
    LogWriter,
    log_line,
    odo_log_line,
    parse_lines,
)

Budget = list[tuple[str, float]]  # (stage, seconds over all frames)


def _timed(fn: Callable[[], object]) -> float:
    """CPU seconds of ``fn``: on a shared machine, wall time would count the neighbours.
    The stages' prepared inputs (every frame, message and pose of the log at once) are
    frozen out of the garbage collector first: the real replay holds a few frames at a
    time, and collections walking half a million kept objects would be charged to
    whichever stage they fall in."""
    gc.collect()
    gc.freeze()
    try:
        t0 = time.process_time()
        fn()
        return time.process_time() - t0
    finally:
        gc.unfreeze()


def measure(lines: list[bytes], cfg: Config, *, live: bool) -> tuple[Budget, int, int]:
    """The budget over the raw-log ``lines`` (with their ``\\n``); also the frame and pose
    counts. ``live`` measures the daemon's stages (chunk framing, send, record) instead of
    the replay's (file read, log-line parsing)."""
    budget: Budget = []
    frames = list(parse_lines(lines))
    decoders = Decoders(cfg)
    messages: list[list | tuple] = []
    if live:
        framer = LineFramer()
        chunks = [f.payload + b"\r\n" for f in frames]
        budget.append(("frame", _timed(lambda: [framer.feed(c) for c in chunks])))
        budget.append(("decode", _timed(lambda: messages.extend(map(decoders.decode, frames)))))
    else:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "bench.log"
            path.write_bytes(b"".join(lines))

            def read() -> None:
                with open(path, "rb") as f:
                    for _line in f:
                        pass

            budget.append(("read", _timed(read)))
        # As msd700d replay reads them (commands/replay.py replay_lines): a canonical
        # $ODOM line to its numbers in one call, any other plain line to its frame's
        # fields in one call, the rest by the log reader.
        fast = odo_log_line if type(decoders.odo) is OdomDecoder else lambda _line: None
        parsed: list[tuple[tuple | None, bytes, Frame | None]] = []

        def frame() -> None:
            feed = LineReader().feed
            add = parsed.append
            for line in lines:
                r = fast(line)
                if r is not None:
                    add((r, line, None))
                    continue
                f = log_line(line)
                add((None, line, Frame(*f) if f is not None else feed(line)))

        budget.append(("frame", _timed(frame)))
        decode = decoders.decode

        def decode_all() -> None:
            # A canonical sample's numbers go to odo_sample as in replay, which takes
            # the decoder's dt itself (timed in the filter stage); the rest is decoded.
            add = messages.append
            for r, line, f in parsed:
                if r is not None:
                    add((*r, line))
                elif f is not None:
                    add(decode(f))

        budget.append(("decode", _timed(decode_all)))
    est = Estimator(cfg)
    poses = []
    odo = Decoders(cfg).odo  # the samples' decoder state, fresh for the filter stage

    def run_filter() -> None:
        handle = est.handle
        add = poses.append
        for msgs in messages:
            if type(msgs) is tuple:  # a sample's numbers (replay's fast path)
                t, t_ms, vl, vr, line = msgs
                p = odo_sample(odo, est, t, t_ms, vl, vr)
                if p is False:  # the odd sample: the decoder's general path
                    for m in odo.decode(t, next(parse_lines([line])).payload):
                        p = handle(m)
                        if p is not None:
                            add(p)
                elif p is not None:
                    add(p)
                continue
            for m in msgs:
                p = handle(m)
                if p is not None:
                    add(p)

    t_filter = _timed(run_filter)
    ts = [p.t for p in poses]
    # Each pose dropped as it is built, as in replay: 360 k kept ones would have the
    # garbage collector walk them again and again, a cost of this loop's, not the pose's.
    if live:
        pose_of = est._pose

        def run_pose() -> None:
            for t in ts:
                pose_of(t)
    else:  # the pose the compiled sample builds, by the same code

        def run_pose() -> None:
            for t in ts:
                build_pose(est, t)

    t_pose = _timed(run_pose)
    budget.append(("filter", t_filter - t_pose))
    budget.append(("pose", t_pose))
    encoded: list[bytes] = []
    budget.append(("encode", _timed(lambda: encoded.extend(map(encode_pose, poses)))))
    if live:
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rx.bind(("127.0.0.1", 0))
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        from msd700d.sinks.udp_serial import UdpSender

        sender = UdpSender([f"127.0.0.1:{rx.getsockname()[1]}"])
        budget.append(("send", _timed(lambda: [sender.send(b) for b in encoded])))
        sender.close()
        rx.close()
        with tempfile.TemporaryDirectory() as d:
            writer = LogWriter(d, "bench")
            budget.append(("record", _timed(lambda: [writer.write(f) for f in frames])))
            writer.close()
    return budget, len(frames), len(poses)


def table(budget: Budget, frames: int, whole: float | None = None, label: str = "") -> str:
    """The budget as µs per frame and share, with the whole run's remainder if given."""
    rows = [f"{'stage':28} {'µs/frame':>9} {'share':>6}"]
    total = sum(s for _, s in budget)
    ref = whole if whole is not None and whole > total else total
    for name, s in budget:
        rows.append(f"{name:28} {s / frames * 1e6:9.2f} {s / ref * 100:5.0f}%")
    if whole is not None:
        rest = whole - total
        rows.append(f"{label or 'rest':28} {rest / frames * 1e6:9.2f} {rest / ref * 100:5.0f}%")
        rows.append(f"{'whole':28} {whole / frames * 1e6:9.2f}  100%")
    else:
        rows.append(f"{'sum':28} {total / frames * 1e6:9.2f}  100%")
    return "\n".join(rows)


__all__ = ["Budget", "Frame", "measure", "table"]

"""``msd700d replay``: a raw log through exactly the daemon's decoders and estimator.

One pose per odometry sample (once the first fix has set the position) as JSON lines;
the same log and config always give byte-identical output. ``--realtime`` paces the
frames by their log times (the pacer lives at the edge, in transport/).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import IO, Any, Literal

from ..config import Config
from ..fusion.augmented import PyAugmentedEkf as Filter  # the static type of either core
from ..fusion.odo_sample import odo_sample
from ..messages import Frame, GpsFix, Message, Pose, Stream
from ..pipeline import Pipeline
from ..protocol.odom import OdomDecoder
from ..protocol.pose_json import encode_pose
from ..protocol.tally import Tally
from ..recording.rawlog import (
    HEADER,
    LineReader,
    LogFormatError,
    LogStats,
    log_line,
    looks_like_log,
    odo_log_line,
    parse_lines,
)

# Called once per frame with the pipeline, the frame, the messages decoded from it and
# the poses they gave (``msd700d export`` builds its channels from them).
Observer = Callable[[Pipeline, Frame, list[Message], list[Pose]], None]


@dataclass
class ReplayResult:
    poses: list[Pose] = field(default_factory=list)
    frames: int = 0
    n_poses: int = 0
    fixes: list[tuple[float, float, float]] = field(default_factory=list)  # t, east, north
    log: LogStats = field(default_factory=LogStats)
    tallies: dict[str, Tally] = field(default_factory=dict)
    estimator: dict[str, Any] = field(default_factory=dict)
    pipeline: Pipeline | None = None


def _lines_with_progress(
    f: IO[bytes], total: int, err: IO[str], label: str = "replay"
) -> Iterator[bytes]:
    done = 0
    step = max(total // 100, 1)
    mark = step
    for line in f:
        done += len(line)
        if done >= mark:
            mark += step
            pct = min(100, done * 100 // max(total, 1))
            bar = "#" * (pct // 4)
            err.write(f"\r{label} [{bar:<25}] {pct:3d}%")
            err.flush()
        yield line
    err.write("\r" + " " * 40 + "\r")


def replay_frames(
    frames: Iterator[Frame] | list[Frame],
    cfg: Config,
    out: IO[bytes] | None = None,
    keep: bool = False,
    pacer: Any = None,
    observer: Observer | None = None,
    core: type[Filter] | None = None,
) -> ReplayResult:
    """Run frames through a fresh pipeline; write pose lines to ``out``, keep them if asked
    (``core``: the estimator's filter class, see ``Estimator``)."""
    pipe = Pipeline(cfg, core)
    res = ReplayResult(pipeline=pipe)
    feed = pipe.feed
    fixes: list[GpsFix] | None = [] if keep else None
    write = out.write if out is not None else None
    last_t = 0.0
    n = 0
    for frame in frames:
        n += 1
        if pacer is not None:
            pacer.wait_until(frame.t)
        last_t = frame.t
        seen: list[Message] | None = [] if observer is not None else None
        poses = feed(frame, fixes, seen)
        for pose in poses:
            res.n_poses += 1
            if write is not None:
                write(encode_pose(pose, True))  # newline: a JSON-lines file
            if keep:
                res.poses.append(pose)
        if observer is not None:
            observer(pipe, frame, seen, poses)  # type: ignore[arg-type]
    return _finish(pipe, res, n, last_t, fixes)


def _finish(
    pipe: Pipeline, res: ReplayResult, frames: int, last_t: float, fixes: list[GpsFix] | None
) -> ReplayResult:
    pipe.finish(last_t)
    frame_local = pipe.estimator.frame
    if fixes and frame_local is not None:
        res.fixes = [(f.t, *frame_local.to_local(f.lat, f.lon, f.alt)) for f in fixes]
    res.frames = frames
    res.tallies = pipe.decoders.tallies()
    res.estimator = pipe.estimator.status()
    return res


_BATCH = 256
OdoLine = Callable[[bytes], "tuple[float, int, float, float] | None"]
PlainLine = Callable[[bytes], "tuple[float, Stream, bytes] | None"]
OdoSample = Callable[..., "Pose | Literal[False] | None"]


def replay_lines(
    lines: Iterable[bytes],
    cfg: Config,
    out: IO[bytes] | None = None,
    keep: bool = False,
    pacer: Any = None,
    core: type[Filter] | None = None,
    stats: LogStats | None = None,
    odo_line: OdoLine = odo_log_line,
    plain_line: PlainLine = log_line,
    sample: OdoSample = odo_sample,
) -> ReplayResult:
    """:func:`replay_frames` of the log ``lines``, with the odometry's common case taken
    straight from the line: ``odo_line`` frames and decodes a canonical ``$ODOM`` line in
    one call, so most lines never become a ``Frame`` or a message list. Everything else
    (GPS, control, any other odometry line) goes through the pipeline as in
    :func:`replay_frames`, its frame split by ``plain_line`` when it is a plain one and by
    the log reader otherwise; the output is the same, byte for byte."""
    pipe = Pipeline(cfg, core)
    res = ReplayResult(pipeline=pipe)
    odo = pipe.decoders.odo
    if type(odo) is not OdomDecoder:  # another protocol: no fast path
        return replay_frames(parse_lines(lines, stats), cfg, out, keep, pacer, None, core)
    reader = LineReader(stats)
    read_line = reader.feed
    feed = pipe.feed
    sample_dt = odo.canonical_dt
    est = pipe.estimator
    on_wheels = est.on_wheel_speeds
    fixes: list[GpsFix] | None = [] if keep else None
    # The pose lines go out in batches of _BATCH (one write call each instead of one a
    # pose), except when paced: a real-time replay's consumer wants each as it comes.
    batch: list[bytes] = []
    write: Callable[[bytes], object] | None
    if out is None:
        write = None
    elif pacer is not None:
        write = out.write
    else:
        write = batch.append
    kept = res.poses if keep else None
    last_t = 0.0
    n_poses = 0
    fast = 0  # lines taken by the fast path, handed to the reader's counts in batches
    try:
        for line in lines:
            r = odo_line(line)
            if r is not None:
                t, t_ms, v_left, v_right = r
                if pacer is None:  # the decoder's dt and the estimator's sample in one call
                    pose = sample(odo, est, t, t_ms, v_left, v_right)
                else:  # paced: the wait comes before the sample, as for any frame
                    dt = sample_dt(t_ms, v_left, v_right)
                    if dt is not False:
                        pacer.wait_until(t)
                        pose = on_wheels(t, v_left, v_right, dt)
                    else:
                        pose = False
                if pose is not False:
                    fast += 1
                    last_t = t
                    if pose is not None:
                        n_poses += 1
                        if write is not None:
                            write(encode_pose(pose, True))
                            if len(batch) >= _BATCH:
                                out.write(b"".join(batch))  # type: ignore[union-attr]
                                batch.clear()
                        if kept is not None:
                            kept.append(pose)
                    continue
            f = plain_line(line)
            if f is not None:  # a plain frame: the reader's counts in the batch too
                fast += 1
                frame: Frame | None = Frame(*f)
            else:
                reader.took(fast)  # first: the reader numbers the lines it diagnoses
                fast = 0
                frame = read_line(line)  # the decoder decides (and counts) the odd sample
            if frame is None:
                continue
            if pacer is not None:
                pacer.wait_until(frame.t)
            last_t = frame.t
            for pose in feed(frame, fixes):
                n_poses += 1
                if write is not None:
                    write(encode_pose(pose, True))
                if kept is not None:
                    kept.append(pose)
        reader.took(fast)
        reader.end()
        n_frames = reader.frames
    finally:
        if batch:  # also on an error: what was replayed before it is written
            out.write(b"".join(batch))  # type: ignore[union-attr]
        reader.close()
    res.n_poses = n_poses
    return _finish(pipe, res, n_frames, last_t, fixes)


def replay_file(
    path: str,
    cfg: Config,
    out: IO[bytes] | None = None,
    *,
    keep: bool = False,
    progress: bool = False,
    pacer: Any = None,
    err: IO[str] = sys.stderr,
    observer: Observer | None = None,
    label: str = "replay",
    core: type[Filter] | None = None,
) -> ReplayResult:
    stats = LogStats()
    with open(path, "rb") as f:
        head = f.read(len(HEADER))
        if not looks_like_log(head):
            # A torn or partly bad log replays with its bad lines counted; a file that
            # never was a raw log is refused, so a wrong path does not pass for empty.
            raise LogFormatError(
                "not an msd700d raw log: it does not start with the header "
                f"{HEADER.decode().strip()!r} (starts with {head[:16]!r})"
            )
        f.seek(0)
        lines: Iterator[bytes] | IO[bytes] = f
        if progress:
            lines = _lines_with_progress(f, os.fstat(f.fileno()).st_size, err, label)
        if observer is None:
            res = replay_lines(lines, cfg, out, keep, pacer, core, stats)
        else:
            res = replay_frames(parse_lines(lines, stats), cfg, out, keep, pacer, observer, core)
    res.log = stats
    return res


def summary(res: ReplayResult) -> str:
    """A human-readable account of where every frame went."""
    lines = [
        f"frames read: {res.frames} ({res.log.lines} lines, {res.log.comments} comments); "
        f"poses written: {res.n_poses}"
    ]
    if res.log.bad or res.log.torn:
        bad = ", ".join(f"{k} {v}" for k, v in sorted(res.log.bad.items())) or "none"
        lines.append(f"log lines skipped: {bad}; torn last line: {res.log.torn}")
    for stream, tally in res.tallies.items():
        if not tally:
            continue
        parts = [f"used {tally['used']}"]
        for kind in ("ignored", "rejected"):
            reasons = tally.by_kind(kind)
            if reasons:
                parts.append(
                    f"{kind} {sum(reasons.values())} ("
                    + ", ".join(f"{k} {v}" for k, v in reasons.items())
                    + ")"
                )
        lines.append(f"{stream}: {tally.frames} frames: " + "; ".join(parts))
    est = res.estimator
    c = est.get("counters", {})
    lines.append(
        f"fixes used: {c.get('fixes_used', 0)}, rejected: {c.get('fixes_rejected', 0)}; "
        f"odometry integrated: {c.get('odometry_integrated', 0)}, "
        f"gaps: {c.get('odometry_gaps', 0)}, "
        f"before first fix: {c.get('odometry_before_first_fix', 0)}"
    )
    cal = est.get("calibration", {}).get("result")
    if cal:
        lines.append(
            f"calibration: heading {cal['heading_deg']:.2f}° ± {cal['sigma_deg']:.2f}° "
            f"(baseline {cal['baseline_m']:.1f} m, Δyaw {cal['dyaw_deg']:.1f}°, "
            f"{cal['n_a']}+{cal['n_b']} fixes)"
        )
    else:
        lines.append(f"calibration: none (calibrated: {est.get('calibrated', False)})")
    return "\n".join(lines)

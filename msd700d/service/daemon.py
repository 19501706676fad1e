"""``msd700d run``: builds the tasks from the config and runs them until a signal.

    gps port ─┐  PortSource: read → stamp → frame → record → decode ─┐
    odo port ─┤                                                     ├─▶ queue ─▶ EKF task
    control ──┘  ControlServer: request → record (ctl) → Command ───┘      │
                                                                           ▼
                                               PoseOutput: JSON/NMEA → UDP, serial

The EKF task is the only consumer of the queue; it also sends the systemd watchdog ping,
so a stalled filter gets the daemon restarted. The ports put their messages into an
:class:`_Inbox` in front of the queue, which hands a message to the estimator at once
when the queue is empty (the EKF task is then waiting on it, so nothing is overtaken),
saving the EKF task's wake-up on nearly every line; everything else waits in the queue.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
import os
import signal
import time
from collections import Counter
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from typing import Any

from .. import __version__
from ..config import Config
from ..fusion.augmented import IMPLEMENTATION as FILTER_CORE
from ..messages import Command, Frame, WheelSpeeds
from ..pipeline import Pipeline
from ..protocol.control import encode
from ..protocol.nmea import looks_like_nmea
from ..protocol.nmea_fused import fused_gga
from ..protocol.rosserial import RosserialDecoder
from ..protocol.rtcm3 import MAX_FRAME
from ..recording.rawlog import LogWriter
from ..sinks.udp_serial import PoseOutput, nmea_clock
from ..sources.base import Source
from ..sources.ntrip import NtripClient
from ..sources.port import PortSource
from ..sources.rosserial import RosserialSource
from ..transport import clock
from ..transport.clock import stamp
from ..transport.control_socket import ControlServer, Peer
from ..transport.serial import SerialPort
from . import learned_state, logs
from .systemd import Notifier

QUEUE_SIZE = 4096
# Recorded frames are kept this long (by their receive stamps; the tick flushes what
# is left once a second), or this many, before they go to the log in one write.
_RECORD_BATCH_S = 0.25
_RECORD_BATCH_MAX = 512


class _Tick:
    """Queue marker: the EKF loop is alive (watchdog), time to refresh the status."""


class _Inbox:
    """The ports' ``put_nowait``: now, in the caller's task, while the EKF loop waits on
    an empty queue (same order, one task wake-up fewer per line); queued otherwise.
    Raises ``asyncio.QueueFull`` as the queue does."""

    __slots__ = ("handle_now", "open", "queue")

    def __init__(self, queue: asyncio.Queue[Any], handle_now: Any) -> None:
        self.queue = queue
        self.handle_now = handle_now
        self.open = False  # only while the EKF loop runs

    def put_nowait(self, item: Any) -> None:
        if self.open and self.queue.empty():
            self.handle_now(item)
        else:
            self.queue.put_nowait(item)


class _Stop:
    """Queue marker: drain what is before me, then stop."""


@dataclass(slots=True)
class _Request:
    command: Command
    reply: asyncio.Future[dict[str, Any]]


def _loop_name() -> str:
    """The event loop the daemon runs on, as ``[daemon] event_loop`` names it."""
    return type(asyncio.get_running_loop()).__module__.split(".")[0]


class Daemon:
    def __init__(self, cfg: Config, notifier: Notifier | None = None) -> None:
        self.cfg = cfg
        self.log = logs.get("msd700d")
        self.notifier = notifier or Notifier()
        self.pipeline = Pipeline(cfg)
        path = learned_state.resolve(cfg.filter.learned_state_file)
        self.learned = (
            None
            if path is None
            else learned_state.Keeper(
                path, cfg.robot.wheel_base_m, asym_max=cfg.filter.wheel_asymmetry_max
            )
        )
        self._learned_save: asyncio.Task[None] | None = None
        self.queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=QUEUE_SIZE)
        self.inbox = _Inbox(self.queue, self._handle_message)
        self.started = stamp()
        self.counts: Counter[str] = Counter()
        self._heading_logged = 0  # estimator heading events already logged
        self.recorder: LogWriter | None = None
        self._pending: list[Frame] = []  # recorded frames not yet in the log
        self._record_warned = False
        self._serial_out: asyncio.Queue[bytes] | None = (
            asyncio.Queue(maxsize=32) if cfg.output.nmea_serial else None
        )
        self.output = PoseOutput(cfg, self._serial_out)
        self.view: Any = None  # the live Foxglove view, started in run()
        self._view_error: str | None = None
        dec = self.pipeline.decoders
        gps_port = SerialPort(
            cfg.gps.device,
            cfg.gps.baud,
            on_state=lambda o, n: self._port_state("gps", o, n),
            probe=looks_like_nmea,
            on_error=lambda kind, exc: self._port_error("gps", kind, exc),
        )
        odo_port = SerialPort(
            cfg.odometry.device,
            cfg.odometry.baud,
            on_state=lambda o, n: self._port_state("odo", o, n),
            hold_dtr=cfg.odometry.hold_dtr,
            on_error=lambda kind, exc: self._port_error("odo", kind, exc),
        )
        self.sources: dict[str, Source] = {
            "gps": PortSource("gps", gps_port, dec.gps.decode, self.record, self.inbox),
            "odo": PortSource("odo", odo_port, dec.odo.decode, self.record, self.inbox),
        }
        # The rosserial link: the daemon hosts the firmware's topics.
        if isinstance(dec.odo, RosserialDecoder):
            self.sources["odo"] = RosserialSource(
                odo_port, dec.odo, self.record, self.inbox, wall=time.time
            )
        self.gps_port = gps_port
        self.ntrip = NtripClient(cfg.ntrip, self._forward_correction, self._position_gga, self.log)
        self.control = ControlServer(cfg.control.socket, self.handle_request, cfg.control.group)
        self._stop = asyncio.Event()

    # -- recording ------------------------------------------------------------------------

    def open_recorder(self) -> None:
        r = self.cfg.record
        if not r.dir:
            return
        try:
            os.makedirs(r.dir, mode=0o700, exist_ok=True)
        except OSError as e:
            self.log.warning("recording disabled: cannot create directory", dir=r.dir, error=str(e))
            return
        self.recorder = LogWriter(
            r.dir,
            datetime.now(UTC),
            max_bytes=r.max_bytes,
            max_total_bytes=max(r.max_total_bytes, r.max_bytes),
            sync_in_background=True,  # an fsync must not stall the filter
        )
        self._check_recorder()

    def record(self, frame: Frame) -> None:
        """Keep ``frame`` for the recorder, in arrival order. The frames go to the log in
        batches (:meth:`_flush_recording`): a write(2) per line, and the formatting done
        from cold caches one line every 10 ms, cost more than the filter; a batch costs
        a fraction. A crash of the daemon loses at most the frames of the last
        ``_RECORD_BATCH_S`` while lines arrive (a power cut: what the OS had not
        written)."""
        if self.recorder is None:
            return
        pending = self._pending
        pending.append(frame)
        if frame.t - pending[0].t >= _RECORD_BATCH_S or len(pending) >= _RECORD_BATCH_MAX:
            self._flush_recording()

    def _flush_recording(self) -> None:
        """The kept frames to the log, handed to the kernel (one write(2) per batch)."""
        rec = self.recorder
        if rec is None:
            return
        pending = self._pending
        if pending:
            write = rec.write
            written = True
            for frame in pending:
                written = write(frame) and written
            pending.clear()
            if not written and not self._record_warned:
                self._check_recorder()
        rec.flush()

    def _check_recorder(self) -> None:
        rec = self.recorder
        if rec is None:
            return
        if rec.error is not None and not self._record_warned:
            self._record_warned = True
            self.log.warning(
                "recording stopped; the filter keeps running",
                error=str(rec.error),
                dir=self.cfg.record.dir,
            )
        elif rec.active and self._record_warned:
            self._record_warned = False
            self.log.info("recording resumed", path=str(rec.path))
        elif rec.active and rec.path is not None and rec.frames_written == 0:
            self.log.info("recording", path=str(rec.path))

    # -- ports and control -------------------------------------------------------------------

    def _port_state(self, name: str, old: str, new: str) -> None:
        # Ports report states only once run() iterates them, after __init__ is done.
        self.sources[name].on_state(old, new)
        quiet = self._stop.is_set() or new in ("open", "waiting", "probing")
        level = "info" if quiet else "warning"
        getattr(self.log, level)("port state", port=name, state=new, previous=old)

    def _port_error(self, name: str, kind: str, exc: Exception) -> None:
        """What a port survived (it goes on reading either way): a handler that raised
        on a chunk is a bug, counted like any internal error; a fault of the port
        itself ended its link, which is reopened."""
        if kind == "handler":
            key = f"internal_error:input:{name}"
            self.counts[key] += 1
            if self.counts[key] == 1:
                self.log.exception("error handling input", port=name, error=repr(exc))
        else:
            self.log.warning("port fault; reopening", port=name, error=repr(exc))

    async def handle_request(self, req: dict[str, Any], peer: Peer) -> dict[str, Any]:
        if req["cmd"] == "status":
            return {"ok": True, **self.status()}
        t = stamp()
        self.record(Frame(t, "ctl", encode(req)))
        self.log.info("control command", request=req, peer=peer.as_dict())
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        try:
            self.queue.put_nowait(_Request(Command(t, req), fut))
        except asyncio.QueueFull:
            return {"ok": False, "error": "daemon busy (queue full), try again"}
        return await asyncio.wait_for(fut, 5.0)

    # -- RTK corrections --------------------------------------------------------------------

    def _forward_correction(self, frame: bytes) -> bool:
        """One RTCM frame to the receiver, whole, or dropped whole when more than
        ``ntrip.max_queue_s`` of line time is already waiting for the port."""
        port = self.gps_port
        bytes_per_s = (port.baud or 115200) / 10  # 8N1: ten bits a byte
        limit = max(2 * MAX_FRAME, int(bytes_per_s * self.cfg.ntrip.max_queue_s))
        return port.write_nowait(frame, max_buffer=limit)

    def _position_gga(self) -> bytes | None:
        est = self.pipeline.estimator
        pose = est.last_pose
        if pose is None:
            return None
        utc, _ = nmea_clock(pose.t, est.last_fix)
        return fused_gga(pose, utc, est.last_fix, self.cfg.gps.timeout_s)

    # -- the EKF task -----------------------------------------------------------------------

    async def ekf_loop(self) -> None:
        est = self.pipeline.estimator
        handle_message = self._handle_message
        get = self.queue.get
        self.inbox.open = True
        try:
            while True:
                item = await get()
                cls = type(item)
                if cls is _Tick:
                    self.notifier.watchdog()
                    try:
                        self._tick_bookkeeping()
                    except Exception:
                        # Like a message's handling: a bug here must not end the EKF task.
                        self._internal_error(item)
                    continue
                if cls is _Stop:
                    return
                if cls is _Request:
                    try:
                        reply = est.on_command(item.command)
                        if not item.reply.done():
                            item.reply.set_result(reply)
                        if self.view is not None:
                            self.view.feed(item.command, None, est)
                    except Exception:
                        self._internal_error(item)
                    continue
                handle_message(item)
        finally:
            self.inbox.open = False

    def _tick_bookkeeping(self) -> None:
        """Once a second on the EKF task: status line, learnt state, the log's events."""
        self.notifier.status(self.status_line())
        self._keep_learned()
        self._log_heading_events()
        for message, fields in self.pipeline.estimator.take_warnings():
            self.log.warning(message, **fields)

    def _handle_message(self, item: Any) -> None:
        """One decoded message through the estimator, its pose out (EKF loop or inbox).
        An odometry sample, most lines, goes to ``on_wheels`` directly (what
        ``Estimator.handle`` does with one, a call fewer per line)."""
        try:
            est = self.pipeline.estimator
            pose = est.on_wheels(item) if type(item) is WheelSpeeds else est.handle(item)
            if pose is not None:
                # A pose comes only from an odometry sample: its speed feeds RMC.
                self.output.publish(pose, est.last_fix, 0.5 * (item.v_left + item.v_right))
            if self.view is not None:
                self.view.feed(item, pose, est)
        except Exception:
            self._internal_error(item)

    def _internal_error(self, item: Any) -> None:
        # A bug must not take the robot's position away: count, log once per kind.
        key = f"internal_error:{type(item).__name__}"
        self.counts[key] += 1
        if self.counts[key] == 1:
            self.log.exception("error handling message", message=repr(item)[:200])

    # -- learnt state across restarts -------------------------------------------------------

    def _load_learned(self) -> None:
        keeper = self.learned
        if keeper is None:
            return
        data = keeper.load()
        if data is not None:
            self.pipeline.estimator.start_from(data)
            self.log.info("starting from learnt scales", path=str(keeper.path), **data)
        elif keeper.error is not None:
            self.log.warning("learnt state not used", path=str(keeper.path), error=keeper.error)

    def _log_heading_events(self) -> None:
        """Log the estimator's heading resets (and distrust) since the last tick."""
        est = self.pipeline.estimator
        new = est.heading_events_total - self._heading_logged
        if new > 0:
            for text in est.heading_events[-new:]:
                # Not ``event=``: structlog's first argument is the event itself.
                self.log.warning("heading", what=text)
            self._heading_logged = est.heading_events_total

    def _keep_learned(self) -> None:
        keeper = self.learned
        if keeper is None:
            return
        learned = self.pipeline.estimator.learned()
        if keeper.due(learned, stamp()):
            assert learned is not None
            utc = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
            # A file write and two fsyncs: off the loop, so the filter never waits on them.
            self._learned_save = asyncio.create_task(
                asyncio.to_thread(keeper.save, learned, utc), name="learned-save"
            )

    async def _save_learned_at_exit(self) -> None:
        keeper = self.learned
        if keeper is None:
            return
        if self._learned_save is not None:
            await asyncio.gather(self._learned_save, return_exceptions=True)
        keeper.every_s = 0.0
        self._keep_learned()
        if self._learned_save is not None:
            await asyncio.gather(self._learned_save, return_exceptions=True)
        if keeper.error is not None:
            self.log.warning("learnt state not saved", error=keeper.error)

    async def tick_loop(self) -> None:
        interval = min(self.notifier.watchdog_interval_s or 1.0, 1.0)
        while True:
            await asyncio.sleep(interval)
            with contextlib.suppress(asyncio.QueueFull):
                self.queue.put_nowait(_Tick())
            rec = self.recorder
            if rec is not None:
                self._flush_recording()
                if rec.error is not None:
                    self._check_recorder()
                    self.counts["record_retry"] += 1
                    # Retry every ~5 s: soon after space is back, not a busy loop.
                    if self.counts["record_retry"] % max(int(5 / interval), 1) == 0 and rec.retry():
                        self._check_recorder()

    async def serial_out_loop(self) -> None:
        assert self._serial_out is not None
        port = SerialPort(
            self.cfg.output.nmea_serial,
            self.cfg.output.nmea_baud,
            on_state=lambda o, n: self.log.info("port state", port="nmea_out", state=n),
        )
        while True:
            data = await self._serial_out.get()
            await port.write(data)

    # -- status ---------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        now = stamp()
        est = self.pipeline.estimator
        pose = est.last_pose
        fix = est.last_fix
        tallies = self.pipeline.decoders.tallies()
        ports = {}
        for name, src in self.sources.items():
            info = src.status(now)
            port = src.port
            info["device"] = getattr(port, "device", None)
            info["baud"] = getattr(port, "baud", None)
            err = getattr(port, "last_error", None)
            info["last_error"] = None if err is None else str(err)
            counters = getattr(port, "counters", None)
            if counters is not None:
                info["link"] = asdict(counters)
            tally = tallies[name]
            info["decoded"] = {
                "used": tally["used"],
                "ignored": tally.by_kind("ignored"),
                "rejected": tally.by_kind("rejected"),
            }
            timeout = self.cfg.gps.timeout_s if name == "gps" else self.cfg.odometry.timeout_s
            age = info["last_frame_age_s"]
            info["silent"] = age is None or age > timeout
            ports[name] = info
        fix_age = None if est.last_fix_t is None else round(now - est.last_fix_t, 3)
        rec = self.recorder
        return {
            "version": __version__,
            "filter_core": FILTER_CORE,
            "event_loop": _loop_name(),
            "uptime_s": round(now - self.started, 3),
            "ports": ports,
            "fix": None
            if fix is None
            else {
                "age_s": fix_age,
                "quality": fix.quality,
                "satellites": fix.satellites,
                "hdop": fix.hdop,
                "lat": fix.lat,
                "lon": fix.lon,
            },
            "gps_silent": fix_age is None or fix_age > self.cfg.gps.timeout_s,
            "estimator": est.status(),
            "pose": None
            if pose is None
            else {
                "t": pose.t,
                "lat": round(pose.lat, 9),
                "lon": round(pose.lon, 9),
                "x": round(pose.x, 4),
                "y": round(pose.y, 4),
                "heading": round(pose.heading, 3),
                "sigma_x_m": round(math.sqrt(max(pose.cov[0], 0.0)), 4),
                "sigma_y_m": round(math.sqrt(max(pose.cov[4], 0.0)), 4),
                "sigma_heading_deg": round(math.degrees(math.sqrt(max(pose.cov[8], 0.0))), 3),
                "calibrated": pose.calibrated,
                "fix_age": None if pose.fix_age is None else round(pose.fix_age, 3),
            },
            "ntrip": self.ntrip.status(now),
            "queue_depth": self.queue.qsize(),
            "outputs": self.output.stats()
            | ({"foxglove": self.view.stats()} if self.view is not None else {})
            | ({"foxglove": {"error": self._view_error}} if self._view_error else {}),
            "control": dict(self.control.counts) | {"clients": self.control.clients},
            "recording": None
            if rec is None
            else {
                "active": rec.active,
                "path": str(rec.path) if rec.path else None,
                "frames_written": rec.frames_written,
                "frames_dropped": rec.frames_dropped,
                "sync_errors": rec.sync_errors,
                "error": None if rec.error is None else str(rec.error),
            },
            "learned_state": None if self.learned is None else self.learned.status(),
            "internal_errors": {k: v for k, v in self.counts.items() if k.startswith("internal")},
        }

    def status_line(self) -> str:
        est = self.pipeline.estimator
        now = stamp()
        parts = []
        if est.last_fix_t is None:
            parts.append("no fix yet")
        else:
            parts.append(f"fix {now - est.last_fix_t:.1f}s ago")
        for name, src in self.sources.items():
            parts.append(f"{name} {src.state}")
        parts.append("calibrated" if est.calibrated else "heading not calibrated")
        return ", ".join(parts)

    # -- lifecycle ------------------------------------------------------------------------

    def request_stop(self) -> None:
        self._stop.set()

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.request_stop)
        self.open_recorder()
        self._load_learned()
        await self.control.start()
        ekf = asyncio.create_task(self.ekf_loop(), name="ekf")
        inputs = [
            asyncio.create_task(src.run(), name=f"source-{name}")
            for name, src in self.sources.items()
        ]
        helpers = [asyncio.create_task(self.tick_loop(), name="tick")]
        self._start_view()
        if self.view is not None:
            helpers.append(asyncio.create_task(self.view.drain(), name="foxglove"))
        if self._serial_out is not None:
            helpers.append(asyncio.create_task(self.serial_out_loop(), name="nmea-serial"))
        if self.ntrip.enabled:
            helpers.append(asyncio.create_task(self.ntrip.run(), name="ntrip"))
        self.notifier.ready(self.status_line())
        # What start-up built (config, codecs, the estimator, pyproj, structlog: ~50 k
        # objects) lives as long as the process: out of the collector's sight, so its
        # rare full collections walk only what the run itself allocates.
        gc.collect()
        gc.freeze()
        self.log.info(
            "started",
            version=__version__,
            filter_core=FILTER_CORE,
            event_loop=_loop_name(),
            gps=self.cfg.gps.device,
            odometry=self.cfg.odometry.device,
            control=self.cfg.control.socket,
            udp=self.cfg.output.udp,
            ntrip=f"{self.cfg.ntrip.caster}/{self.cfg.ntrip.mountpoint}"
            if self.ntrip.enabled
            else None,
        )
        if clock.SPEED != 1.0:
            # Only a simulated play sets it; on a robot it would skew every timing.
            self.log.warning("clock scaled", env=clock.SPEED_ENV, speed=clock.SPEED)
        stop_wait = asyncio.create_task(self._stop.wait(), name="stop")
        done, _ = await asyncio.wait(
            [stop_wait, ekf, *inputs, *helpers], return_when=asyncio.FIRST_COMPLETED
        )
        failed = [t for t in done if t is not stop_wait and not t.cancelled() and t.exception()]
        for t in failed:
            self.log.error("task failed", task=t.get_name(), error=repr(t.exception()))
        # Shut down: stop reading, drain the queue, flush and close the log.
        self.notifier.stopping()
        t0 = time.monotonic()
        for t in inputs:
            t.cancel()
        await asyncio.gather(*inputs, return_exceptions=True)
        await self.control.close()
        if not ekf.done():
            await self._put_stop()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.shield(ekf), 1.0)
        for t in [*helpers, ekf, stop_wait]:
            t.cancel()
        await asyncio.gather(*helpers, ekf, stop_wait, return_exceptions=True)
        await self._save_learned_at_exit()
        if self.recorder is not None:
            self._flush_recording()
            self.recorder.close()
        self.output.close()
        if self.view is not None:
            self.view.close()
        self.log.info("stopped", shutdown_s=round(time.monotonic() - t0, 3))
        self.notifier.close()
        return 1 if failed else 0

    def _start_view(self) -> None:
        address = self.cfg.output.foxglove
        if not address:
            return
        from ..sinks.foxglove import LiveView

        try:
            # The viewer shows UTC: the monotonic receive times mapped by one offset.
            self.view = LiveView(self.cfg, time.time() - stamp())
        except Exception as e:
            # No viewer must not mean no position: run on, say why in the log and status.
            self._view_error = f"{type(e).__name__}: {e}"
            self.log.error("live view not started", address=address, error=self._view_error)
            return
        self.log.info("live view", address=address, port=self.view.port)

    async def _put_stop(self) -> None:
        try:
            self.queue.put_nowait(_Stop())
        except asyncio.QueueFull:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.queue.put(_Stop()), 0.5)


def run_daemon(cfg: Config) -> int:
    logs.configure(cfg.log.level, cfg.log.format)

    async def main() -> int:
        return await Daemon(cfg).run()

    if cfg.daemon.event_loop == "uvloop":
        # The same asyncio program on libuv's loop: the loop's own work per line (the
        # poll, the ready callback) in C instead of Python (docs/decisions.md).
        import uvloop

        with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
            return runner.run(main())
    return asyncio.run(main())

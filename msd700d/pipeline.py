"""The one path from frames to poses, shared by the daemon and ``msd700d replay``.

    Frame(t, stream, payload) ──Decoders.decode──▶ messages ──Estimator.handle──▶ Pose

The daemon's port tasks call :meth:`Decoders.decode` as frames arrive and queue the
messages; its EKF task calls :meth:`Estimator.handle` on them in order. Replay calls
:meth:`Pipeline.feed` frame by frame. Both run the very same decoder and estimator
objects built from the same config, which is why a recorded live run replays to
byte-identical poses.
"""

from __future__ import annotations

from .config import Config
from .fusion.augmented import PyAugmentedEkf as Filter  # the static type of either core
from .fusion.estimator import Estimator
from .messages import Frame, GpsFix, Message, Pose, WheelSpeeds
from .protocol.control import ControlDecoder
from .protocol.nmea import NmeaDecoder
from .protocol.odom import DECODERS, CsvOdomDecoder, OdomDecoder
from .protocol.rosserial import RosserialDecoder
from .protocol.tally import Tally


def make_odometry_decoder(cfg: Config) -> OdomDecoder | CsvOdomDecoder | RosserialDecoder:
    o = cfg.odometry
    # The rosserial link's units (see protocol/rosserial.py).
    if o.protocol == "rosserial":
        return RosserialDecoder(
            wheel_radius_m=o.wheel_radius_m,
            counts_per_rev=o.counts_per_rev,
            swap_sides=o.swap_sides,
            invert_left=o.invert_left,
            invert_right=o.invert_right,
            topic=o.rosserial_topic,
            max_dt=cfg.filter.max_dt_s,
            max_wheel_speed=o.max_wheel_speed_mps,
            compass_sigma_deg=o.compass_sigma_deg if o.compass_enabled else None,
            compass_offset_deg=o.compass_offset_deg,
            compass_rate_hz=o.compass_rate_hz,
        )
    return DECODERS[o.protocol](
        max_dt=cfg.filter.max_dt_s,
        max_wheel_speed=o.max_wheel_speed_mps,
        require_checksum=o.require_checksum,
    )


class Decoders:
    """One decoder per stream, each with its tally."""

    def __init__(self, cfg: Config) -> None:
        self.gps = NmeaDecoder(require_checksum=cfg.gps.require_checksum)
        self.odo = make_odometry_decoder(cfg)
        self.ctl = ControlDecoder()

    def decode(self, frame: Frame) -> list[Message]:
        if frame.stream == "odo":
            return self.odo.decode(frame.t, frame.payload)  # type: ignore[return-value]
        if frame.stream == "gps":
            return self.gps.decode(frame.t, frame.payload)
        return self.ctl.decode(frame.t, frame.payload)

    def flush(self, t: float) -> list[Message]:
        return self.gps.flush(t)

    def tallies(self) -> dict[str, Tally]:
        return {"gps": self.gps.tally, "odo": self.odo.tally, "ctl": self.ctl.tally}


class Pipeline:
    def __init__(self, cfg: Config, core: type[Filter] | None = None) -> None:
        self.decoders = Decoders(cfg)
        self.estimator = Estimator(cfg, core)

    def feed(
        self,
        frame: Frame,
        fixes: list[GpsFix] | None = None,
        seen: list[Message] | None = None,
    ) -> list[Pose]:
        """The poses one frame yields; the GPS fixes it carried go to ``fixes`` if given
        (replay keeps them for its plot), every decoded message to ``seen`` (export)."""
        msgs = self.decoders.decode(frame)
        if not msgs:
            return []
        if seen is not None:
            seen.extend(msgs)
        est = self.estimator
        if len(msgs) == 1 and type(msgs[0]) is WheelSpeeds:
            # The one sample of an odometry line: most frames, and the only pose source.
            pose = est.on_wheels(msgs[0])
            return [] if pose is None else [pose]
        poses = []
        handle = est.handle
        for msg in msgs:
            pose = handle(msg)
            if pose is not None:
                poses.append(pose)
            elif fixes is not None and type(msg) is GpsFix:
                fixes.append(msg)
        return poses

    def finish(self, t: float) -> None:
        for msg in self.decoders.flush(t):
            self.estimator.handle(msg)

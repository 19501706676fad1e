"""The one clock the daemon reads: receive-time stamps for frames."""

from __future__ import annotations

import math
import os
import time

#: The environment variable that makes the daemon's clock run faster than real time.
SPEED_ENV = "MSD700D_CLOCK_SPEED"


def _speed_from_env() -> float:
    """``$MSD700D_CLOCK_SPEED``: how many times faster than the monotonic clock the
    stamps advance (1 when unset).

    Set by ``msd700d sim`` (:class:`msd700d.sim.hil.DaemonProcess`) when it plays a
    simulated run ``--speed`` times faster than real time. The frames' own clocks (the
    odometry's millisecond counter, the NMEA UTC) then run at robot time while the
    receive stamps would run at wall time, and every time-valued setting the daemon
    applies to stamps would mean ``speed`` times more robot time: ``gps.delay_s`` = 0.15
    at ``--speed 4`` fused each fix 0.6 robot seconds before its epoch, which on a turn
    turns the course by ω × 0.5 s (docs/accuracy.md, "The live demo's heading"). Scaled
    stamps are robot seconds, as on the robot.
    """
    raw = os.environ.get(SPEED_ENV, "")
    if not raw:
        return 1.0
    try:
        speed = float(raw)
    except ValueError:
        raise ValueError(f"${SPEED_ENV}={raw!r}: expected a positive number") from None
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"${SPEED_ENV}={raw!r}: expected a positive number")
    return speed


SPEED = _speed_from_env()


def stamp() -> float:
    """The monotonic clock (× :data:`SPEED`) rounded to the raw log's 1 µs.

    Rounding at the stamp makes a live run and the replay of its recording see the very
    same floats (the log writes 6 decimals and reads them back exactly), so the poses
    match byte for byte.
    """
    if SPEED == 1.0:
        return round(time.monotonic(), 6)
    return round(time.monotonic() * SPEED, 6)

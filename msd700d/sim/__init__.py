"""A deterministic skid-steer robot simulator producing test logs with ground truth.

    from msd700d.sim import presets, simulate
    run = simulate(presets.nominal(seed=3))
    run.frames        # gps / odo / ctl frames as the daemon receives them
    run.truth_at(t)   # the true pose at monotonic time t

Used by ``msd700d sim``, ``tools/evaluate.py`` and the end-to-end tests.
"""

from msd700d.sim import presets
from msd700d.sim.model import (
    EncoderFault,
    GpsModel,
    OdometryModel,
    RobotModel,
    Scenario,
    Segment,
)
from msd700d.sim.output import (
    read_truth_csv,
    write_fixes_csv,
    write_log,
    write_run,
    write_truth_csv,
)
from msd700d.sim.simulate import SimRun, simulate
from msd700d.sim.truth import Truth

__all__ = [
    "EncoderFault",
    "GpsModel",
    "OdometryModel",
    "RobotModel",
    "Scenario",
    "Segment",
    "SimRun",
    "Truth",
    "presets",
    "read_truth_csv",
    "simulate",
    "write_fixes_csv",
    "write_log",
    "write_run",
    "write_truth_csv",
]

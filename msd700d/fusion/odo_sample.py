"""One canonical odometry sample, from its log line's numbers to its pose, in one call.

``msd700d replay`` runs this on each canonical ``$ODOM`` line: the decoder's
``canonical_dt`` (the sample's dt, counted as used), then the estimator's
``on_wheel_speeds``. :func:`odo_sample_py` is exactly that; ``fusion/_odofast.c`` does the
common case of the same steps compiled (the same operations on the same objects, handing
anything unusual to these methods before it changes anything), held to this byte for
byte by tests/test_odo_fast.py.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from ..messages import Pose
    from ..protocol.odom import OdomDecoder
    from .estimator import Estimator

__all__ = ["odo_sample", "odo_sample_py", "pose", "pose_py"]


def odo_sample_py(
    dec: OdomDecoder, est: Estimator, t: float, t_ms: int, v_left: float, v_right: float
) -> Pose | Literal[False] | None:
    """The pose of the sample (None before the first fix), or False, counting nothing,
    when the decoder's general path must decide (a speed beyond the limit or not finite,
    a duplicate, a counter beyond 32 bits)."""
    dt = dec.canonical_dt(t_ms, v_left, v_right)
    if dt is False:
        return False
    return est.on_wheel_speeds(t, v_left, v_right, dt)


def pose_py(est: Estimator, t: float) -> Pose:
    """The pose ``odo_sample`` gives (``Estimator._pose``); tools/stage_budget.py times it
    as the pose stage."""
    return est._pose(t)


try:  # the same compiled (fusion/_odofast.c); held to the twins by the tests
    from ._odofast import odo_sample as odo_sample
    from ._odofast import pose as pose
except ImportError:  # pragma: no cover - built wherever a C compiler is
    odo_sample = odo_sample_py
    pose = pose_py

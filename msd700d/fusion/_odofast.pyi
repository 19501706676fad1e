# Type stub for the optional compiled odometry sample (_odofast.c); the pure-Python twin
# (fusion.odo_sample.odo_sample_py) has the same signature.
from typing import Any, Literal

from msd700d.messages import Pose

def odo_sample(
    dec: Any, est: Any, t: float, t_ms: int, v_left: float, v_right: float
) -> Pose | Literal[False] | None: ...
def pose(est: Any, t: float) -> Pose: ...

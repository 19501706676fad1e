"""The pose object on the wire (UDP datagrams, ``msd700d replay --out``).

    {"t": …, "lat": …, "lon": …, "x": …, "y": …, "yaw": …, "heading": …,
     "cov": [9 numbers], "calibrated": true|false, "fix_age": seconds | null}

Keys in this order; numbers at fixed precision (t µs, lat/lon 1e-9° ≈ 0.1 mm, x/y 0.1 mm,
yaw µrad, heading 1e-4°, cov 6 significant digits, fix_age ms), so the same input gives
byte-identical output and a datagram stays near 300 bytes.
"""

from __future__ import annotations

import json
from typing import Any

from ..messages import Pose

KEYS = ("t", "lat", "lon", "x", "y", "yaw", "heading", "cov", "calibrated", "fix_age")


_FORMAT = (
    '{"t": %.6f, "lat": %.9f, "lon": %.9f, "x": %.4f, "y": %.4f, "yaw": %.6f, '
    '"heading": %.4f, "cov": [%.6g, %.6g, %.6g, %.6g, %.6g, %.6g, %.6g, %.6g, %.6g], '
    '"calibrated": %s, "fix_age": %s}'
)
_FORMAT_LINE = _FORMAT + "\n"


def encode_pose_py(p: Pose, newline: bool = False) -> bytes:
    """The pose object; with ``newline`` the line of a JSON-lines file (one format call)."""
    fix_age = "null" if p.fix_age is None else "%.3f" % p.fix_age  # noqa: UP031
    # One %-format call: this runs once per odometry sample.
    return (
        (_FORMAT_LINE if newline else _FORMAT)
        % (
            p.t,
            p.lat,
            p.lon,
            p.x,
            p.y,
            p.yaw,
            p.heading,
            *p.cov,
            "true" if p.calibrated else "false",
            fix_age,
        )
    ).encode()


try:  # the same in C (protocol/_fastcodec.c), held byte for byte to this one by the tests
    from ._fastcodec import encode_pose as encode_pose
except ImportError:  # pragma: no cover - built wherever a C compiler is
    encode_pose = encode_pose_py


def decode_pose(data: bytes | str) -> dict[str, Any]:
    """Parse a pose object (for consumers and tests); checks the keys."""
    obj = json.loads(data)
    if not isinstance(obj, dict) or tuple(obj) != KEYS:
        raise ValueError(f"not a pose object: keys {list(obj) if isinstance(obj, dict) else obj}")
    return obj

"""The control protocol: one JSON object per line, request → reply.

Requests::

    {"cmd": "status"}
    {"cmd": "calibrate", "step": "a" | "move" | "b" | "finish" | "abort"}
    {"cmd": "set_heading", "deg": <number, clockwise from true north>}
    {"cmd": "reset"}

Replies are ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``. Parsing is pure and
total: any bytes give either a normalised request or an error message, never an exception.
The normalised request is what the raw log's ``ctl`` stream records, so replay sees
exactly what the live estimator saw.
"""

from __future__ import annotations

import json
import math
from typing import Any

from msd700d.messages import Command, Message
from msd700d.protocol.tally import Tally

MAX_LINE = 64 * 1024
CAL_STEPS = ("a", "move", "b", "finish", "abort", "auto")
# Commands that change the robot's idea of where it is: recorded and replayed.
STATE_COMMANDS = ("calibrate", "set_heading", "reset")
COMMANDS = ("status", *STATE_COMMANDS)


class RequestError(ValueError):
    """The request is malformed; the message is the reply's ``error``."""


def parse_request(line: bytes) -> dict[str, Any]:
    """A validated, normalised request (keys in a fixed order), or RequestError."""
    if len(line) > MAX_LINE:
        raise RequestError(f"request longer than {MAX_LINE} bytes")
    try:
        obj = json.loads(line)
    except (ValueError, RecursionError):
        raise RequestError("request is not valid JSON") from None
    if not isinstance(obj, dict):
        raise RequestError('request must be a JSON object such as {"cmd": "status"}')
    cmd = obj.get("cmd")
    if not isinstance(cmd, str):
        raise RequestError('missing "cmd" (a string)')
    if cmd not in COMMANDS:
        raise RequestError(f"unknown cmd {_short(cmd)!r}; known: {', '.join(COMMANDS)}")
    allowed = {"status": set(), "reset": set(), "calibrate": {"step"}, "set_heading": {"deg"}}
    extra = sorted(set(obj) - {"cmd"} - allowed[cmd])
    if extra:
        raise RequestError(f"unexpected field {_short(extra[0])!r} for cmd {cmd!r}")
    if cmd == "calibrate":
        step = obj.get("step")
        if step not in CAL_STEPS:
            raise RequestError(f'"step" must be one of {", ".join(CAL_STEPS)}')
        return {"cmd": cmd, "step": step}
    if cmd == "set_heading":
        deg = obj.get("deg")
        if isinstance(deg, bool) or not isinstance(deg, int | float):
            raise RequestError('"deg" must be a number (degrees clockwise from north)')
        # A JSON integer can have any number of digits: float() of a huge one overflows.
        if isinstance(deg, int) and abs(deg) > 1_000_000:
            raise RequestError('"deg" must be a finite number of degrees')
        deg = float(deg)
        if not math.isfinite(deg) or abs(deg) > 1e6:
            raise RequestError('"deg" must be a finite number of degrees')
        return {"cmd": cmd, "deg": deg}
    return {"cmd": cmd}


def encode(obj: dict[str, Any]) -> bytes:
    """A request or reply as one JSON line (no terminator); stable key order as given."""
    return json.dumps(obj, separators=(", ", ": "), allow_nan=False).encode()


def _short(s: str) -> str:
    return s if len(s) <= 40 else s[:37] + "..."


class ControlDecoder:
    """``ctl`` frames (recorded control requests) → :class:`Command`."""

    def __init__(self) -> None:
        self.tally = Tally()

    def decode(self, t: float, payload: bytes) -> list[Message]:
        try:
            body = parse_request(payload)
        except RequestError as e:
            self.tally.rejected(str(e).split(":")[0][:40])
            return []
        self.tally.used()
        return [Command(t, body)]

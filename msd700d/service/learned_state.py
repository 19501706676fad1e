"""What the filter learnt about the robot, kept across restarts (``filter.learned_state_file``).

The yaw-rate scale (how much less a skid-steer turns than its wheels say: the effective
track) is a property of the robot and its ground, learnt online from GPS only after the
first turns. Without it a restarted daemon starts from ``filter.yaw_rate_scale`` again and
the first spin after a restart turns the heading by the whole skid error (measured on the
simulator's 1.5× skid: 55° off for ~2 s until the course catches it). So the daemon saves
the learnt scales now and then and at exit, and starts from them.

The file is JSON, written atomically (a temporary file in the same directory, fsync'd,
renamed over the old one), 0644::

    {"msd700d_learned": 1, "wheel_base_m": 0.325, "yaw_rate_scale": 0.667,
     "yaw_rate_scale_sigma": 0.012, "speed_scale": 1.0, "speed_scale_sigma": 0.0,
     "wheel_asymmetry": 0.0183, "wheel_asymmetry_sigma": 0.0011,
     "gps_white_share": 0.31, "gps_wander_share": 0.74, "gps_wander_tau_s": 41.2,
     "saved_utc": "2026-12-13T16:20:00Z"}

The left/right wheel asymmetry was added later: a file without it is still read (the
asymmetry then starts from the config). The ``gps_*`` fields are the receiver's learnt
error model (``fusion.receiver_model``: white and wander shares of the fix variance, the
wander's time constant), present once it is learnt; a file without them starts the
receiver model from the config. A file for another wheel base (the robot's geometry
changed), of an unknown version, or with values outside the filter's physical ranges is
refused with the reason; the daemon logs it and starts from the config. No clock is read
here: the caller passes the time.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path
from typing import Any

from ..fusion.augmented import ASYM_MAX, C_RANGE, K_RANGE
from .durable import fsync_dir

VERSION = 1
FIELDS = ("yaw_rate_scale", "yaw_rate_scale_sigma", "speed_scale", "speed_scale_sigma")
OPTIONAL = ("wheel_asymmetry", "wheel_asymmetry_sigma")
# The receiver's learnt error model (fusion.receiver_model): present once it is learnt.
# They describe the receiver, not the robot's geometry, but live here so one file says
# what the daemon has learnt; a file without them is still version 1.
RECEIVER_FIELDS = ("gps_white_share", "gps_wander_share", "gps_wander_tau_s")


class LearnedStateError(ValueError):
    """The file cannot be used; the message says why."""


def resolve(setting: str, environ: dict[str, str] | None = None) -> Path | None:
    """The file for a ``filter.learned_state_file`` setting: "" → none; "auto" → the
    systemd StateDirectory's ``learned.json`` when run as the service (STATE_DIRECTORY
    set), else none; anything else is the path."""
    env = os.environ if environ is None else environ
    if not setting:
        return None
    if setting == "auto":
        state_dir = env.get("STATE_DIRECTORY", "").split(":")[0]
        return Path(state_dir) / "learned.json" if state_dir else None
    return Path(setting)


def check(data: Any, wheel_base_m: float, asym_max: float = ASYM_MAX) -> dict[str, float]:
    """The learnt values of a parsed file, or LearnedStateError saying what is wrong.
    ``asym_max`` is the configured bound of the wheel asymmetry."""
    if not isinstance(data, dict) or data.get("msd700d_learned") != VERSION:
        raise LearnedStateError(f"not a version-{VERSION} msd700d learned-state file")
    wb = data.get("wheel_base_m")
    if not isinstance(wb, int | float) or not math.isclose(wb, wheel_base_m, rel_tol=1e-9):
        raise LearnedStateError(
            f"saved for wheel_base_m = {wb!r}, the config says {wheel_base_m!r}: the "
            "robot's geometry changed, so its learnt scales do not apply"
        )
    out: dict[str, float] = {}
    optional = OPTIONAL if all(k in data for k in OPTIONAL) else ()
    for key in FIELDS + optional:
        v = data.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise LearnedStateError(f"{key} = {v!r}: expected a finite number")
        out[key] = float(v)
    present = [k for k in RECEIVER_FIELDS if k in data]
    if present and len(present) != len(RECEIVER_FIELDS):
        missing = ", ".join(k for k in RECEIVER_FIELDS if k not in data)
        raise LearnedStateError(f"the receiver model is incomplete: {missing} missing")
    for key in present:
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            raise LearnedStateError(f"{key} = {v!r}: expected a finite number > 0")
        out[key] = float(v)
    ranges = [("yaw_rate_scale", K_RANGE), ("speed_scale", C_RANGE)]
    if optional:
        ranges.append(("wheel_asymmetry", (-asym_max, asym_max)))
    for key, (lo, hi) in ranges:
        if not lo <= out[key] <= hi:
            raise LearnedStateError(f"{key} = {out[key]!r}: expected {lo}..{hi}")
        if out[f"{key}_sigma"] < 0:
            raise LearnedStateError(f"{key}_sigma = {out[f'{key}_sigma']!r}: expected >= 0")
    return out


def load(path: Path, wheel_base_m: float, asym_max: float = ASYM_MAX) -> dict[str, float] | None:
    """The learnt values in ``path``; None if there is no file yet. Raises
    LearnedStateError (unreadable, not JSON, or refused by :func:`check`)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as e:
        raise LearnedStateError(f"cannot read {path}: {e}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise LearnedStateError(f"{path} is not JSON: {e}") from None
    return check(data, wheel_base_m, asym_max)


def save(path: Path, learned: dict[str, float], wheel_base_m: float, saved_utc: str) -> None:
    """Write ``learned`` atomically; OSError propagates (the caller logs and goes on)."""
    body: dict[str, float | int | str] = {"msd700d_learned": VERSION, "wheel_base_m": wheel_base_m}
    body |= {k: round(float(learned[k]), 6) for k in FIELDS + OPTIONAL if k in learned}
    body |= {k: round(float(learned[k]), 6) for k in RECEIVER_FIELDS if k in learned}
    body["saved_utc"] = saved_utc
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(body, f, indent=1)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)  # the new name survives a power cut


def _same(a: dict[str, float], b: dict[str, float]) -> bool:
    """Whether two learnt states differ too little to be worth a write."""
    if any((k in a) != (k in b) for k in RECEIVER_FIELDS):
        return False
    keys = [k for k in FIELDS + OPTIONAL if k in a]
    if max(abs(a[k] - b.get(k, math.inf)) for k in keys) >= 1e-3:
        return False
    # The receiver model moves in relative terms: 1 % of a share or of τ.
    return all(abs(a[k] - b[k]) < 0.01 * abs(b[k]) for k in RECEIVER_FIELDS if k in a)


class Keeper:
    """The daemon's side: load at start; save when the learnt values have changed, at
    most every ``every_s`` seconds (the caller runs :meth:`save` off its event loop), and
    at exit. Errors are kept for ``status`` and never raised."""

    def __init__(
        self, path: Path, wheel_base_m: float, every_s: float = 60.0, asym_max: float = ASYM_MAX
    ) -> None:
        self.path = path
        self.wheel_base_m = wheel_base_m
        self.asym_max = asym_max
        self.every_s = every_s
        self.loaded: dict[str, float] | None = None
        self.saves = 0
        self.error: str | None = None
        self._saved: dict[str, float] | None = None
        self._last_t = -math.inf
        self._busy = False

    def load(self) -> dict[str, float] | None:
        try:
            self.loaded = load(self.path, self.wheel_base_m, self.asym_max)
        except LearnedStateError as e:
            self.error = str(e)
            return None
        self._saved = self.loaded
        return self.loaded

    def due(self, learned: dict[str, float] | None, now: float) -> bool:
        """Whether ``learned`` (at monotonic time ``now``) should be saved now; marks the
        save as started (the caller then calls :meth:`save`)."""
        if learned is None or self._busy or now - self._last_t < self.every_s:
            return False
        old = self._saved
        if old is not None and _same(learned, old):
            return False
        self._busy = True
        self._last_t = now
        return True

    def save(self, learned: dict[str, float], saved_utc: str) -> None:
        try:
            save(self.path, learned, self.wheel_base_m, saved_utc)
        except OSError as e:
            self.error = f"cannot write {self.path}: {e}"
        else:
            self._saved = dict(learned)
            self.saves += 1
            self.error = None
        finally:
            self._busy = False

    def status(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "loaded": self.loaded,
            "saves": self.saves,
            "error": self.error,
        }

"""The config keys a tune may change, the space it searches them in, and how a point of
that space becomes a config.

Every tunable key gets a transform to an unbounded-looking scale and bounds on it: a log
scale for positive scales (a factor of 2 is the same step at 0.001 and at 1), a logit
for a share in (0, 1), plain for signed quantities. The optimiser sees each key mapped
to [0, 1] between its bounds in that scale, so one step size fits all keys.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from ..config import Config, ConfigError, from_dict, iter_keys

Scale = Literal["log", "logit", "linear"]


@dataclass(frozen=True)
class TunableKey:
    name: str
    scale: Scale
    lo: float
    hi: float
    why: str

    def forward(self, v: float) -> float:
        if self.scale == "log":
            return math.log(v)
        if self.scale == "logit":
            return math.log(v / (1.0 - v))
        return v

    def inverse(self, u: float) -> float:
        if self.scale == "log":
            return math.exp(u)
        if self.scale == "logit":
            return 1.0 / (1.0 + math.exp(-u))
        return u

    def to_unit(self, v: float) -> float:
        """The value's place between the bounds in the key's scale (0 … 1)."""
        v = min(max(v, self.lo), self.hi)
        a, b = self.forward(self.lo), self.forward(self.hi)
        return (self.forward(v) - a) / (b - a)

    def from_unit(self, u: float) -> float:
        u = min(max(u, 0.0), 1.0)
        a, b = self.forward(self.lo), self.forward(self.hi)
        return round_sig(self.inverse(a + u * (b - a)))


def round_sig(v: float, digits: int = 4) -> float:
    """``v`` to a few significant digits: a config value, not a float's last bits."""
    if v == 0.0 or not math.isfinite(v):
        return v
    return float(f"{v:.{digits}g}")


# The keys that set how much the filter believes each sensor, with the range a real
# robot and receiver can plausibly need (wider than any default, narrower than nonsense:
# the research document warns that sigmas far too large let the filter diverge).
TUNABLE: dict[str, TunableKey] = {
    k.name: k
    for k in (
        TunableKey("noise.after.wheel_sigma_mps", "log", 1e-4, 0.5, "wheel speed noise"),
        TunableKey("noise.after.wheel_sigma_frac", "log", 1e-4, 0.5, "wheel speed noise ∝ v"),
        TunableKey("noise.after.yaw_rate_density", "log", 1e-9, 1e-2, "heading random walk"),
        TunableKey("noise.after.yaw_rate_frac", "log", 1e-3, 1.0, "skid noise in turns"),
        TunableKey("noise.after.gps_sigma_m", "log", 0.05, 20.0, "fix sigma without GST/HDOP"),
        TunableKey("gps.uere_m", "log", 0.1, 20.0, "fix sigma per unit HDOP"),
        TunableKey("gps.sigma_floor_m", "log", 0.02, 5.0, "smallest fix sigma"),
        TunableKey("gps.bias_fraction", "logit", 0.02, 0.995, "wander share of the fix error"),
        TunableKey("gps.bias_tau_s", "log", 2.0, 2000.0, "wander correlation time"),
        TunableKey("gps.delay_s", "linear", 0.0, 1.0, "fix latency"),
        TunableKey("filter.yaw_rate_scale", "log", 0.3, 1.5, "start of the skid factor"),
        TunableKey("filter.yaw_rate_scale_sigma", "log", 1e-3, 1.0, "prior sigma of the skid"),
        TunableKey("filter.yaw_rate_scale_density", "log", 1e-12, 1e-3, "skid random walk"),
        TunableKey("filter.speed_scale_sigma", "log", 1e-3, 0.3, "prior sigma of the scale"),
        TunableKey("filter.speed_scale_density", "log", 1e-12, 1e-4, "speed scale random walk"),
        TunableKey("noise.before.wheel_sigma_mps", "log", 1e-4, 1.0, "wheel noise (uncal.)"),
        TunableKey("noise.before.wheel_sigma_frac", "log", 1e-4, 1.0, "wheel noise ∝ v (uncal.)"),
        TunableKey("noise.before.yaw_rate_density", "log", 1e-9, 1.0, "heading walk (uncal.)"),
        TunableKey("noise.before.yaw_rate_frac", "log", 1e-3, 2.0, "skid noise (uncal.)"),
        TunableKey("noise.before.gps_sigma_m", "log", 0.05, 20.0, "fix sigma (uncal.)"),
    )
}

# Searched when --keys is not given. The fix sigma's source in the log decides which of
# the GPS sigma keys does anything (GST makes both uere_m and gps_sigma_m inert).
DEFAULT_KEYS = (
    "noise.after.wheel_sigma_mps",
    "noise.after.wheel_sigma_frac",
    "noise.after.yaw_rate_density",
    "noise.after.yaw_rate_frac",
    "gps.bias_fraction",
    "gps.bias_tau_s",
    "gps.sigma_floor_m",
    "filter.yaw_rate_scale_sigma",
    "filter.speed_scale_sigma",
)
SIGMA_SOURCE_KEY = {"hdop": "gps.uere_m", "config": "noise.after.gps_sigma_m", "gst": None}


class TuneKeyError(ConfigError):
    """A requested key does not exist or cannot be tuned."""


def resolve_keys(requested: Sequence[str]) -> list[TunableKey]:
    """The tunable keys named in ``requested`` (dotted names), in that order."""
    known = {name for name, _ in iter_keys()}
    out: list[TunableKey] = []
    for name in requested:
        name = name.strip()
        if not name:
            continue
        if name not in known:
            raise TuneKeyError(f"unknown config key {name!r} (msd700d default-config lists them)")
        if name not in TUNABLE:
            raise TuneKeyError(
                f"config key {name!r} is not tunable; tunable keys: {', '.join(TUNABLE)}"
            )
        if TUNABLE[name] not in out:
            out.append(TUNABLE[name])
    if not out:
        raise TuneKeyError("no keys to tune")
    return out


def default_keys(sigma_sources: Iterable[str]) -> list[TunableKey]:
    """The default keys, plus the GPS sigma key the log's fixes actually use."""
    names = list(DEFAULT_KEYS)
    for src in sigma_sources:
        extra = SIGMA_SOURCE_KEY.get(src)
        if extra and extra not in names:
            names.append(extra)
    return [TUNABLE[n] for n in names]


def get_value(cfg: Config, name: str) -> Any:
    node: Any = cfg
    for part in name.split("."):
        node = getattr(node, part)
    return node


def with_values(cfg: Config, values: dict[str, float]) -> Config:
    """``cfg`` with the dotted keys in ``values`` replaced, validated as a file would be."""
    data: dict[str, Any] = {}
    for name, v in values.items():
        *path, key = name.split(".")
        node = data
        for part in path:
            node = node.setdefault(part, {})
        node[key] = v
    # from_dict validates the values exactly as a file's would be (checks included);
    # the rest of the config comes from cfg, not from the defaults.
    checked = from_dict(data)
    merged: Config = _merge(cfg, checked, data)
    return merged


def _merge(base: Any, new: Any, data: dict[str, Any]) -> Any:
    changes = {}
    for name, sub in data.items():
        if isinstance(sub, dict):
            changes[name] = _merge(getattr(base, name), getattr(new, name), sub)
        else:
            changes[name] = getattr(new, name)
    return dataclasses.replace(base, **changes)

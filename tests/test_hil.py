"""The HIL harness writes configs the daemon accepts, nested tables included."""

import os
import subprocess
import sys

from msd700d import config
from msd700d.sim.hil import write_config
from msd700d.transport.clock import SPEED_ENV


def test_write_config_nested_tables(tmp_path):
    p = tmp_path / "c.toml"
    write_config(
        p,
        {
            "noise": {"after": {"gps_sigma_m": 3.0}, "before": {"gps_sigma_m": 1.0}},
            "gps": {"device": "dev/gps", "baud": "auto"},
            "output": {"udp": ["127.0.0.1:9"]},
        },
    )
    cfg = config.load(p)
    assert cfg.noise.after.gps_sigma_m == 3.0 and cfg.noise.before.gps_sigma_m == 1.0
    assert cfg.gps.baud == "auto" and cfg.gps.device == str(tmp_path / "dev" / "gps")
    assert cfg.output.udp == ["127.0.0.1:9"]


def _stamp_between(env_value: str | None) -> subprocess.CompletedProcess[str]:
    """A stamp read between two monotonic reads, in a fresh interpreter with the clock's
    environment variable set (the clock reads it once, at import)."""
    env = {k: v for k, v in os.environ.items() if k != SPEED_ENV}
    if env_value is not None:
        env[SPEED_ENV] = env_value
    code = (
        "import time\n"
        "from msd700d.transport.clock import stamp\n"
        "a = time.monotonic(); s = stamp(); b = time.monotonic()\n"
        "print(repr(a), repr(s), repr(b))\n"
    )
    return subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=30
    )


def test_clock_speed_scales_the_stamps_and_rejects_nonsense():
    for value, speed in ((None, 1.0), ("8", 8.0), ("0.5", 0.5)):
        r = _stamp_between(value)
        assert r.returncode == 0, r.stderr
        a, s, b = map(float, r.stdout.split())
        # The stamp is the monotonic clock × speed at a moment between a and b, rounded
        # to 1 µs (whatever the machine's load, the bracket holds).
        assert a * speed - 1e-6 <= s <= b * speed + 1e-6, (value, a, s, b)
    for bad in ("0", "-2", "fast", "nan"):
        r = _stamp_between(bad)
        assert r.returncode != 0 and SPEED_ENV in r.stderr, (bad, r.stderr[-300:])

"""The filter's model is written once, in tools/derive_ekf.py: the generated code both
cores run must be exactly what the derivation prints today."""

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("sympy")

ROOT = Path(__file__).resolve().parents[1]
FUSION = ROOT / "msd700d" / "fusion"


def test_the_committed_generated_code_is_what_the_derivation_prints(tmp_path):
    subprocess.run(
        [sys.executable, str(ROOT / "tools" / "derive_ekf.py"), "--out", str(tmp_path)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    for name in ("_ekf_generated.h", "_generated.py"):
        fresh = (tmp_path / name).read_text(encoding="utf-8")
        committed = (FUSION / name).read_text(encoding="utf-8")
        assert fresh == committed, (
            f"msd700d/fusion/{name} differs from tools/derive_ekf.py's output: run "
            "`python tools/derive_ekf.py` and rebuild the extension (`pip install -e .`)"
        )


def test_the_generated_code_never_divides_by_the_yaw_rate():
    """The straight line (ω = 0) is the arc's own case: the only divisions in the
    generated expressions are by parameters (dt, τ, L2) or inside the guarded helpers."""
    import re

    body = (FUSION / "_ekf_generated.h").read_text(encoding="utf-8")
    body = re.sub(r"/\*.*?\*/", "", body[body.index("static inline void") :], flags=re.S)
    for m in re.finditer(r"/\s*\(?([A-Za-z_][A-Za-z0-9_]*)", body):
        assert m.group(1) in {"tau_b", "dt", "l2"}, body[m.start() - 60 : m.end() + 20]


def test_the_scalar_yaw_rate_variance_is_bitwise_the_covariances_third():
    """The estimator reads var_w from ``wheel_yaw_rate_var`` each odometry sample instead
    of the whole input covariance: the same expression, so the same bits (a replay stays
    byte-identical)."""
    import random

    from msd700d.fusion._generated import wheel_input_covariance, wheel_yaw_rate_var

    rng = random.Random(7)
    for _ in range(2000):
        args = (
            rng.uniform(-2.0, 2.0),
            rng.choice([0.0, rng.uniform(-2.0, 2.0)]),
            rng.choice([0.01, 0.02, rng.uniform(1e-3, 0.5)]),
            rng.uniform(0.2, 0.6),
            rng.uniform(0.0, 0.05),
            rng.uniform(0.0, 0.1),
            rng.uniform(0.0, 1e-3),
            rng.uniform(0.0, 0.3),
        )
        assert wheel_yaw_rate_var(*args) == wheel_input_covariance(*args)[2], args

"""The systemd unit verifies and is hardened (exposure ≤ 1.5; gpsd's stock unit: 9.6)."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "msd700d.service"

needs_systemd = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed"
)


def test_unit_has_the_required_settings():
    text = UNIT.read_text()
    for setting in (
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "User=msd700d",
        "SupplementaryGroups=dialout",
        "RuntimeDirectory=msd700d",
        "StateDirectory=msd700d",
        "ConfigurationDirectory=msd700d",
    ):
        assert setting in text, setting


@needs_systemd
def test_unit_verifies(tmp_path):
    # verify checks that ExecStart exists: point it at a binary this machine has.
    unit = tmp_path / "msd700d.service"
    unit.write_text(UNIT.read_text().replace("/opt/msd700d/venv/bin/msd700d", "/bin/true"))
    r = subprocess.run(
        ["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr


@needs_systemd
def test_security_exposure_at_most_1_5():
    r = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", str(UNIT)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    m = re.search(r"Overall exposure level for msd700d.service: ([0-9.]+)", r.stdout)
    assert m, r.stdout[-500:] + r.stderr
    assert float(m.group(1)) <= 1.5


def test_install_script_parses():
    r = subprocess.run(
        ["bash", "-n", str(ROOT / "tools" / "install-pi.sh")], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr

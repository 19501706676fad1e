"""The HIL harness writes configs the daemon accepts, nested tables included."""

from msd700d import config
from msd700d.sim.hil import write_config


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

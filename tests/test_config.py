"""Config loading: defaults, validation messages, the documented file."""

from pathlib import Path

import pytest

from msd700d import config as cfgmod
from msd700d.commands.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_defaults_without_a_file():
    cfg = cfgmod.load(None)
    assert cfg.robot.wheel_base_m == 0.325
    assert cfg.robot.gps_offset_m == 0.0
    assert cfg.datum.lat is None
    assert cfg.noise.before.gps_sigma_m < cfg.noise.after.gps_sigma_m


def test_documented_config_file_is_the_rendered_defaults():
    text = (ROOT / "config" / "msd700d.toml").read_text()
    assert text == cfgmod.render_toml(), "regenerate with: msd700d default-config"
    assert cfgmod.from_dict(__import__("tomllib").loads(text)) == cfgmod.Config()


def test_configuration_reference_is_current_and_covers_every_key():
    text = (ROOT / "docs" / "configuration.md").read_text()
    assert text == cfgmod.render_markdown(), "regenerate: msd700d default-config --markdown"
    toml_keys = set()
    section = ""
    for line in (ROOT / "config" / "msd700d.toml").read_text().splitlines():
        if line.startswith("["):
            section = line.strip("[]")
        elif line and not line.startswith("#"):
            toml_keys.add(f"{section}.{line.split(' = ')[0]}")
        elif line.startswith("# ") and " =   (absent" in line:
            toml_keys.add(f"{section}.{line[2:].split(' =')[0]}")
    declared = {name for name, _ in cfgmod.iter_keys()}
    assert toml_keys == declared
    for name in declared:
        section, _, key = name.rpartition(".")
        assert f"## [{section}]" in text and f"| `{key}` |" in text, name


def test_every_key_has_a_doc():
    for name, f in cfgmod.iter_keys():
        assert f.metadata.get("doc"), name


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"gps": {"baud": "fast"}}, 'gps.baud = "fast": expected an integer or "auto"'),
        ({"gps": {"baud": -3}}, "gps.baud = -3: expected a baud rate"),
        ({"robot": {"wheel_bas_m": 0.3}}, "unknown key 'robot.wheel_bas_m' in [robot]"),
        ({"robots": {}}, "unknown key 'robots' in the top level"),
        ({"robot": {"wheel_base_m": 0}}, "robot.wheel_base_m = 0: expected a number > 0"),
        (
            {"heading_watch": {"rtk_retrust_s": -1.0}},
            "heading_watch.rtk_retrust_s = -1.0: expected a number >= 0",
        ),
        (
            {"heading_aiding": {"rtk_float_course_sigma_mps": 0.0}},
            "heading_aiding.rtk_float_course_sigma_mps = 0.0: expected a number > 0",
        ),
        ({"robot": {"wheel_base_m": "0.3"}}, 'robot.wheel_base_m = "0.3": expected a finite'),
        ({"output": {"udp": "127.0.0.1:9"}}, 'output.udp = "127.0.0.1:9": expected a list'),
        ({"output": {"udp": ["nohost"]}}, "bad item 'nohost'"),
        ({"datum": {"lat": 95.0, "lon": 1.0}}, "datum.lat = 95.0: expected a latitude"),
        ({"datum": {"lat": 5.0}}, "datum.lon is missing"),
        ({"filter": {"process_noise": "x"}}, 'expected one of "wheel", "document"'),
        ({"bandpass": {"low_rad_s": 3.0}}, "bandpass.low_rad_s = 3.0 must be below"),
        ({"noise": {"after": {"gps_sigma_m": True}}}, "noise.after.gps_sigma_m = True"),
        ({"gps": {"require_checksum": 1}}, "gps.require_checksum = 1: expected true or false"),
        ({"robot": 3}, "[robot] must be a table"),
        ({"record": {"max_bytes": 100}}, "record.max_bytes = 100: expected at least 4096"),
    ],
)
def test_errors_name_key_value_and_expectation(data, message):
    with pytest.raises(cfgmod.ConfigError) as e:
        cfgmod.from_dict(data)
    assert message in str(e.value)


def test_partial_noise_set_keeps_the_sets_own_defaults():
    cfg = cfgmod.from_dict({"noise": {"before": {"gps_sigma_m": 2.0}}})
    assert cfg.noise.before.gps_sigma_m == 2.0
    assert cfg.noise.before.wheel_sigma_mps == cfgmod.Config().noise.before.wheel_sigma_mps


def test_relative_paths_resolve_against_the_config_folder(tmp_path):
    p = tmp_path / "sub" / "c.toml"
    p.parent.mkdir()
    p.write_text(
        '[gps]\ndevice = "dev/gps"\n[record]\ndir = "logs"\n[odometry]\ndevice = "/dev/x"\n'
    )
    cfg = cfgmod.load(p)
    assert cfg.gps.device == str(p.parent / "dev" / "gps")
    assert cfg.record.dir == str(p.parent / "logs")
    assert cfg.odometry.device == "/dev/x"


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[gps\n")
    with pytest.raises(cfgmod.ConfigError, match="not valid TOML"):
        cfgmod.load(bad)
    with pytest.raises(cfgmod.ConfigError, match="cannot read config file"):
        cfgmod.load(tmp_path / "nope.toml")


def test_check_config_cli(tmp_path, capsys):
    good = tmp_path / "good.toml"
    good.write_text("[robot]\ngps_offset_m = 0.35\n")
    assert main(["check-config", str(good)]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot]\ngps_offset = 0.35\n")
    assert main(["check-config", str(bad)]) == 2
    assert "unknown key 'robot.gps_offset'" in capsys.readouterr().err


def test_uvloop_event_loop_needs_uvloop(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "uvloop" else real(name, *a)
    )
    with pytest.raises(
        cfgmod.ConfigError, match=r"daemon\.event_loop = \"uvloop\": .*msd700d\[uvloop\]"
    ):
        cfgmod.from_dict({"daemon": {"event_loop": "uvloop"}})
    assert cfgmod.from_dict({"daemon": {"event_loop": "asyncio"}}).daemon.event_loop == "asyncio"

"""``msd700d tune``: the command on short simulated logs, and its pure parts."""

from __future__ import annotations

import importlib.util
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from msd700d import config
from msd700d.commands import cli
from msd700d.commands.tune import read_log
from msd700d.sim import presets, simulate, write_log
from msd700d.tuning import objective, wander
from msd700d.tuning.cmaes import CmaEs, clip
from msd700d.tuning.keys import TUNABLE, TuneKeyError, resolve_keys, with_values
from msd700d.tuning.toml_edit import TomlEditError, set_keys

BAD_BASE = """\
# The robot's config (a deliberately bad receiver model).
[datum]
lat = -6.8915
lon = 107.6107
alt = 768.0

[gps]
# from the datasheet, wrongly
uere_m = 12.0  # far too pessimistic
bias_fraction = 0.1

[noise.after]
wheel_sigma_mps = 0.003
"""


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = simulate(presets.nominal(seed=7, duration_s=150.0))
    path = tmp_path_factory.mktemp("tune") / "short.log"
    write_log(run, path)
    return path


def _frames_log(tmp_path: Path, src: Path, keep: str, name: str) -> Path:
    """A copy of ``src`` with only the lines of stream ``keep`` (and the header)."""
    lines = src.read_bytes().splitlines(keepends=True)
    out = tmp_path / name
    out.write_bytes(
        b"".join(ln for ln in lines if ln.startswith(b"#") or f" {keep} ".encode() in ln)
    )
    return out


def _tune(
    tmp_path: Path, log: Path | list[Path], *extra: str, base: str = BAD_BASE
) -> tuple[int, Path]:
    cfg = tmp_path / "base.toml"
    cfg.write_text(base)
    out = tmp_path / "tuned.toml"
    logs = [str(p) for p in (log if isinstance(log, list) else [log])]
    rc = cli.main(["tune", *logs, "--config", str(cfg), "--out", str(out), "-q", *extra])
    return rc, out


def test_tune_improves_a_bad_base_and_writes_a_config_check_config_accepts(
    tmp_path: Path, sim_log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    png = tmp_path / "objective.png"
    plot = ["--plot", str(png)] if importlib.util.find_spec("matplotlib") else []
    rc, out = _tune(
        tmp_path,
        [sim_log, sim_log],  # several logs of one robot: scored together
        "--keys",
        "gps.uere_m,gps.bias_fraction,noise.after.yaw_rate_frac",
        "--max-evals",
        "40",
        "--jobs",
        "2",
        *plot,
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    report = captured.out
    assert "objective (NLL per fix)" in report and "mean NIS" in report
    assert "3 keys on 2 log(s)" in captured.err
    assert not plot or png.stat().st_size > 10_000
    text = out.read_text()
    # BASE's comments and layout are kept; the changed lines say what changed.
    assert text.startswith("# The robot's config (a deliberately bad receiver model).\n")
    assert "# from the datasheet, wrongly\n" in text
    assert "# tuned: 12.0 → " in text and "far too pessimistic" in text
    assert "yaw_rate_frac = " in text.split("[noise.after]")[1]  # inserted in its table
    data = tomllib.loads(text)
    assert data["datum"]["lat"] == -6.8915
    assert cli.main(["check-config", str(out)]) == 0

    base_cfg = config.load(tmp_path / "base.toml")
    decoded = read_log(str(sim_log), base_cfg)
    before = objective.score(decoded, base_cfg, "innovations")
    after = objective.score(decoded, config.load(out), "innovations")
    assert after.value < before.value - 0.1
    assert data["gps"]["uere_m"] < 12.0


def test_an_unknown_key_is_refused_before_any_log_is_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, _ = _tune(tmp_path, tmp_path / "missing.log", "--keys", "gps.uere_m,gps.no_such_key")
    assert rc == 2
    err = capsys.readouterr().err
    assert "gps.no_such_key" in err and "missing.log" not in err
    rc, _ = _tune(tmp_path, tmp_path / "missing.log", "--keys", "robot.wheel_base_m")
    assert rc == 2
    assert "not tunable" in capsys.readouterr().err


@pytest.mark.parametrize(("keep", "missing"), [("odo", "no GPS fixes"), ("gps", "no odometry")])
def test_a_log_missing_a_sensor_is_refused_in_one_line(
    tmp_path: Path, sim_log: Path, keep: str, missing: str, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _frames_log(tmp_path, sim_log, keep, f"only-{keep}.log")
    rc, out = _tune(tmp_path, log)
    assert rc == 2
    err = capsys.readouterr().err
    assert missing in err and err.count("\n") == 1
    assert not out.exists()


def test_a_short_log_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # 25 s: the courses (fused as soon as their epoch is complete) calibrate the heading
    # by its sigma ~19 s in, and 40 s left enough fixes after it to tune on.
    run = simulate(presets.nominal(seed=3, duration_s=25.0))
    log = tmp_path / "short.log"
    write_log(run, log)
    rc, _ = _tune(tmp_path, log)
    assert rc == 2
    err = capsys.readouterr().err
    assert "too short" in err and err.count("\n") == 1


def test_objective_is_deterministic_and_prefers_the_true_white_noise(sim_log: Path) -> None:
    base = config.from_dict({"datum": {"lat": -6.8915, "lon": 107.6107, "alt": 768.0}})
    d = read_log(str(sim_log), base)
    a = objective.score(d, base, "holdout")
    b = objective.score(d, base, "holdout")
    assert a == b and a.scored > 0
    wild = with_values(base, {"gps.uere_m": 15.0})
    assert objective.score(d, wild, "innovations").value > objective.score(d, base).value


# -- the pure parts ----------------------------------------------------------------------------


def test_set_keys_keeps_layout_inserts_and_creates_tables() -> None:
    text = set_keys(
        BAD_BASE,
        {
            "gps.uere_m": (12.0, 2.5),
            "gps.bias_tau_s": (30.0, 95.0),
            "filter.speed_scale_sigma": (0.04, 0.01),
        },
    )
    lines = text.splitlines()
    assert "uere_m = 2.5  # tuned: 12.0 → 2.5; far too pessimistic" in lines
    gps = text.split("[gps]")[1].split("[noise.after]")[0]
    assert "bias_tau_s = 95.0  # tuned: 30.0 → 95.0" in gps
    assert text.rstrip().endswith("[filter]\nspeed_scale_sigma = 0.01  # tuned: 0.04 → 0.01")
    assert tomllib.loads(text)["gps"] == {"uere_m": 2.5, "bias_fraction": 0.1, "bias_tau_s": 95.0}
    # Everything not tuned is byte for byte what it was.
    untouched = [ln for ln in BAD_BASE.splitlines() if "uere_m" not in ln]
    assert all(ln in lines for ln in untouched)


def test_set_keys_refuses_a_key_it_cannot_place() -> None:
    with pytest.raises(TomlEditError, match=r"noise\.after\.wheel_sigma_mps"):
        set_keys(
            "[noise]\nafter.wheel_sigma_mps = 0.1\n", {"noise.after.wheel_sigma_mps": (0.1, 0.2)}
        )


def test_keys_resolve_and_map_to_the_unit_box_and_back() -> None:
    with pytest.raises(TuneKeyError, match=r"unknown config key 'gps\.nope'"):
        resolve_keys(["gps.nope"])
    for key in TUNABLE.values():
        mid = key.from_unit(0.5)
        assert key.lo <= mid <= key.hi
        assert key.to_unit(mid) == pytest.approx(0.5, abs=1e-3)
    with pytest.raises(config.ConfigError):
        with_values(config.Config(), {"gps.bias_fraction": 1.5})


def test_cmaes_minimises_a_skewed_quadratic() -> None:
    target = np.array([0.2, 0.7, 0.4])
    es = CmaEs(np.full(3, 0.5), sigma=0.2, seed=1)
    for _ in range(60):
        xs = es.ask()
        es.tell([float(np.sum((np.array([1, 10, 100]) * (clip(x) - target)) ** 2)) for x in xs])
    assert es.best_x is not None
    assert np.allclose(es.best_x, target, atol=0.02)


def test_the_ridge_keeps_white_noise_and_diffusion() -> None:
    v = {"gps.uere_m": 1.2, "gps.bias_fraction": 0.9, "gps.bias_tau_s": 20.0}
    w = wander.ridge(v, "gps.uere_m", 120.0)
    assert w is not None

    def white(x: dict[str, float]) -> float:
        return (1 - x["gps.bias_fraction"]) * x["gps.uere_m"] ** 2

    def diffusion(x: dict[str, float]) -> float:
        return x["gps.bias_fraction"] * x["gps.uere_m"] ** 2 / x["gps.bias_tau_s"]

    assert white(w) == pytest.approx(white(v), rel=1e-3)
    assert diffusion(w) == pytest.approx(diffusion(v), rel=1e-3)
    assert wander.ridge(v, "gps.uere_m", 1e6) is None  # beyond the key's bounds


def test_profile_median_is_the_peak_of_a_peaked_profile_and_the_middle_of_a_flat_one() -> None:
    taus = wander.tau_grid()
    peaked = [50.0 * (math.log(t) - math.log(100.0)) ** 2 for t in taus]
    assert wander.profile_median(taus, peaked) == pytest.approx(100.0, rel=0.5)
    flat = [0.0 for _ in taus]
    mid = wander.profile_median(taus, flat)
    assert taus[len(taus) // 2 - 1] <= mid <= taus[len(taus) // 2 + 1]


def test_decode_counts_what_the_log_has(sim_log: Path) -> None:
    d = read_log(str(sim_log), config.Config())
    assert d.fixes > 100 and d.odometry > 5000 and d.span_s > 140
    assert replace(objective.Holdout(), folds=2).folds == 2

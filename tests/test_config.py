"""Presets and TOML configs: every option reachable, flags override, mistakes named."""

from __future__ import annotations

import json

import pytest
from conftest import SAMPLES

from volskin_cli.config import Settings, load_settings, preset_names
from volskin_cli.errors import ConfigError
from volskin_cli.options import GammaMix


def test_presets_exist_and_load():
    assert {"default", "rubber", "organic", "isotropic", "folds"} <= set(preset_names())
    mixes = {name: load_settings(preset=name).gamma.normalised().round(3).tolist()
             for name in preset_names()}
    assert len({tuple(m) for m in mixes.values()}) == len(mixes)  # each preset looks different
    assert load_settings(preset="isotropic").gamma == GammaMix(1.0, 0.0, 0.0)


def test_config_sets_everything_and_merges_over_the_preset(tmp_path):
    config = tmp_path / "studio.toml"
    config.write_text("""
[correction]
method = "global"
direction = "axes"
metric = "uniform"
smoothing = 3
[gamma]
bulge = 2
[regions]
min_region_faces = 4
weld_tolerance = 1e-5
[input]
fps = 30
weights = "keep"
[[joints]]
match = "*Head*"
pin = true
[[joints]]
match = "j1"
merge_into = "j0"
gamma = { uniform = 1 }
""")
    settings = load_settings(preset="rubber", config=config)
    assert (settings.method, settings.direction, settings.metric, settings.smoothing) == (
        "global", "axes", "uniform", 3)
    rubber = load_settings(preset="rubber").gamma
    assert settings.gamma == GammaMix(rubber.uniform, rubber.joint, 2.0)
    assert (settings.min_region_faces, settings.weld_tolerance, settings.fps,
            settings.weights) == (4, 1e-5, 30.0, "keep")
    options = settings.region_options(("root", "root/Head", "j0", "j0/j1"))
    assert options.overrides["root/Head"].pin
    assert options.overrides["j0/j1"].merge_into == "j0"
    assert options.overrides["j0/j1"].mix == GammaMix(1.0, 0.0, 0.0)
    assert "root" not in options.overrides


@pytest.mark.parametrize("text,needle", [
    ("[correction]\nmethd = 'local'\n", "unknown key correction.methd"),
    ("[corection]\n", "unknown key corection"),
    ("[correction]\nmethod = 'best'\n", "correction.method = 'best'"),
    ("[correction]\nsmoothing = -1\n", "correction.smoothing"),
    ("[gamma]\nuniform = 'a lot'\n", "gamma.uniform"),
    ("[gamma]\nuniform = 0\njoint = 0\nbulge = 0\n", "positive sum"),
    ("[[joints]]\npin = true\n", "joints[1]: needs a match pattern"),
    ("[[joints]]\nmatch = 'x'\npinned = true\n", "unknown key joints[1].pinned"),
    ("this is = = not toml", "not valid TOML"),
])
def test_config_mistakes_name_key_and_file(text, needle, tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text(text)
    with pytest.raises(ConfigError) as error:
        load_settings(config=config)
    assert str(config) in str(error.value) and needle in str(error.value)


def test_unknown_preset():
    with pytest.raises(ConfigError, match="no such preset"):
        load_settings(preset="squishy")


def test_cli_config_error_exit_code_and_no_output(tmp_path, cli):
    config = tmp_path / "bad.toml"
    config.write_text("[gamma]\nwobble = 1\n")
    out = tmp_path / "out.usda"
    result = cli("bake", SAMPLES / "elbow.usda", out, "--config", config)
    assert result.returncode == 64
    assert result.stderr.strip().splitlines()[-1] == (
        f"volskin: error: {config}: unknown key gamma.wobble")
    assert not out.exists()


def test_flags_override_config(tmp_path, cli):
    config = tmp_path / "c.toml"
    config.write_text("[correction]\nmethod = 'global'\ndirection = 'axes'\n")
    report = tmp_path / "r.json"
    assert cli("bake", SAMPLES / "elbow.usda", tmp_path / "o.usda", "--config", config,
               "--method", "local", "--report", report, "-q").returncode == 0
    settings = json.loads(report.read_text())["settings"]
    assert settings["method"] == "local" and settings["direction"] == "axes"


def test_defaults_need_no_config():
    assert load_settings() == Settings(joints=())


@pytest.mark.parametrize("text,needle", [
    ("[regions]\nweld_tolerance = inf\n", "regions.weld_tolerance = inf"),
    ("[input]\nfps = nan\n", "input.fps = nan"),
])
def test_non_finite_values_are_refused(text, needle, tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text(text)
    with pytest.raises(ConfigError, match="must be finite") as error:
        load_settings(config=config)
    assert needle in str(error.value)


def test_merge_into_a_joint_that_does_not_exist(tmp_path, cli):
    config = tmp_path / "merge.toml"
    config.write_text('[[joints]]\nmatch = "j1"\nmerge_into = "nothing"\n')
    out = tmp_path / "out.usda"
    result = cli("bake", SAMPLES / "elbow.usda", out, "--config", config)
    assert result.returncode == 64
    assert f"{config}: merge_into = 'nothing'" in result.stderr and not out.exists()


def test_preset_names_are_names_not_paths():
    with pytest.raises(ConfigError, match="no such preset"):
        load_settings(preset="../configs/default")

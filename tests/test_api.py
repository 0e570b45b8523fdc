"""The Python API validates and coerces its inputs as the CLI does."""

from __future__ import annotations

import pytest
from conftest import SAMPLES
from pxr import Usd, UsdGeom

import volskin_cli
from volskin_cli import BakeOptions, ConfigError, Settings, UsageError, bake, load_settings


def _times(path) -> list[float]:
    stage = Usd.Stage.Open(str(path))
    return UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Arm")).GetPointsAttr().GetTimeSamples()


def test_frame_specs_str_paths_and_a_str_rig(tmp_path):
    rig, out = str(tmp_path / "elbow.rig"), str(tmp_path / "out.usda")
    volskin_cli.prepare(str(SAMPLES / "elbow.usda"), rig)
    report = bake(str(SAMPLES / "elbow.usda"), out, BakeOptions(frames="1-3,7", rig=rig))
    assert _times(out) == [1.0, 2.0, 3.0, 7.0]
    assert report.meshes[0].corrected
    assert BakeOptions(frames=[2, 1]).frames == (2.0, 1.0)  # numbers become floats
    assert volskin_cli.parse_frames("1-10x3") == (1.0, 4.0, 7.0, 10.0)
    scene = volskin_cli.read_scene(str(SAMPLES / "elbow.usda"))  # a str path, as bake takes
    assert [m.prim_path for m in scene.meshes] == ["/Character/Arm"]


@pytest.mark.parametrize("kwargs, message", [
    ({"frames": "1-x"}, "frames: cannot parse '1-x'"),
    ({"frames": "1-20", "max_frames": 5}, "20 frames exceed the limit of 5"),
    ({"frames": ["one"]}, "expected a frame spec"),
    ({"debug_colors": "rainbow"}, "debug_colors = 'rainbow': expected one of regions, gamma"),
    ({"max_frames": 0}, "max_frames = 0"),
    ({"settings": "local"}, "expected a Settings"),
])
def test_bad_bake_options_are_usage_errors(kwargs, message):
    with pytest.raises(UsageError, match=message) as caught:
        BakeOptions(**kwargs)
    assert caught.value.exit_code == 2


@pytest.mark.parametrize("kwargs, message", [
    ({"method": "fast"}, "method = 'fast': expected one of none, local, global"),
    ({"skinning": "magic"}, "skinning = 'magic': expected one of auto"),
    ({"smoothing": -1}, "smoothing = -1: must be finite and not negative"),
    ({"fps": 0.0}, "fps = 0.0: must be positive"),
    ({"weights": "fix"}, "weights = 'fix': expected one of normalize, keep"),
])
def test_bad_settings_raise_the_config_error(kwargs, message):
    with pytest.raises(ConfigError, match=message) as caught:
        Settings(**kwargs)
    assert caught.value.exit_code == 64


def test_the_cli_gives_the_same_message_for_a_config(tmp_path, cli):
    config = tmp_path / "bad.toml"
    config.write_text('[correction]\nmethod = "fast"\n')
    result = cli("bake", SAMPLES / "elbow.usda", tmp_path / "out.usda", "--config", config)
    assert result.returncode == 64
    assert "method = 'fast': expected one of none, local, global" in result.stderr


def test_load_settings_takes_a_str_path(tmp_path):
    config = tmp_path / "ok.toml"
    config.write_text("[correction]\nsmoothing = 2\n")
    assert load_settings(config=str(config)).smoothing == 2

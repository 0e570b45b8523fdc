"""``volskin bake --scheduler local:2``: chunks baked by a two-process dask LocalCluster give
the same bytes per frame as a local one-piece bake."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SAMPLES
from pxr import Sdf, Usd

pytest.importorskip("distributed")


def baked(path) -> dict:
    stage = Usd.Stage.Open(str(path))
    attr = stage.GetPrimAtPath("/Character/Arm").GetAttribute("points")
    return {t: np.array(attr.Get(t)).tobytes() for t in attr.GetTimeSamples()}


def test_local_cluster_bakes_the_same_bytes_per_frame(tmp_path, cli):
    one = tmp_path / "one.usda"
    assert cli("bake", SAMPLES / "elbow.usda", one, "--frames", "1-13,2.5", "-q").returncode == 0
    out = tmp_path / "farm" / "shot.usdc"
    out.parent.mkdir()
    result = cli("bake", SAMPLES / "elbow.usda", out, "--frames", "1-13,2.5", "--chunk", "4",
                 "--scheduler", "local:2", "-q")
    assert result.returncode == 0, result.stderr
    want = baked(one)
    assert len(want) == 14 and baked(out) == want
    chunk = Sdf.Layer.FindOrOpen(str(out.parent / "shot.0001-0003.usdc"))
    assert chunk.customLayerData["volskin"]["layout"] == "clip"
    assert (out.parent / "shot.rig").is_file()  # the precompute, made once by the client


def test_scheduler_needs_chunks(tmp_path, cli):
    result = cli("bake", SAMPLES / "elbow.usda", tmp_path / "o.usda", "--scheduler", "local")
    assert result.returncode == 2 and "--chunk" in result.stderr

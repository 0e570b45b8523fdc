"""Golden files: each preset on each bundled sample, compared numerically.

Regenerate deliberately (after a change that is meant to move the output) with::

    VOLSKIN_REGENERATE_GOLDEN=1 python -m pytest tests/test_golden.py

which rewrites ``tests/golden/*.usda`` from the current code; review the diff before committing.
Every golden is also checked against an independent property (the held volumes, each shell's,
back to rest), so a regenerated golden cannot silently bake in a wrong result.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import SAMPLES
from independent import region_volumes, shell_labels, weld
from pxr import Usd, UsdGeom

from volskin_cli.config import preset_names

GOLDEN = Path(__file__).resolve().parent / "golden"
FRAMES = "12,24"
REGENERATE = os.environ.get("VOLSKIN_REGENERATE_GOLDEN") == "1"


def mesh_data(path: Path):
    stage = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh.Get(stage, "/Character/Arm")
    attr = mesh.GetPointsAttr()
    frames = {t: np.array(attr.Get(t), np.float64) for t in attr.GetTimeSamples()}
    primvars = UsdGeom.PrimvarsAPI(mesh)
    regions = np.array(primvars.GetPrimvar("volskin:region").Get())
    zones = np.array(primvars.GetPrimvar("volskin:zone").Get())
    return (frames, np.stack([regions, zones]), np.array(mesh.GetFaceVertexCountsAttr().Get()),
            np.array(mesh.GetFaceVertexIndicesAttr().Get()))


@pytest.mark.parametrize("preset", preset_names())
@pytest.mark.parametrize("sample", ["elbow", "candy_wrapper"])
def test_golden(sample, preset, tmp_path, cli):
    out = tmp_path / f"{sample}-{preset}.usda"
    result = cli("bake", SAMPLES / f"{sample}.usda", out, "--preset", preset, "--frames", FRAMES,
                 "-q")
    assert result.returncode == 0, result.stderr
    golden = GOLDEN / out.name
    if REGENERATE:
        shutil.copy(out, golden)
    frames, regions, counts, indices = mesh_data(out)
    want_frames, want_regions, _, _ = mesh_data(golden)
    assert list(frames) == list(want_frames) == [12.0, 24.0]
    np.testing.assert_array_equal(regions, want_regions)
    for time, points in frames.items():
        np.testing.assert_allclose(points, want_frames[time], rtol=0, atol=1e-5)
    source = Usd.Stage.Open(str(SAMPLES / f"{sample}.usda"))
    rest = np.array(UsdGeom.Mesh.Get(source, "/Character/Arm").GetPointsAttr().Get(),
                    np.float64)
    welded = weld(rest, 1e-9)
    shells = shell_labels(counts, indices, welded)
    target = region_volumes(rest, counts, indices, shells, welded)
    for points in want_frames.values():
        volumes = region_volumes(points, counts, indices, shells, welded)
        for region, volume in target.items():
            assert abs(volumes[region] / volume - 1) < 2e-6

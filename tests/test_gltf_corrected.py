"""Default corrected bakes of real glTF characters: volume back to rest, seams closed, valid."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import KHRONOS, run_cli
from gltf_reference import Reference, validator_errors
from independent import region_volumes, weld


@pytest.mark.parametrize("name", ["CesiumMan", "RiggedFigure"])
def test_corrected_glb_keeps_total_welded_volume(name, tmp_path):
    out = tmp_path / f"{name}.glb"
    run_cli("bake", KHRONOS / f"{name}.gltf", out, "-q", "--progress", "none", check=True)
    source = Reference(KHRONOS / f"{name}.gltf")
    (skinned_node,) = [n for n in source.gltf.nodes if n.skin is not None and n.mesh is not None]
    source_primitive = source.gltf.meshes[skinned_node.mesh].primitives[0]
    rest = source.accessor(source_primitive.attributes.POSITION)
    triangles = source.accessor(source_primitive.indices).astype(np.int64).reshape(-1, 3)

    baked = Reference(out)
    (mesh,) = [m for m in baked.gltf.meshes if "volskin" in (m.extras or {})]
    primitive = mesh.primitives[0]
    np.testing.assert_array_equal(
        baked.accessor(primitive.indices).astype(np.int64).reshape(-1, 3), triangles)
    base = baked.accessor(primitive.attributes.POSITION)
    frames = [base + baked.accessor(target["POSITION"]) for target in primitive.targets]
    assert len(frames) > 1

    welded = weld(rest, 1e-6 * np.linalg.norm(np.ptp(rest, axis=0)))
    counts = np.full(len(triangles), 3)
    whole = np.zeros(len(triangles), int)
    target = region_volumes(rest, counts, triangles.ravel(), whole, welded)[0]
    for points in frames:
        volume = region_volumes(points, counts, triangles.ravel(), whole, welded)[0]
        assert abs(volume / target - 1) < 1e-5
        for w in np.unique(welded[np.unique(welded, return_counts=True)[1][welded] > 1]):
            group = points[welded == w]
            assert np.all(group == group[0]), "a UV seam opened"
    assert validator_errors(out) == []

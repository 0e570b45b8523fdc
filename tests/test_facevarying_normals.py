"""USD faceVarying normals become glTF NORMAL: a point whose corners disagree (a hard edge) is
split into one vertex per normal, each carrying its point's cache at every frame.

Reference: usd-core's own read of the USD bake of the same file (per corner), and the glTF
decoded by tests/gltf_reference.py (POSITION/NORMAL plus each frame's morph target).
"""

from __future__ import annotations

import numpy as np
from conftest import OPENUSD, run_cli
from gltf_reference import Reference
from pxr import Usd, UsdGeom

PRIM = "/Root/MeshWithFaceVaryingNormals"


def _fan_corners(counts) -> np.ndarray:
    """The corner (faceVertexIndices position) of every triangle slot, polygons fanned."""
    slots, start = [], 0
    for count in counts:
        slots += [c for i in range(1, count - 1) for c in (start, start + i, start + i + 1)]
        start += count
    return np.array(slots, np.int64)


def test_facevarying_normals_become_gltf_normals_on_split_vertices(tmp_path):
    source = OPENUSD / "bakeSkinning" / "lbs.usda"
    for target in (tmp_path / "out.glb", tmp_path / "out.usda"):
        run_cli("bake", source, target, "--method", "none", "--progress", "none", "-q",
                check=True)
    out = Reference(tmp_path / "out.glb")
    stage = Usd.Stage.Open(str(tmp_path / "out.usda"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(PRIM))
    assert mesh.GetNormalsInterpolation() == "faceVarying"
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    (primitive,) = [m.primitives[0] for m in out.gltf.meshes
                    if (m.extras or {}).get("volskin", {}).get("sources") == [PRIM]]
    vertex_of_corner = np.full(len(indices), -1)
    vertex_of_corner[_fan_corners(counts)] = out.accessor(primitive.indices)[:, 0]
    assert (vertex_of_corner >= 0).all()
    base_points = out.accessor(primitive.attributes.POSITION)
    base_normals = out.accessor(primitive.attributes.NORMAL)
    assert len(base_points) > len(np.unique(indices))  # hard edges: vertices were split
    times = mesh.GetNormalsAttr().GetTimeSamples()
    assert len(times) == len(primitive.targets) > 1
    for k, time in enumerate(times):
        target = primitive.targets[k]
        normals = (base_normals + out.accessor(target["NORMAL"]))[vertex_of_corner]
        expected = np.array(mesh.GetNormalsAttr().Get(time), np.float64)
        expected /= np.linalg.norm(expected, axis=1, keepdims=True)
        np.testing.assert_allclose(normals, expected, atol=1e-5)
        points = (base_points + out.accessor(target["POSITION"]))[vertex_of_corner]
        expected_points = np.array(mesh.GetPointsAttr().Get(time), np.float64)[indices]
        np.testing.assert_allclose(points, expected_points,
                                   atol=2e-6 * np.abs(expected_points).max())

"""Default corrected bakes of real glTF characters: volume back to rest, seams closed, valid."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from conftest import KHRONOS, run_cli
from gltf_reference import Reference, validator_errors
from independent import region_volumes, weld
from pxr import Usd, UsdGeom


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
    _, first = np.unique(welded, return_index=True)
    representative = first[np.searchsorted(np.unique(welded), welded)]
    assert np.any(representative != np.arange(len(rest)))  # the asset has seams to check
    for points in frames:
        volume = region_volumes(points, counts, triangles.ravel(), whole, welded)[0]
        assert abs(volume / target - 1) < 1e-5
        assert np.array_equal(points, points[representative]), "a UV seam opened"
    assert validator_errors(out) == []


def _scaled_copy(source, target, factor: float) -> None:
    """The same asset by the spec formula: POSITION × 1/factor, every IBM × S(factor)
    (a scale folded into the inverse bind matrices, as KHR_mesh_quantization does)."""
    doc = json.loads(source.read_text())
    (buffer,) = doc["buffers"]
    header, payload = buffer["uri"].split(",", 1)
    data = bytearray(base64.b64decode(payload))

    def floats(accessor_index: int, width: int) -> np.ndarray:
        accessor = doc["accessors"][accessor_index]
        view = doc["bufferViews"][accessor["bufferView"]]
        assert view.get("byteStride") in (None, 4 * width)
        start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
        return np.frombuffer(data, np.float32, accessor["count"] * width, start).reshape(-1, width)

    position_index = doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
    positions = floats(position_index, 3)
    positions[:] = positions / factor
    doc["accessors"][position_index]["min"] = positions.min(axis=0).tolist()
    doc["accessors"][position_index]["max"] = positions.max(axis=0).tolist()
    inverse_binds = floats(doc["skins"][0]["inverseBindMatrices"], 16)
    inverse_binds[:, :12] *= factor  # column-major: IBM · S(factor) scales columns 0-2
    buffer["uri"] = header + "," + base64.b64encode(bytes(data)).decode()
    target.write_text(json.dumps(doc))


def test_scale_folded_into_inverse_binds_corrects_to_the_true_rest_volume(tmp_path):
    scaled = tmp_path / "scaled.gltf"
    _scaled_copy(KHRONOS / "RiggedSimple.gltf", scaled, 2.0)
    outputs = {}
    for name, source in (("original", KHRONOS / "RiggedSimple.gltf"), ("scaled", scaled)):
        out = tmp_path / f"{name}.usda"
        run_cli("bake", source, out, "-q", "--progress", "none", "--report",
                tmp_path / f"{name}.json", check=True)
        stage = Usd.Stage.Open(str(out))
        (prim,) = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
        attr = UsdGeom.Mesh(prim).GetPointsAttr()
        outputs[name] = np.array([attr.Get(t) for t in attr.GetTimeSamples()], np.float64)
        report = json.loads((tmp_path / f"{name}.json").read_text())
        assert report["summary"]["worst_volume_error_after"]["rel_error"] < 1e-9
    diagonal = np.linalg.norm(np.ptp(outputs["original"][0], axis=0))
    assert np.abs(outputs["scaled"] - outputs["original"]).max() < 1e-5 * diagonal

"""``--gltf-layout correctives``: the input still skinned, plus a few corrective morph targets.

The output is evaluated by the glTF specification's formula (morph, then skin) in
tests/gltf_reference.py, independently of the writer, against the same bake written as USD
(read by usd-core) and against volumes computed by tests/independent.py.
"""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from conftest import KHRONOS, OPENUSD, run_cli
from gltf_reference import Reference
from independent import region_volumes, shell_labels, weld
from pxr import Usd, UsdGeom
from test_gltf_write import unused_or_errors

FPS = 24.0


def corrected_frames(sample, tmp_path) -> dict[float, np.ndarray]:
    """{frame: points} of the default bake of ``sample``, written as USD and read by usd-core."""
    target = tmp_path / "cache.usda"
    run_cli("bake", sample, target, "-q", "--progress", "none", check=True)
    stage = Usd.Stage.Open(str(target))
    (prim,) = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    points = UsdGeom.Mesh(prim).GetPointsAttr()
    return {t: np.array(points.Get(t), np.float64) for t in points.GetTimeSamples()}


def bake_correctives(sample, tmp_path, *args) -> tuple[Reference, dict]:
    target = tmp_path / "correctives.glb"
    run_cli("bake", sample, target, "--gltf-layout", "correctives", "--report",
            tmp_path / "report.json", "-q", "--progress", "none", *args, check=True)
    assert unused_or_errors(target) == []
    return Reference(target), json.loads((tmp_path / "report.json").read_text())


@pytest.mark.parametrize("name", ["CesiumMan", "RiggedFigure"])
def test_correctives_replay_the_bake_within_tolerance_and_keep_every_volume(name, tmp_path):
    sample = KHRONOS / f"{name}.gltf"
    expected = corrected_frames(sample, tmp_path)
    out, report = bake_correctives(sample, tmp_path)
    source = Reference(sample)
    # Still skinned: the same skin, joints and clip, plus one weights channel in that clip.
    (node,) = source.skinned_nodes()
    assert out.gltf.nodes[node].skin == source.gltf.nodes[node].skin
    assert len(out.gltf.skins) == len(source.gltf.skins)
    (clip,) = out.gltf.animations
    assert len(clip.channels) == len(source.gltf.animations[0].channels) + 1
    (channel,) = [c for c in clip.channels if c.target.path == "weights"]
    assert channel.target.node == node
    sampler = clip.samplers[channel.sampler]
    assert sampler.interpolation == "LINEAR"
    np.testing.assert_allclose(out.accessor(sampler.input)[:, 0],
                               np.array(sorted(expected)) / FPS, atol=1e-6)
    mesh = out.gltf.meshes[out.gltf.nodes[node].mesh]
    record = mesh.extras["volskin"]
    count = record["targets"]
    assert 0 < count < len(expected) and len(mesh.primitives[0].targets) == count
    assert report["meshes"][0]["output"] == {"gltf_layout": "correctives",
                                             "corrective_targets": count,
                                             "corrective_error": record["error"]}
    # The spec formula at every baked frame: the corrected points within the tolerance.
    primitive = source.gltf.meshes[source.gltf.nodes[node].mesh].primitives[0]
    rest = source.accessor(primitive.attributes.POSITION)
    triangles = source.accessor(primitive.indices).astype(np.int64).ravel()
    counts = np.full(len(triangles) // 3, 3)
    welded = weld(rest, 1e-6 * np.linalg.norm(np.ptp(rest, axis=0)))
    shells = shell_labels(counts, triangles, welded)
    rest_volumes = region_volumes(rest, counts, triangles, shells, welded)
    worst = worst_volume = 0.0
    for frame, points in expected.items():
        shown = out.world_positions(node, 0, frame / FPS)
        diagonal = np.linalg.norm(np.ptp(points, axis=0))
        worst = max(worst, np.linalg.norm(shown - points, axis=1).max() / diagonal)
        volumes = region_volumes(shown, counts, triangles, shells, welded)
        worst_volume = max(worst_volume, max(abs(volumes[s] / rest_volumes[s] - 1)
                                             for s in rest_volumes))
    assert worst <= 1e-3 and worst == pytest.approx(record["error"], abs=1e-6)
    assert worst_volume < 1e-4
    if name == "CesiumMan":  # 49 frames in under 2× the input's bytes (the cache layout: 6×)
        assert len(expected) == 49
        assert (tmp_path / "correctives.glb").stat().st_size < 2 * sample.stat().st_size
        assert_sparse_targets(out, node)


def assert_sparse_targets(out: Reference, node: int) -> None:
    """The node's targets are sparse accessors sharing one index list; by the spec's decoding,
    every point outside it is exactly zero in every target (checked on CesiumMan inside the
    test above, which has its bake: a second bake would cost 20 s)."""
    mesh = out.gltf.meshes[out.gltf.nodes[node].mesh]
    (primitive,) = mesh.primitives
    count = out.gltf.accessors[primitive.attributes.POSITION].count
    accessors = [out.gltf.accessors[t["POSITION"]] for t in primitive.targets]
    assert all(a.bufferView is None and a.sparse is not None for a in accessors)
    (moving,) = {a.sparse.count for a in accessors}
    assert moving < count and moving == mesh.extras["volskin"]["movingPoints"][0]
    (view,) = {a.sparse.indices.bufferView for a in accessors}
    (kind,) = {a.sparse.indices.componentType for a in accessors}
    assert kind == 5123  # UNSIGNED_SHORT: fewer than 65536 points
    index_view = out.gltf.bufferViews[view]
    indices = np.frombuffer(out.blob(index_view.buffer), "<u2", moving,
                            index_view.byteOffset or 0).astype(np.int64)
    assert np.all(np.diff(indices) > 0) and indices[-1] < count
    outside = np.setdiff1d(np.arange(count), indices)
    values = np.array([out.accessor(t["POSITION"]) for t in primitive.targets])
    assert len(outside) and np.all(values[:, outside] == 0.0)
    assert np.abs(values[:, indices]).max(axis=(0, 2)).min() > 0


def test_all_targets_reproduce_the_bake_exactly(tmp_path):
    """With a zero tolerance every frame's correction is kept: the file is the bake. A
    tolerance below what float32 targets can reach keeps them all too, and says so."""
    sample = KHRONOS / "RiggedSimple.gltf"
    expected = corrected_frames(sample, tmp_path)
    out, report = bake_correctives(sample, tmp_path, "--corrective-tolerance", "0")
    (node,) = out.skinned_nodes()
    record = out.gltf.meshes[out.gltf.nodes[node].mesh].extras["volskin"]
    assert record["targets"] == len(expected) and record["error"] < 1e-6
    for frame, points in expected.items():
        diagonal = np.linalg.norm(np.ptp(points, axis=0))
        shown = out.world_positions(node, 0, frame / FPS)
        assert np.linalg.norm(shown - points, axis=1).max() < 1e-6 * diagonal
    assert not [w for w in report["warnings"] if "corrective" in w]  # 0 asks for all
    tolerance = record["error"] / 10
    out, report = bake_correctives(sample, tmp_path, "--corrective-tolerance", f"{tolerance!r}")
    assert report["meshes"][0]["output"]["corrective_targets"] == len(expected)
    (prim,) = [m["prim_path"] for m in report["meshes"]]
    (warning,) = [w for w in report["warnings"] if "corrective" in w]
    assert warning == (f"{prim}: the {len(expected)} corrective targets (all components) reach "
                       f"{report['meshes'][0]['output']['corrective_error']:.3g} of the "
                       f"bounding-box diagonal, more than --corrective-tolerance {tolerance:g}")


def _with_morph_target(tmp_path):
    """RiggedSimple whose skinned mesh also has a morph target, its weight going 0 → 1 in the
    walk clip and held at 0.5 in a second clip."""
    doc = json.loads((KHRONOS / "RiggedSimple.gltf").read_text())
    (buffer,) = doc["buffers"]
    header, payload = buffer["uri"].split(",", 1)
    data = bytearray(base64.b64decode(payload))

    def append(array: np.ndarray, kind: str, **bounds) -> int:
        array = np.asarray(array, "<f4")
        data.extend(b"\0" * (-len(data) % 4))
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(data),
                                   "byteLength": array.nbytes})
        data.extend(array.tobytes())
        doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1,
                                 "componentType": 5126, "count": len(array), "type": kind,
                                 **bounds})
        return len(doc["accessors"]) - 1

    primitive = doc["meshes"][0]["primitives"][0]
    count = doc["accessors"][primitive["attributes"]["POSITION"]]["count"]
    delta = np.tile(np.float32([0.3, 0.0, 0.1]), (count, 1))
    primitive["targets"] = [{"POSITION": append(delta, "VEC3", min=[0.3, 0.0, 0.1],
                                                max=[0.3, 0.0, 0.1])}]
    walk = doc["animations"][0]
    end = doc["accessors"][walk["samplers"][0]["input"]]["max"][0]
    keys = append(np.array([0.0, end]), "SCALAR", min=[0.0], max=[end])
    walk["samplers"].append({"input": keys, "output": append(np.array([0.0, 1.0]), "SCALAR")})
    walk["channels"].append({"sampler": len(walk["samplers"]) - 1,
                             "target": {"node": 1, "path": "weights"}})
    doc["animations"].append({"name": "hold", "samplers": [
        {"input": keys, "output": append(np.array([0.5, 0.5]), "SCALAR")}],
        "channels": [{"sampler": 0, "target": {"node": 1, "path": "weights"}}]})
    buffer["uri"] = header + "," + base64.b64encode(bytes(data)).decode()
    buffer["byteLength"] = len(data)
    path = tmp_path / "morphed.gltf"
    path.write_text(json.dumps(doc))
    return path


def test_correctives_follow_the_meshs_own_morph_targets(tmp_path):
    """The node's own target keeps its place and its weights (sampled at the baked frames in
    the baked clip, then the correctives'; in the other clip, zero corrective weights)."""
    sample = _with_morph_target(tmp_path)
    expected = corrected_frames(sample, tmp_path)
    out, _ = bake_correctives(sample, tmp_path, "--corrective-tolerance", "1e-4")
    source = Reference(sample)
    mesh = out.gltf.meshes[out.gltf.nodes[1].mesh]
    count = mesh.extras["volskin"]["targets"]
    assert mesh.extras["volskin"]["firstTarget"] == 1 and count > 0
    (first, *_) = mesh.primitives[0].targets
    np.testing.assert_array_equal(out.accessor(first["POSITION"]),
                                  source.accessor(source.gltf.meshes[0].primitives[0]
                                                  .targets[0]["POSITION"]))
    for frame, points in expected.items():
        seconds = frame / FPS
        diagonal = np.linalg.norm(np.ptp(points, axis=0))
        shown = out.world_positions(1, 0, seconds)
        assert np.linalg.norm(shown - points, axis=1).max() <= 1e-4 * diagonal
        np.testing.assert_allclose(out.morph_weights(1, 0, seconds)[0],
                                   source.morph_weights(1, 0, seconds)[0], atol=1e-6)
        np.testing.assert_array_equal(out.morph_weights(1, 1, seconds),
                                      [0.5] + [0.0] * count)


def test_correctives_need_a_gltf_input(tmp_path):
    result = run_cli("bake", OPENUSD / "skinnedArm.usda", tmp_path / "o.glb", "--gltf-layout",
                     "correctives", "--progress", "none")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "volskin: error: --gltf-layout correctives needs a glTF input and a glTF output (USD "
        "skeletons are not written to glTF)"]
    assert list(tmp_path.iterdir()) == []

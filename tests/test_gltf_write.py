"""glTF writer: the morph-target point cache, read back independently and validated by Khronos."""

from __future__ import annotations

import hashlib
import json
import re
import subprocess
import sys
from urllib.parse import quote, unquote

import numpy as np
import pytest
from conftest import KHRONOS, OPENUSD, run_cli
from gltf_reference import Reference, glb_chunks, validator_errors
from pxr import Usd, UsdGeom
from test_gltf_read import FPS, SAMPLES, expected_prim_path


def bake(source, target, *args):
    run_cli("bake", source, target, "--method", "none", "--progress", "none", "-q", *args,
            check=True)
    return Reference(target)


def cache_meshes(out: Reference) -> dict[str, tuple[int, object]]:
    """{sanitised source prim path: (mesh index, mesh)} for every volskin cache mesh."""
    return {re.sub(r"[^\w/]", "_", m.extras["volskin"]["source"]): (i, m)
            for i, m in enumerate(out.gltf.meshes) if "volskin" in (m.extras or {})}


def cache_positions(out: Reference, mesh) -> np.ndarray:
    """(T, V, 3): POSITION plus each frame's morph target."""
    prim = mesh.primitives[0]
    base = out.accessor(prim.attributes.POSITION)
    return np.array([base + out.accessor(target["POSITION"]) for target in prim.targets])


def check_animation(out: Reference, frames: list[float], fps: float) -> None:
    """The ``volskin`` animation: STEP keys at the frame times, one-hot sparse weights."""
    (animation,) = [a for a in out.gltf.animations if a.name == "volskin"]
    count = len(frames)
    for channel in animation.channels:
        sampler = animation.samplers[channel.sampler]
        assert sampler.interpolation == "STEP" and channel.target.path == "weights"
        np.testing.assert_allclose(out.accessor(sampler.input)[:, 0],
                                   (np.array(frames) - frames[0]) / fps, atol=1e-6)
        output = out.gltf.accessors[sampler.output]
        assert output.bufferView is None and output.sparse.count == count
        np.testing.assert_array_equal(out.accessor(sampler.output).reshape(count, count),
                                      np.eye(count))
        node = out.gltf.nodes[channel.target.node]
        assert node.skin is None and node.matrix in (None, [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0,
                                                            0, 0, 0, 1])
        assert not (node.translation or node.rotation or node.scale)
        assert channel.target.node in out.gltf.scenes[out.gltf.scene or 0].nodes


@pytest.mark.parametrize("sample", SAMPLES, ids=lambda p: p.stem)
def test_glb_cache_matches_spec_formula_and_validates(sample, tmp_path):
    target = tmp_path / "out.glb"
    out = bake(sample, target, "--weights", "keep")
    assert validator_errors(target) == []
    ref = Reference(sample)
    caches = cache_meshes(out)
    worst = 0.0
    for node_index in ref.skinned_nodes():
        for k in range(len(ref.gltf.meshes[ref.gltf.nodes[node_index].mesh].primitives)):
            _, mesh = caches[expected_prim_path(ref, node_index, k)]
            record = mesh.extras["volskin"]
            assert mesh.extras["targetNames"] == [f"frame {f:g}" for f in record["frames"]]
            assert record["settings"] and record["fps"] == FPS
            for frame, points in zip(record["frames"], cache_positions(out, mesh), strict=True):
                expected = ref.skin_positions(node_index, k, frame / FPS)
                diagonal = np.linalg.norm(expected.max(axis=0) - expected.min(axis=0))
                worst = max(worst, np.abs(points - expected).max() / diagonal)
            check_animation(out, record["frames"], FPS)
    assert worst < 1e-5
    # The input's content survives; its skinned nodes no longer carry a mesh or a skin.
    for key in ("materials", "textures", "images", "skins", "scenes"):
        assert len(getattr(out.gltf, key)) == len(getattr(ref.gltf, key)), key
    assert len(out.gltf.nodes) == len(ref.gltf.nodes) + len(caches)
    assert len(out.gltf.meshes) == len(ref.gltf.meshes) + len(caches)
    for node_index in ref.skinned_nodes():
        assert out.gltf.nodes[node_index].mesh is None and out.gltf.nodes[node_index].skin is None


def published_pair(target) -> tuple[str, bytes]:
    """(the .bin's name, its bytes) of a .gltf output, checked to belong together: named
    ``<stem>.<sha256 prefix>.bin`` after its own bytes, and as long as the .gltf says."""
    doc = json.loads(target.read_text())
    (buffer,) = doc["buffers"]
    name = unquote(buffer["uri"])
    data = (target.parent / name).read_bytes()
    assert name == f"{target.stem}.{hashlib.sha256(data).hexdigest()[:16]}.bin"
    assert len(data) == buffer["byteLength"]
    return name, data


def test_gltf_output_publishes_a_content_named_bin(tmp_path):
    target = tmp_path / "cesium man.gltf"
    out = bake(KHRONOS / "CesiumMan.gltf", target)
    name, _ = published_pair(target)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([name, "cesium man.gltf"])
    assert out.gltf.buffers[0].uri == quote(name)
    assert validator_errors(target) == []
    glb = bake(KHRONOS / "CesiumMan.gltf", tmp_path / "same.glb")
    (_, a), = cache_meshes(out).values()
    (_, b), = cache_meshes(glb).values()
    np.testing.assert_array_equal(cache_positions(out, a), cache_positions(glb, b))
    assert len(out.gltf.images) == 1 and out.gltf.images[0].bufferView is not None


def fan_triangles(counts, indices) -> np.ndarray:
    """Reference triangulation, one polygon at a time."""
    triangles, start = [], 0
    for count in counts:
        face = indices[start:start + count]
        triangles += [(face[0], face[i], face[i + 1]) for i in range(1, count - 1)]
        start += count
    return np.array(triangles).ravel()


@pytest.mark.parametrize("name", ["bakeSkinning/lbs.usda", "skinnedArm.usda"])
def test_usd_to_glb_keeps_counts_topology_and_positions(name, tmp_path):
    """Against the USD bake of the same file (lbs.usda's is Pixar's own baseline)."""
    source = OPENUSD / name
    target = tmp_path / "out.glb"
    out = bake(source, target)
    assert validator_errors(target) == []
    usd_target = tmp_path / "out.usda"
    run_cli("bake", source, usd_target, "--method", "none", "--progress", "none", check=True)
    stage = Usd.Stage.Open(str(usd_target))
    caches = cache_meshes(out)
    assert caches
    for prim_path, (_, mesh) in caches.items():
        prim = stage.GetPrimAtPath(prim_path)
        points_attr = UsdGeom.PointBased(prim).GetPointsAttr()
        times = points_attr.GetTimeSamples()
        assert mesh.extras["volskin"]["frames"] == times
        baked = cache_positions(out, mesh)
        expected = np.array([points_attr.Get(t) for t in times], np.float64)
        assert baked.shape == expected.shape
        np.testing.assert_allclose(baked, expected, atol=2e-6 * np.abs(expected).max())
        primitive = mesh.primitives[0]
        if prim.IsA(UsdGeom.Mesh):
            usd_mesh = UsdGeom.Mesh(prim)
            np.testing.assert_array_equal(
                out.accessor(primitive.indices)[:, 0],
                fan_triangles(usd_mesh.GetFaceVertexCountsAttr().Get(),
                              usd_mesh.GetFaceVertexIndicesAttr().Get()))
        else:
            assert primitive.mode == 0  # curves and points are written as points
    root = out.gltf.nodes[out.gltf.scenes[0].nodes[0]]
    meters = UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(str(source)))
    expected_root = np.diag([meters, meters, meters, 1.0]).ravel().tolist()
    assert (root.matrix or np.eye(4).ravel().tolist()) == pytest.approx(expected_root)


def spec_decoded_frames(path) -> dict[str, list[bytes]]:
    """{mesh name: per-frame float32 points as bytes}, decoded by the spec's morph formula
    (POSITION + Σ wᵢ·targetᵢ, float32, one-hot weights) from the GLB with struct and numpy."""
    doc, blob = glb_chunks(path)

    def floats(index):
        accessor = doc["accessors"][index]
        view = doc["bufferViews"][accessor["bufferView"]]
        start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
        return np.frombuffer(blob, "<f4", accessor["count"] * 3, start).reshape(-1, 3)

    result = {}
    for mesh in doc["meshes"]:
        if "volskin" not in mesh.get("extras", {}):
            continue
        prim = mesh["primitives"][0]
        base = floats(prim["attributes"]["POSITION"])
        result[mesh["name"]] = [(base + np.float32(1) * floats(t["POSITION"])).tobytes()
                                for t in prim["targets"]]
    return result


def test_chunks_decode_to_the_same_bytes_as_one_whole_bake(tmp_path):
    """Issue 13 item 17: deltas against a chunk-independent base, so 1-10 == 1-5 + 6-10."""
    source = KHRONOS / "RiggedSimple.gltf"
    whole, first, second = (tmp_path / f"{n}.glb" for n in ("whole", "first", "second"))
    for target, frames in ((whole, "1-10"), (first, "1-5"), (second, "6-10")):
        run_cli("bake", source, target, "--frames", frames, "--progress", "none", "-q",
                check=True)
    whole_frames = spec_decoded_frames(whole)
    chunked = spec_decoded_frames(first)
    for name, frames in spec_decoded_frames(second).items():
        chunked[name] = chunked[name] + frames
    assert whole_frames.keys() == chunked.keys() and whole_frames
    for name, frames in whole_frames.items():
        assert len(frames) == 10 and frames == chunked[name], name


def test_rebaking_a_gltf_replaces_the_pair_and_removes_the_stale_bin(tmp_path):
    target = tmp_path / "out.gltf"
    keep = tmp_path / "out.bin"  # not of volskin's naming: never removed
    keep.write_bytes(b"user data")
    bake(KHRONOS / "RiggedSimple.gltf", target)
    first, _ = published_pair(target)
    bake(KHRONOS / "RiggedSimple.gltf", target, "--frames", "1-3")
    second, _ = published_pair(target)
    assert first != second
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["out.bin", second, "out.gltf"])
    bake(KHRONOS / "RiggedSimple.gltf", target, "--frames", "1-3")  # same bytes, same name
    assert published_pair(target)[0] == second and keep.read_bytes() == b"user data"


def test_concurrent_gltf_bakes_leave_a_consistent_pair(tmp_path):
    """Issue 13 item 4: two bakes of different content into one .gltf, both exit 0, and the
    .gltf always names the .bin written with it (the old code mixed them)."""
    target = tmp_path / "out.gltf"
    for _ in range(3):
        runs = [subprocess.Popen([sys.executable, "-m", "volskin_cli", "bake",
                                  str(KHRONOS / "RiggedSimple.gltf"), str(target), "--method",
                                  "none", "--progress", "none", "-q", "--frames", frames],
                                 stderr=subprocess.PIPE, text=True)
                for frames in ("1-20", "1-21")]
        for run in runs:
            assert run.wait(timeout=300) == 0, run.stderr.read()
        name, _ = published_pair(target)
        frames = json.loads(target.read_text())["meshes"][-1]["extras"]["volskin"]["frames"]
        assert len(frames) in (20, 21)
        leftovers = sorted(p.name for p in tmp_path.iterdir())
        assert leftovers == sorted(["out.gltf", name]), leftovers


@pytest.mark.parametrize("same_content", [False, True])
def test_a_failure_between_the_bin_and_the_gltf_keeps_the_old_pair(same_content, tmp_path,
                                                                    monkeypatch):
    """The new .bin is published, then the .gltf's rename fails: the old .gltf and its .bin
    stay exactly as they were, and the new .bin is removed (unless it is the old one: the same
    content, the same name)."""
    import os
    from dataclasses import replace

    from volskin_cli.bake import BakeOptions
    from volskin_cli.bake import bake as bake_library
    from volskin_cli.config import load_settings
    from volskin_cli.errors import WriteError

    target = tmp_path / "out.gltf"
    bake(KHRONOS / "RiggedSimple.gltf", target)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    real_replace = os.replace

    def failing_replace(source, destination):
        if str(destination).endswith(".gltf"):
            raise OSError(28, "No space left on device")
        return real_replace(source, destination)

    monkeypatch.setattr(os, "replace", failing_replace)
    options = BakeOptions(settings=replace(load_settings(), method="none"),
                          frames=None if same_content else (1.0, 2.0))
    with pytest.raises(WriteError, match="No space left on device"):
        bake_library(KHRONOS / "RiggedSimple.gltf", target, options)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_the_writer_never_publishes_a_non_finite_point(bad, tmp_path):
    """The writer's last guard (item 3): whatever reached it, nothing non-finite is written."""
    from volskin_cli.bake import write_baked
    from volskin_cli.errors import InputError
    from volskin_cli.formats import ReadOptions, read_scene
    from volskin_cli.model import BakedScene, MeshCache

    scene = read_scene(KHRONOS / "RiggedSimple.gltf", ReadOptions(frames=(1.0, 2.0)))
    (mesh,) = scene.meshes
    points = np.zeros((2, mesh.num_points, 3), np.float32)
    points[1, 5, 1] = bad
    cache = MeshCache(mesh=mesh, points=points, extents=np.zeros((2, 2, 3), np.float32))
    out = tmp_path / "out"
    out.mkdir()
    for name in ("o.glb", "o.gltf"):
        with pytest.raises(InputError, match="not finite at frame 2"):
            write_baked(BakedScene(scene=scene, meshes=(cache,)), out / name)
    assert list(out.iterdir()) == []

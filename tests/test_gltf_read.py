"""glTF reader: every shared sample baked through the real CLI matches the SPEC formula."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ASSET_GENERATOR, KHRONOS, run_cli
from gltf_reference import Reference
from pxr import Tf, Usd, UsdGeom

SAMPLES = [KHRONOS / f"{name}.gltf" for name in
           ("RiggedSimple", "RiggedFigure", "CesiumMan", "SimpleSkin")] + [
    ASSET_GENERATOR / f"{name}.gltf" for name in
    ("Animation_Skin_01", "Animation_Skin_07", "Animation_Skin_11", "Animation_SkinType_01",
     "Animation_SkinType_02")]
FPS = 24.0


def expected_prim_path(ref: Reference, node_index: int, primitive: int) -> str:
    """The documented naming: /<scene>/<ancestor>/.../<node>/<mesh>_p<k>, each name its glTF
    name made an identifier or, unnamed, <type>_<index>, with _<index> where siblings clash."""
    nodes = ref.gltf.nodes

    def parent(index: int) -> int | None:
        return next((i for i, n in enumerate(nodes) if index in (n.children or [])), None)

    def label(index: int) -> str:
        node = nodes[index]
        if node.name:
            return Tf.MakeValidIdentifier(node.name)
        return f"{'mesh' if node.mesh is not None else 'node'}_{index}"

    def name(index: int) -> str:
        siblings = [i for i in range(len(nodes)) if parent(i) == parent(index)]
        clash = [label(i) for i in siblings].count(label(index)) > 1
        return f"{label(index)}_{index}" if clash else label(index)

    chain, current = [], node_index
    while current is not None:
        chain.append(name(current))
        current = parent(current)
    mesh_index = nodes[node_index].mesh
    mesh_name = ref.gltf.meshes[mesh_index].name or f"mesh_{mesh_index}"
    scene = ref.gltf.scenes[ref.gltf.scene or 0].name or "scene"
    return "/" + "/".join([Tf.MakeValidIdentifier(scene), *reversed(chain),
                           Tf.MakeValidIdentifier(f"{mesh_name}_p{primitive}")])


def bake_to_usd(sample, tmp_path, *args) -> Usd.Stage:
    target = tmp_path / "out.usda"
    run_cli("bake", sample, target, "--method", "none", "--progress", "none", "-q", *args,
            check=True)
    return Usd.Stage.Open(str(target))


def max_relative_error(stage: Usd.Stage, ref: Reference, *, normalize: bool) -> float:
    """Worst |baked − SPEC| / bbox diagonal over every skinned primitive and baked frame."""
    worst = 0.0
    for node_index in ref.skinned_nodes():
        mesh = ref.gltf.meshes[ref.gltf.nodes[node_index].mesh]
        for k in range(len(mesh.primitives)):
            prim = stage.GetPrimAtPath(expected_prim_path(ref, node_index, k))
            assert prim, expected_prim_path(ref, node_index, k)
            points_attr = UsdGeom.Mesh(prim).GetPointsAttr()
            times = points_attr.GetTimeSamples() or [Usd.TimeCode.Default()]
            for time in times:
                baked = np.array(points_attr.Get(time), np.float64)
                seconds = 0.0 if not isinstance(time, float) else time / FPS
                expected = ref.skin_positions(node_index, k, seconds, normalize=normalize)
                diagonal = np.linalg.norm(expected.max(axis=0) - expected.min(axis=0))
                worst = max(worst, np.abs(baked - expected).max() / diagonal)
    return worst


@pytest.mark.parametrize("sample", SAMPLES, ids=lambda p: p.stem)
def test_method_none_matches_spec_formula(sample, tmp_path):
    ref = Reference(sample)
    stage = bake_to_usd(sample, tmp_path, "--weights", "keep")
    error = max_relative_error(stage, ref, normalize=False)
    print(f"{sample.stem}: max error / bbox diagonal = {error:.3g}")
    assert error < 1e-5


def test_frame_grid_keeps_the_last_key(tmp_path):
    """RiggedSimple's keys end at 2.0833 s = frame 50 at 24 fps: frames 0…50 are baked."""
    ref = Reference(KHRONOS / "RiggedSimple.gltf")
    last_key = max(ref.accessor(s.input)[-1, 0] for s in ref.gltf.animations[0].samplers)
    stage = bake_to_usd(KHRONOS / "RiggedSimple.gltf", tmp_path)
    prim = stage.GetPrimAtPath(expected_prim_path(ref, 1, 0))
    times = UsdGeom.Mesh(prim).GetPointsAttr().GetTimeSamples()
    assert times == [float(f) for f in range(int(round(last_key * FPS)) + 1)]
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == 50
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1


@pytest.mark.parametrize("name, bad", [("CesiumMan", 210), ("RiggedFigure", 31)])
def test_bad_weight_sums_are_renormalised_with_a_warning(name, bad, tmp_path):
    sample = KHRONOS / f"{name}.gltf"
    ref = Reference(sample)
    node = ref.skinned_nodes()[0]
    sums = ref.weight_sums(node, 0)
    off = np.abs(sums - 1) > 1e-4
    assert off.sum() == bad  # SOURCES.md counts
    target = tmp_path / "out.usda"
    result = run_cli("bake", sample, target, "--method", "none", "--progress", "none",
                     check=True)
    warning = [line for line in result.stderr.splitlines() if "do not sum to 1" in line]
    assert len(warning) == 1
    assert f"skin weights of {bad} of {len(sums)} vertices" in warning[0]
    assert f"max deviation {np.abs(sums[off] - 1).max():.4g}" in warning[0]
    assert f"sums {sums[off].min():.4g} to" in warning[0]
    assert "renormalised" in warning[0]
    error = max_relative_error(Usd.Stage.Open(str(target)), ref, normalize=True)
    assert error < 1e-5
    kept = run_cli("bake", sample, tmp_path / "kept.usda", "--method", "none", "--weights",
                   "keep", "--progress", "none", check=True)
    assert "used as stored" in kept.stderr


def test_frames_and_fps_choose_the_samples(tmp_path):
    sample = ASSET_GENERATOR / "Animation_Skin_01.gltf"
    ref = Reference(sample)
    target = tmp_path / "out.usda"
    run_cli("bake", sample, target, "--method", "none", "--frames", "0-10x5,7", "--fps", "10",
            "--progress", "none", check=True)
    stage = Usd.Stage.Open(str(target))
    prim = stage.GetPrimAtPath(expected_prim_path(ref, 0, 0))
    attr = UsdGeom.Mesh(prim).GetPointsAttr()
    assert attr.GetTimeSamples() == [0.0, 5.0, 7.0, 10.0]
    for frame in attr.GetTimeSamples():
        expected = ref.skin_positions(0, 0, frame / 10.0)
        np.testing.assert_allclose(np.array(attr.Get(frame)), expected, atol=1e-6)
    assert stage.GetTimeCodesPerSecond() == 10

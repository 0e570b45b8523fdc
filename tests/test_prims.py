"""``--prims PATTERN``: bake only the prims a SkelRoot or prim path pattern selects."""

from __future__ import annotations

import json

import numpy as np
from conftest import KHRONOS, OPENUSD, SAMPLES
from pxr import Usd, UsdGeom


def _two_characters(tmp_path):
    """/A and /B: two SkelRoots, each a reference to the elbow sample."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(24)
    for name in ("A", "B"):
        prim = stage.DefinePrim(f"/{name}")
        prim.GetReferences().AddReference(str(SAMPLES / "elbow.usda"))
    stage.GetRootLayer().Save()
    return tmp_path / "shot.usda"


def _points(path, prim_path):
    stage = Usd.Stage.Open(str(path))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(prim_path)).GetPointsAttr()
    return {t: np.array(attr.Get(t)) for t in attr.GetTimeSamples()}


def test_a_skelroot_pattern_bakes_only_the_prims_under_it(tmp_path, cli):
    shot = _two_characters(tmp_path)
    whole, part, report = tmp_path / "whole.usdc", tmp_path / "part.usdc", tmp_path / "r.json"
    assert cli("bake", shot, whole, "--method", "none", "-q").returncode == 0
    result = cli("bake", shot, part, "--method", "none", "-q", "--prims", "/B",
                 "--report", report)
    assert result.returncode == 0, result.stderr
    assert [m["prim_path"] for m in json.loads(report.read_text())["meshes"]] == ["/B/Arm"]
    baked, reference = _points(part, "/B/Arm"), _points(whole, "/B/Arm")
    assert len(baked) == 24 and baked.keys() == reference.keys()
    assert all(np.array_equal(baked[t], reference[t]) for t in baked)
    assert _points(part, "/A/Arm") == {}  # not baked: still the skinned input
    assert UsdGeom.Mesh(Usd.Stage.Open(str(part)).GetPrimAtPath("/A/Arm"))


def test_mesh_patterns_are_fnmatch_and_repeatable(tmp_path, cli):
    report = tmp_path / "r.json"
    result = cli("bake", OPENUSD / "bakeSkinning" / "lbs.usda", tmp_path / "out.usdc",
                 "--method", "none", "-q", "--report", report,
                 "--prims", "/Root/MeshWith*", "--prims", "/Root/Curves")
    assert result.returncode == 0, result.stderr
    data = json.loads(report.read_text())
    assert sorted(m["prim_path"] for m in data["meshes"]) == [
        "/Root/Curves", "/Root/MeshWithFaceVaryingNormals", "/Root/MeshWithNormals"]
    assert data["rigid_prims"] == []


def test_a_pattern_matching_nothing_is_a_usage_error_listing_what_exists(tmp_path, cli):
    out = tmp_path / "out.usdc"
    result = cli("bake", OPENUSD / "bakeSkinning" / "lbs.usda", out, "--method", "none",
                 "--prims", "/Root/Mesh", "--prims", "/Nobody*")
    assert result.returncode == 2
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("volskin: error: ")
    assert "'/Nobody*' matches no skinned or rigid prim" in lines[0]
    assert "/Root/MeshWithNormals" in lines[0]
    assert not out.exists()


def test_gltf_prims_are_selected_by_the_readers_names(tmp_path, cli):
    source = KHRONOS / "CesiumMan.gltf"
    out, report = tmp_path / "out.glb", tmp_path / "r.json"
    assert cli("bake", source, out, "--method", "none", "-q", "--report", report,
               "--prims", "/scene/*/Cesium_Man_p0").returncode == 0
    assert [m["prim_path"] for m in json.loads(report.read_text())["meshes"]] == [
        "/scene/node_0/mesh_1/Cesium_Man_p0"]
    result = cli("bake", source, out, "--method", "none", "--prims", "/Root/*")
    assert result.returncode == 2 and "/scene/node_0/mesh_1/Cesium_Man_p0" in result.stderr

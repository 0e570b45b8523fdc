"""The CLI on glTF: bad inputs fail in one line, GLB input, and agreement with the USD twin."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from conftest import ASSET_GENERATOR, KHRONOS, USD_WG, run_cli
from gltf_reference import Reference
from pxr import Usd, UsdGeom, UsdSkel
from scipy.spatial import cKDTree

SKIN_01 = ASSET_GENERATOR / "Animation_Skin_01"


def sample_json(name: str = "RiggedSimple") -> dict:
    return json.loads((KHRONOS / f"{name}.gltf").read_text())


def skin01(tmp_path, edit=None, *, with_bin: bool = True):
    """A copy of Animation_Skin_01 (.gltf + .bin) in ``tmp_path/in``, JSON edited by ``edit``."""
    folder = tmp_path / "in"
    folder.mkdir(exist_ok=True)
    doc = json.loads(SKIN_01.with_suffix(".gltf").read_text())
    if edit:
        edit(doc)
    if with_bin:
        (folder / "Animation_Skin_01.bin").write_bytes(SKIN_01.with_suffix(".bin").read_bytes())
    path = folder / "skin.gltf"
    path.write_text(json.dumps(doc))
    return path


def to_glb(doc: dict, binary: bytes) -> bytes:
    doc = {**doc, "buffers": [{"byteLength": len(binary)}]}
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = (struct.pack("<II", len(text), 0x4E4F534A) + text
            + struct.pack("<II", len(binary), 0x004E4942) + binary)
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def glb_sample(tmp_path) -> tuple:
    doc = json.loads(SKIN_01.with_suffix(".gltf").read_text())
    data = to_glb(doc, SKIN_01.with_suffix(".bin").read_bytes())
    path = tmp_path / "in" / "skin.glb"
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(data)
    return path, data


def position_accessor(doc: dict) -> dict:
    return doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]


def _truncated_gltf(tmp_path):
    path = tmp_path / "in" / "cut.gltf"
    path.parent.mkdir()
    text = (KHRONOS / "RiggedSimple.gltf").read_text()
    path.write_text(text[: len(text) // 2])
    return path


def _truncated_glb(tmp_path):
    path, data = glb_sample(tmp_path)
    path.write_bytes(data[: len(data) - 40])
    return path


def _bad_offset(tmp_path):
    return skin01(tmp_path, lambda d: position_accessor(d).update(byteOffset=10_000))


def _count_beyond_buffer(tmp_path):
    return skin01(tmp_path, lambda d: position_accessor(d).update(count=1000))


def _indices_out_of_range(tmp_path):
    return skin01(tmp_path, lambda d: position_accessor(d).update(count=2))


def _remote_uri(tmp_path):
    return skin01(tmp_path, lambda d: d["buffers"][0].update(uri="https://example.com/a.bin"),
                  with_bin=False)


def _file_uri(tmp_path):
    return skin01(tmp_path, lambda d: d["buffers"][0].update(uri="file:///etc/passwd"),
                  with_bin=False)


def _missing_bin(tmp_path):
    return skin01(tmp_path, with_bin=False)


def _draco_required(tmp_path):
    def edit(doc):
        doc["extensionsUsed"] = doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    return skin01(tmp_path, edit)


def _nothing_to_bake(tmp_path):
    return KHRONOS / "SimpleMorph.gltf"


BAD_INPUTS = [
    (_truncated_gltf, 65, "invalid JSON"),
    (_truncated_glb, 65, "truncated GLB"),
    (_bad_offset, 65, "bytes of bufferView"),
    (_count_beyond_buffer, 65, "1000 elements need"),
    (_indices_out_of_range, 65, "out of range for 2 vertices"),
    (_remote_uri, 65, "remote URI"),
    (_file_uri, 65, "remote URI"),
    (_missing_bin, 66, "not found"),
    (_draco_required, 69, "KHR_draco_mesh_compression is not supported"),
    (_nothing_to_bake, 65, "nothing to bake"),
]


@pytest.mark.parametrize("make, code, problem", BAD_INPUTS, ids=lambda v: getattr(v, "__name__",
                                                                                    None))
def test_bad_input_is_one_line_error_and_no_output(make, code, problem, tmp_path):
    source = make(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    result = run_cli("bake", source, out / "baked.glb", "--progress", "none")
    assert result.returncode == code, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"volskin: error: {source}: ")
    assert problem in lines[0]
    assert "Traceback" not in result.stderr
    assert list(out.iterdir()) == []


def test_glb_input_bakes_like_the_gltf(tmp_path):
    path, _ = glb_sample(tmp_path)
    run_cli("bake", path, tmp_path / "a.usda", "--method", "none", "--progress", "none",
            check=True)
    run_cli("bake", SKIN_01.with_suffix(".gltf"), tmp_path / "b.usda", "--method", "none",
            "--progress", "none", check=True)
    a, b = (_without_provenance(tmp_path / name) for name in ("a.usda", "b.usda"))
    assert a == b and "timeSamples" in a  # only the recorded input (name, hash) differs


def _without_provenance(path) -> str:
    from pxr import Sdf

    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    assert layer.customLayerData["volskin"]["input_sha256"]
    layer.customLayerData = {}
    return layer.ExportToString()


def test_unknown_animation_is_an_error(tmp_path):
    result = run_cli("bake", SKIN_01.with_suffix(".gltf"), tmp_path / "o.glb", "--animation",
                     "walk")
    assert result.returncode == 65 and "no animation named 'walk'" in result.stderr
    assert not (tmp_path / "o.glb").exists()


def test_rigged_simple_agrees_with_its_usdz_twin(tmp_path):
    """Same skinned positions as the Reality Converter usdz at the frames where both files pose
    the joints alike (the animation's end keys, frames 1 and 50).

    Conventions made explicit: glTF frame f (f/24 s) is USD time code f; the usdz mesh points
    are in the mesh's own space, so they go through its local-to-world transform (the Z_UP
    xform and the armature); both stages are Y-up, 1 m per unit. The converter also dropped the
    root joint's translation from the SkelAnimation (rest (0, 0, -4.18), animated (0, 0, 0)),
    which moves the whole usdz body rigidly by that difference; it is taken from the usdz's
    own data, not fitted.
    """
    usdz = USD_WG / "RiggedSimple.usdz"
    run_cli("bake", KHRONOS / "RiggedSimple.gltf", tmp_path / "g.usda", "--method", "none",
            "--progress", "none", check=True)
    run_cli("bake", usdz, tmp_path / "u.usda", "--method", "none", "--progress", "none",
            check=True)
    gltf_stage = Usd.Stage.Open(str(tmp_path / "g.usda"))
    usd_stage = Usd.Stage.Open(str(tmp_path / "u.usda"))
    for stage in (gltf_stage, usd_stage):
        assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1
    (g_prim,) = [p for p in gltf_stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    (u_prim,) = [p for p in usd_stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    source = Usd.Stage.Open(str(usdz))
    skeleton = next(UsdSkel.Skeleton(p) for p in source.Traverse() if p.IsA(UsdSkel.Skeleton))
    anim = next(UsdSkel.Animation(p) for p in source.Traverse() if p.IsA(UsdSkel.Animation))
    rest_root = np.array(skeleton.GetRestTransformsAttr().Get()[0])[3, :3]
    skel_world = np.array(UsdGeom.XformCache(1).GetLocalToWorldTransform(skeleton.GetPrim()))
    dropped = (np.array(anim.GetTranslationsAttr().Get(1)[0]) - rest_root) @ skel_world[:3, :3]

    def usd_world(time):
        matrix = np.array(UsdGeom.XformCache(time).GetLocalToWorldTransform(u_prim))
        points = np.array(UsdGeom.Mesh(u_prim).GetPointsAttr().Get(time), np.float64)
        return points @ matrix[:3, :3] + matrix[3, :3] - dropped

    # 160 split usdz points vs 96 glTF points: match each by nearest rest position.
    g_rest = Reference(KHRONOS / "RiggedSimple.gltf")
    rest = g_rest.accessor(g_rest.gltf.meshes[0].primitives[0].attributes.POSITION)
    u_rest = np.array(UsdGeom.Mesh(source.GetPrimAtPath(
        u_prim.GetPath())).GetPointsAttr().Get(), np.float64)
    distance, nearest = cKDTree(rest).query(u_rest)  # both rest shapes are authored Z-up
    assert distance.max() < 1e-5 and len(u_rest) == 160 and len(rest) == 96
    for time in (1.0, 50.0):
        expected = np.array(UsdGeom.Mesh(g_prim).GetPointsAttr().Get(time), np.float64)[nearest]
        diagonal = np.linalg.norm(expected.max(axis=0) - expected.min(axis=0))
        assert np.abs(usd_world(time) - expected).max() < 1e-5 * diagonal

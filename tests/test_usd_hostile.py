"""Hostile USD input through the real CLI (issue 13): every numeric input checked, malformed
influences and topology named, degenerate geometry baked as skinned, missing layers refused,
corrupt crate files and deep hierarchies refused without a crash."""

from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from conftest import KHRONOS, SAMPLES
from make_samples import write_character
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
from test_bad_input import assert_clean_failure, edited_character

NAN, INF = float("nan"), float("inf")
ARM, SKELETON, ANIM = "/Character/Arm", "/Character/Skeleton", "/Character/Skeleton/Anim"


def _binding(stage):
    return UsdSkel.BindingAPI(stage.GetPrimAtPath(ARM))


def _anim(stage):
    return UsdSkel.Animation(stage.GetPrimAtPath(ANIM))


def _skeleton(stage):
    return UsdSkel.Skeleton(stage.GetPrimAtPath(SKELETON))


def _mesh(stage):
    return UsdGeom.Mesh(stage.GetPrimAtPath(ARM))


def _edit_array(attr, edit, dtype):
    values = np.array(attr.Get(), dtype=dtype)
    attr.Set(type(attr.Get()).FromNumpy(np.ascontiguousarray(edit(values))))


def _points(stage, edit):
    _edit_array(_mesh(stage).GetPointsAttr(), lambda p: edit(p).astype(np.float32), np.float32)


def _face_indices(stage, edit):
    _edit_array(_mesh(stage).GetFaceVertexIndicesAttr(), lambda i: edit(i).astype(np.int32),
                np.int32)


def _set_index(position, value):
    def edit(values):
        values[position] = value
        return values
    return edit


def _sparse_animation(stage):
    """The animation drives only j0/j1, and restTransforms cover only one of two joints."""
    anim = _anim(stage)
    anim.GetJointsAttr().Set(Vt.TokenArray(["j0/j1"]))
    for attr, value in ((anim.GetRotationsAttr(), Vt.QuatfArray([Gf.Quatf(1)])),
                        (anim.GetTranslationsAttr(), Vt.Vec3fArray([Gf.Vec3f(1, 0, 0)]))):
        for time in attr.GetTimeSamples():
            attr.Set(value, time)
    anim.GetScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)]))
    _skeleton(stage).GetRestTransformsAttr().Set(Vt.Matrix4dArray([Gf.Matrix4d(1)]))


def _time_sampled_points(stage):
    attr = _mesh(stage).GetPointsAttr()
    points = np.array(attr.Get(), np.float32)
    attr.Set(Vt.Vec3fArray.FromNumpy(points), 1)
    points[3] = NAN
    attr.Set(Vt.Vec3fArray.FromNumpy(points), 7)


# defect: (edit, prim, attribute words in the message)
REFUSED = {
    "NaN animation rotation": (
        lambda st: _anim(st).GetRotationsAttr().Set(
            Vt.QuatfArray([Gf.Quatf(NAN, 0, 0, 0)] * 2), 5), ANIM, "rotations at time 5"),
    "overflowing animation quaternion": (
        lambda st: _anim(st).GetRotationsAttr().Set(
            Vt.QuatfArray([Gf.Quatf(1, -1.7e38, 0, 0), Gf.Quatf(1)]), 2), ANIM,
        "rotations at time 2: 1 quaternions have overflowing length"),
    "Inf animation translation": (
        lambda st: _anim(st).GetTranslationsAttr().Set(
            Vt.Vec3fArray([Gf.Vec3f(INF, 0, 0)] * 2), 3), ANIM, "translations at time 3"),
    "NaN animation scale": (
        lambda st: _anim(st).GetScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(NAN, 1, 1)] * 2)),
        ANIM, "scales"),
    "NaN blend shape weight": (
        lambda st: (_anim(st).CreateBlendShapesAttr().Set(Vt.TokenArray(["smile"])),
                    _anim(st).CreateBlendShapeWeightsAttr().Set(Vt.FloatArray([NAN]), 2)),
        ANIM, "blendShapeWeights at time 2"),
    "NaN bindTransforms": (
        lambda st: _skeleton(st).GetBindTransformsAttr().Set(
            Vt.Matrix4dArray([Gf.Matrix4d(1), Gf.Matrix4d(NAN)])), SKELETON, "bindTransforms"),
    "singular bindTransforms": (
        lambda st: _skeleton(st).GetBindTransformsAttr().Set(
            Vt.Matrix4dArray([Gf.Matrix4d(1), Gf.Matrix4d(0)])), SKELETON,
        "bindTransforms[1] (j0/j1) is singular"),
    "NaN restTransforms": (
        lambda st: _skeleton(st).GetRestTransformsAttr().Set(
            Vt.Matrix4dArray([Gf.Matrix4d(INF)] * 2)), SKELETON, "restTransforms"),
    "short restTransforms under a sparse animation": (
        _sparse_animation, SKELETON, "restTransforms has 1 entries for 2 joints"),
    "NaN xformOp on the mesh": (
        lambda st: UsdGeom.Xformable(st.GetPrimAtPath(ARM)).AddTranslateOp().Set(
            Gf.Vec3d(NAN, 0, 0)), ARM, "xformOps"),
    "NaN xformOp on the SkelRoot": (
        lambda st: UsdGeom.Xformable(st.GetPrimAtPath("/Character")).AddScaleOp().Set(
            Gf.Vec3f(1, INF, 1), 4), "/Character:", "xformOps"),
    "zero scale on the mesh": (
        lambda st: UsdGeom.Xformable(st.GetPrimAtPath(ARM)).AddScaleOp().Set(
            Gf.Vec3f(0, 0, 0)), ARM, "singular"),
    "NaN geomBindTransform": (
        lambda st: _binding(st).CreateGeomBindTransformAttr().Set(Gf.Matrix4d(NAN)), ARM,
        "primvars:skel:geomBindTransform"),
    "NaN time-sampled point": (_time_sampled_points, ARM, "points at time 2 are not finite"),
    "NaN normal": (
        lambda st: _mesh(st).CreateNormalsAttr().Set(
            Vt.Vec3fArray([Gf.Vec3f(0, NAN, 1)] * len(_mesh(st).GetPointsAttr().Get()))),
        ARM, "normals are not finite"),
    "faceVertexIndices out of range": (
        lambda st: _face_indices(st, _set_index(5, 100000)), ARM, "faceVertexIndices", "100000"),
    "negative faceVertexIndices": (
        lambda st: _face_indices(st, _set_index(0, -3)), ARM, "faceVertexIndices", "-3"),
    "jointWeights shorter than jointIndices": (
        lambda st: _edit_array(_binding(st).GetJointWeightsPrimvar().GetAttr(),
                               lambda w: w[:-3], np.float32),
        ARM, "primvars:skel:jointIndices has 804 values but primvars:skel:jointWeights has 801"),
    "jointIndices shorter than jointWeights": (
        lambda st: _edit_array(_binding(st).GetJointIndicesPrimvar().GetAttr(),
                               lambda i: i[:-1], np.int32),
        ARM, "primvars:skel:jointIndices has 803 values"),
    "points shorter than the influences": (
        lambda st: _points(st, lambda p: p[:-4]), ARM, "for 398 points × 2 influences"),
    "elementSize mismatch": (
        lambda st: _binding(st).GetJointWeightsPrimvar().SetElementSize(4), ARM,
        "jointWeights elementSize 4 differs from primvars:skel:jointIndices elementSize 2"),
    "unknown skinning method": (
        lambda st: _binding(st).CreateSkinningMethodAttr().Set("bogus"), ARM,
        "skel:skinningMethod 'bogus'"),
}


@pytest.mark.parametrize("defect", sorted(REFUSED))
def test_hostile_usd_is_refused(defect, tmp_path, cli):
    edit, *needles = REFUSED[defect]
    source = edited_character(tmp_path, edit)
    out = tmp_path / "out.usdc"
    result = cli("bake", source, out, "--method", "none", "--progress", "none")
    assert_clean_failure(result, out, 65, f"{source}:", *needles)


def _baked_points(path, prim=ARM):
    stage = Usd.Stage.Open(str(path))
    attr = stage.GetPrimAtPath(prim).GetAttribute("points")
    return np.array([np.array(attr.Get(t)) for t in attr.GetTimeSamples()])


def test_static_skeleton_still_bakes_at_the_default_time(tmp_path, cli):
    """No animation and no time samples: one frame at USD's default time (NaN), as before."""
    source = tmp_path / "static.usda"
    source.write_text("".join(line for line in (SAMPLES / "elbow.usda").read_text()
                              .splitlines(keepends=True) if "animationSource" not in line))
    out = tmp_path / "out.usda"
    result = cli("bake", source, out, "--progress", "none")
    assert result.returncode == 0, result.stderr
    stage = Usd.Stage.Open(str(out))
    assert np.isfinite(np.array(stage.GetPrimAtPath(ARM).GetAttribute("points").Get())).all()


def test_unused_out_of_range_joint_index_names_joint_zero(tmp_path, cli):
    """As in glTF: a slot with weight 0 may hold any index; it is read as joint 0."""
    def unused_slots(stage, value):
        binding = _binding(stage)
        weights = np.array(binding.GetJointWeightsPrimvar().Get())
        assert (weights == 0).sum() > 10
        _edit_array(binding.GetJointIndicesPrimvar().GetAttr(),
                    lambda i: np.where(weights == 0, value, i), np.int32)

    (tmp_path / "hostile").mkdir()
    (tmp_path / "reference").mkdir()
    hostile = edited_character(tmp_path / "hostile", lambda st: unused_slots(st, 57))
    reference = edited_character(tmp_path / "reference", lambda st: unused_slots(st, 0))
    for source in (hostile, reference):
        run = cli("bake", source, source.with_suffix(".out.usdc"), "--method", "none", "--quiet")
        assert run.returncode == 0, run.stderr
    assert np.array_equal(_baked_points(hostile.with_suffix(".out.usdc")),
                          _baked_points(reference.with_suffix(".out.usdc")))


def _repeat_first_index(stage):
    counts = np.array(_mesh(stage).GetFaceVertexCountsAttr().Get())
    starts = np.cumsum(counts) - counts
    _face_indices(stage, lambda i: i[starts].repeat(counts))


DEGENERATE = {
    "all points equal": (lambda st: _points(st, lambda p: p * 0 + 1), "all bind-pose points"),
    "zero geomBindTransform": (
        lambda st: _binding(st).CreateGeomBindTransformAttr().Set(Gf.Matrix4d(0)),
        "singular geomBindTransform"),
    "repeated-index faces": (_repeat_first_index, "no face has area"),
    "collinear points (zero-area faces)": (lambda st: _points(st, lambda p: p * [1, 0, 0]),
                                           "no face has area"),
}


@pytest.mark.parametrize("case", sorted(DEGENERATE))
def test_degenerate_mesh_is_baked_as_skinned(case, tmp_path, cli):
    edit, reason = DEGENERATE[case]
    source = edited_character(tmp_path, edit)
    out, plain, report = tmp_path / "out.usdc", tmp_path / "plain.usdc", tmp_path / "r.json"
    result = cli("bake", source, out, "--report", report, "--progress", "none")
    assert result.returncode == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "baked as skinned" in warnings[0] and reason in warnings[0]
    mesh = json.loads(report.read_text())["meshes"][0]
    assert mesh["corrected"] is False and reason in mesh["uncorrected_reason"]
    assert cli("bake", source, plain, "--method", "none", "--quiet").returncode == 0
    assert np.array_equal(_baked_points(out), _baked_points(plain))


def test_region_without_area_stays_skinned_and_the_rest_is_corrected(tmp_path, cli):
    """Faces of the first joint's half collapse to repeated indices: holding each zone, that one
    has no rest volume and is left alone, the other one is still corrected."""
    def collapse_first_half(stage):
        counts = np.array(_mesh(stage).GetFaceVertexCountsAttr().Get())
        starts = np.cumsum(counts) - counts
        half = len(counts) // 2

        def edit(indices):
            indices[:starts[half]] = indices[starts[:half]].repeat(counts[:half])
            return indices
        _face_indices(stage, edit)

    source = edited_character(tmp_path, collapse_first_half)
    out, report = tmp_path / "out.usda", tmp_path / "r.json"
    result = cli("bake", source, out, "--report", report, "--report-frames", "--progress", "none",
                 "--hold", "each")
    assert result.returncode == 0, result.stderr
    assert "without rest volume stay as skinned" in result.stderr
    frames = json.loads(report.read_text())["meshes"][0]["per_frame"]
    reasons = {r["reason"] for f in frames for r in f["constraints"] if not r["corrected"]}
    assert reasons == {"zero rest volume"}
    assert any(r["corrected"] for f in frames for r in f["constraints"])
    assert np.isfinite(_baked_points(out)).all()


def test_zones_without_rest_volume_in_many_meshes_are_one_warning(tmp_path, cli):
    """Three meshes with a collapsed half each: one warning line names them all (a character
    of a thousand such parts printed a thousand lines)."""
    def collapse_and_copy(stage):
        counts = np.array(_mesh(stage).GetFaceVertexCountsAttr().Get())
        half = len(counts) // 2
        indices = np.array(_mesh(stage).GetFaceVertexIndicesAttr().Get())
        first = int(counts[:half].sum())
        indices[:first] = indices[0]
        _face_indices(stage, lambda _: indices)
        layer = stage.GetRootLayer()
        for k in (1, 2):
            assert Sdf.CopySpec(layer, ARM, layer, f"{ARM}{k}")

    source = edited_character(tmp_path, collapse_and_copy)
    result = cli("bake", source, tmp_path / "out.usdc", "--progress", "none")
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if "without rest volume" in line]
    assert len(lines) == 1 and "in 3 mesh(es)" in lines[0], result.stderr
    assert all(f"{ARM}{k} (" in lines[0] for k in ("", 1, 2)), lines[0]


@pytest.mark.parametrize("arc", ["sublayer", "reference", "payload"])
def test_missing_layer_is_refused_unless_allowed(arc, tmp_path, cli):
    source = write_character(tmp_path / "shot.usda")
    stage = Usd.Stage.Open(str(source))
    layer = stage.GetRootLayer()
    if arc == "sublayer":
        layer.subLayerPaths.append("./gone_layer.usda")
    else:
        prim = stage.DefinePrim("/Character/Prop")
        arcs = prim.GetReferences() if arc == "reference" else prim.GetPayloads()
        (arcs.AddReference if arc == "reference" else arcs.AddPayload)("./gone_layer.usda",
                                                                        "/Prop")
    layer.Save()
    out = tmp_path / "out.usdc"
    result = cli("bake", source, out, "--method", "none", "--progress", "none")
    assert_clean_failure(result, out, 66, f"{source}:", "missing layer", "gone_layer.usda")
    allowed = cli("bake", source, out, "--method", "none", "--progress", "none",
                  "--allow-missing-layers")
    assert allowed.returncode == 0, allowed.stderr
    assert "volskin: warning: missing layer ignored" in allowed.stderr
    assert len(_baked_points(out)) == 24


def test_deep_hierarchy_is_refused_before_native_traversal(tmp_path, cli):
    source = tmp_path / "deep.usda"
    depth = 5000  # far past the cap; 50k crashed the XformCache before the cap
    source.write_text("#usda 1.0\n" + 'def Xform "p" {\n' * depth + "}\n" * depth)
    out = tmp_path / "out.usdc"
    result = cli("bake", source, out)
    assert_clean_failure(result, out, 65, f"{source}:", "deeper than 1000 levels")


def _flip(data: bytes, offset: int) -> bytes:
    flipped = bytearray(data)
    flipped[offset] ^= 0xFF
    return bytes(flipped)


def test_bit_flipped_crate_files_are_baked_or_refused(tmp_path):
    """Every corruption of a real usdc either bakes or is bad input (65): never an internal
    error, a traceback or a hang. Offsets spread over the whole file, plus known ones that
    raised Tf errors after the stage opened (crate values, property specs)."""
    good = tmp_path / "good.usdc"
    Usd.Stage.Open(str(SAMPLES / "elbow.usda")).Export(str(good))
    data = good.read_bytes()
    offsets = sorted({*range(0, len(data), len(data) // 10), 149, 5684, 5833, 7180, 7539})

    def bake(offset):
        source = tmp_path / f"flip{offset}.usdc"
        source.write_bytes(_flip(data, offset))
        out = tmp_path / f"out{offset}.usda"
        result = subprocess.run(
            [sys.executable, "-m", "volskin_cli", "bake", source, out, "--method", "none",
             "--quiet"], capture_output=True, text=True, errors="replace", timeout=120)
        return offset, source, out, result

    with ThreadPoolExecutor(max_workers=2) as pool:
        outcomes = list(pool.map(bake, offsets))
    for offset, source, out, result in outcomes:
        errors = [line for line in result.stderr.splitlines() if line.startswith("volskin:")]
        assert result.returncode in (0, 65), (offset, result.stderr[-500:])
        assert "Traceback" not in result.stderr, offset
        if result.returncode:
            assert len(errors) == 1 and str(source) in errors[0], (offset, errors)
            assert not out.exists()
    codes = {result.returncode for *_, result in outcomes}
    assert codes == {0, 65}


def _decoding_bomb(tmp_path, elements: int):
    """A real usdc whose faceVertexIndices declare ``elements`` values: the crate stores an
    array's length before its compressed bytes, so this small file decodes to gigabytes."""
    good = tmp_path / "good.usdc"
    stage = Usd.Stage.Open(str(SAMPLES / "elbow.usda"))
    stage.Export(str(good))
    count = len(_mesh(stage).GetFaceVertexIndicesAttr().Get())
    data = bytearray(good.read_bytes())
    declared = struct.pack("<Q", count)
    assert data.count(declared) == 1  # the length field, and nothing else, holds this value
    at = data.index(declared)
    data[at:at + 8] = struct.pack("<Q", elements)
    bomb = tmp_path / "bomb.usdc"
    bomb.write_bytes(bytes(data))
    return bomb


_PEAK_RSS = """import resource, subprocess, sys
result = subprocess.run(sys.argv[1:], capture_output=True, text=True)
sys.stderr.write(result.stderr)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss // 1024)
sys.exit(result.returncode)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux enforces RLIMIT_DATA")
def test_decoding_bomb_is_refused_within_the_memory_cap(tmp_path):
    """12 GB declared in a 7 KB file: refused as bad input, and the process never holds more
    than the cap (its peak resident memory, measured by the parent)."""
    bomb = _decoding_bomb(tmp_path, 3 * 10**9)
    assert bomb.stat().st_size < 20_000
    out = tmp_path / "out.usdc"
    result = subprocess.run(
        [sys.executable, "-c", _PEAK_RSS, sys.executable, "-m", "volskin_cli", "bake", bomb,
         out, "--max-memory", "1G"], capture_output=True, text=True, timeout=120)
    assert_clean_failure(result, out, 65, f"{bomb}:", "USD error while reading")
    peak_mib = int(result.stdout.split()[-1])
    assert peak_mib < 1024, peak_mib


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux enforces RLIMIT_DATA")
def test_input_over_the_memory_cap_names_the_file_and_the_cap(tmp_path):
    """A 600-byte glTF declaring 40M zero-filled points (under glTF's own decoded-bytes cap)
    takes 1.3 GB to decode: under an 800 MiB cap it is one line naming the file and the cap,
    and the process stays small."""
    count = 40_000_000
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
           "nodes": [{"mesh": 0, "skin": 0}, {"name": "j"}], "skins": [{"joints": [1]}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "JOINTS_0": 1,
                                                      "WEIGHTS_0": 2}}]}],
           "accessors": [{"componentType": 5126, "count": count, "type": "VEC3",
                          "min": [0, 0, 0], "max": [0, 0, 0]},
                         {"componentType": 5121, "count": count, "type": "VEC4"},
                         {"componentType": 5126, "count": count, "type": "VEC4"}]}
    source = tmp_path / "zeros.gltf"
    source.write_text(json.dumps(doc))
    out = tmp_path / "out.usdc"
    result = subprocess.run(
        [sys.executable, "-c", _PEAK_RSS, sys.executable, "-m", "volskin_cli", "bake", source,
         out, "--max-memory", "800M"], capture_output=True, text=True, timeout=300)
    assert_clean_failure(result, out, 65, f"{source}:",
                         "more memory than the cap (800 MiB; --max-memory raises it)")
    assert int(result.stdout.split()[-1]) < 800


@pytest.mark.parametrize("size, problem", [
    ("1X", "not a size"), ("-5G", "not a size"), ("0", "not a size"), ("G", "not a size"),
    ("256M", "below the 512 MiB a bake needs to run at all")])
def test_malformed_memory_cap_is_a_usage_error(size, problem, tmp_path, cli):
    """Under a cap below what the process holds before reading anything, every allocation
    fails, and usd-core does not survive all of them: such caps are refused up front."""
    out = tmp_path / "out.usdc"
    result = cli("bake", SAMPLES / "elbow.usda", out, "--max-memory", size)
    assert_clean_failure(result, out, 2, "--max-memory", problem)


def test_usd_default_frame_range_is_capped_without_building_it(tmp_path, cli):
    def huge_range(stage):
        stage.SetEndTimeCode(1e9)
        rotations = _anim(stage).GetRotationsAttr()
        rotations.Set(rotations.Get(24), 1e9)

    source = edited_character(tmp_path, huge_range)
    out = tmp_path / "out.usdc"
    result = cli("bake", source, out, "--method", "none")
    assert_clean_failure(result, out, 65, f"{source}:", "default frame set",
                         "1,000,000,000 frames exceed the limit of 100,000", "--max-frames")


@pytest.mark.parametrize("key,value", [("framesPerSecond", "inf"), ("timeCodesPerSecond", "inf"),
                                       ("startTimeCode", "-inf"), ("metersPerUnit", "-1")])
def test_bad_stage_timing_is_refused(key, value, tmp_path, cli):
    text = re.sub(rf"{key} = [^\n]*", f"{key} = {value}", (SAMPLES / "elbow.usda").read_text())
    source = tmp_path / "timing.usda"
    source.write_text(text)
    out = tmp_path / "out.usdc"
    result = cli("bake", source, out, "--method", "none", "--progress", "none")
    assert_clean_failure(result, out, 65, f"{source}:", f"stage metadata {key}")


def test_huge_stage_range_with_few_samples_bakes_only_those_frames(tmp_path, cli):
    source = edited_character(tmp_path, lambda st: st.SetEndTimeCode(1e12))
    out = tmp_path / "out.usdc"
    result = cli("bake", source, out, "--method", "none", "--quiet")
    assert result.returncode == 0, result.stderr
    assert len(_baked_points(out)) == 24


def test_max_frames_caps_default_and_explicit_frame_sets(tmp_path, cli):
    source = SAMPLES / "elbow.usda"
    out = tmp_path / "out.usdc"
    result = cli("bake", source, out, "--method", "none", "--max-frames", "10")
    assert_clean_failure(result, out, 65, f"{source}:", "24 frames exceed the limit of 10")
    explicit = cli("bake", source, out, "--frames", "1-11", "--max-frames", "10")
    assert explicit.returncode == 2 and "--frames" in explicit.stderr
    assert "11 frames exceed the limit of 10" in explicit.stderr and not out.exists()
    # The flag raises the cap, whatever its position on the command line.
    assert cli("bake", source, out, "--frames", "1-3", "--max-frames", "3", "--method",
               "none", "--quiet").returncode == 0


def test_gltf_default_range_goes_through_the_same_cap(tmp_path, cli):
    glb = KHRONOS / "RiggedSimple.gltf"
    out = tmp_path / "out.usdc"
    result = cli("bake", glb, out, "--method", "none", "--max-frames", "5")
    assert_clean_failure(result, out, 65, f"{glb}:", "frames exceed the limit of 5")


def test_long_frame_spec_is_refused_while_parsing(tmp_path, cli):
    spec = ",".join(["1-99999999x0.5"] * 21)[:299]
    out = tmp_path / "out.usdc"
    result = cli("bake", SAMPLES / "elbow.usda", out, "--frames", spec)
    assert result.returncode == 2 and "exceed the limit of 100,000" in result.stderr
    assert not out.exists()


def _one_error_line(result) -> str:
    errors = [line for line in result.stderr.splitlines() if line.startswith("volskin:")]
    assert len(errors) == 1 and errors[0].startswith("volskin: error:"), result.stderr[-2000:]
    return errors[0]


def test_native_crash_gives_one_line_on_stderr():
    code = ("from volskin_cli._crash import report_native_crashes\n"
            "report_native_crashes()\n"
            "import ctypes\n"
            "ctypes.string_at(0)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode != 0
    assert "native crash (Segmentation fault)" in _one_error_line(result)
    assert "Fatal Python error" not in result.stderr


def test_known_upstream_crash_decoding_crate_joint_weights(tmp_path):
    """Known upstream crash (usd-core 26.11): one flipped byte in the crate-encoded
    jointWeights of the bundled elbow segfaults inside USD's value decoding, where Python
    cannot catch it. The farm still gets one volskin line and a non-zero code, and no output.
    """
    good = tmp_path / "good.usdc"
    Usd.Stage.Open(str(SAMPLES / "elbow.usda")).Export(str(good))
    source = tmp_path / "crash.usdc"
    source.write_bytes(_flip(good.read_bytes(), 5674))
    out = tmp_path / "out.usdc"
    result = subprocess.run(
        [sys.executable, "-m", "volskin_cli", "bake", source, out, "--method", "none"],
        capture_output=True, text=True, errors="replace", timeout=120)
    assert result.returncode != 0
    _one_error_line(result)
    assert not out.exists()


# Text edits of the bundled elbow: a value of the wrong type where numbers belong.
WRONG_TYPES = {
    "string points": (r"point3f\[\] points = \[[^\]]*\]", 'string points = "oops"', ARM,
                      "points holds a str value, expected point3f[]"),
    "float faceVertexIndices": (r"int\[\] faceVertexIndices = \[", "float[] faceVertexIndices = [",
                                ARM, "faceVertexIndices holds a FloatArray value"),
    "float bindTransforms": (r"uniform matrix4d\[\] bindTransforms = \[[^\n]*\]",
                             "uniform float[] bindTransforms = [1, 2]", SKELETON,
                             "bindTransforms holds a FloatArray value, expected matrix4d[]"),
    "string rotations": (r"quatf\[\] rotations.timeSamples = \{[^}]*\}",
                         'string rotations = "spin"', ANIM, "rotations holds a str value"),
}


@pytest.mark.parametrize("case", sorted(WRONG_TYPES))
def test_values_of_the_wrong_type_are_refused(case, tmp_path, cli):
    pattern, replacement, prim, needle = WRONG_TYPES[case]
    text, count = re.subn(pattern, replacement, (SAMPLES / "elbow.usda").read_text(), count=1)
    assert count == 1
    source = tmp_path / "typed.usda"
    source.write_text(text)
    out = tmp_path / "out.usdc"
    result = cli("bake", source, out, "--method", "none", "--progress", "none")
    assert_clean_failure(result, out, 65, f"{source}:", prim, needle)


def test_parse_error_whose_text_is_not_utf8_is_bad_input(tmp_path, cli):
    """usd-core quotes the offending bytes of a .usda in its error, and Python cannot read
    that text back (found by the atheris harness): still one line and exit 65."""
    text = (SAMPLES / "elbow.usda").read_bytes()
    source = tmp_path / "garbled.usda"
    source.write_bytes(text.replace(b"prepend apiSchemas", b"\xff\xffepend apiSchemas", 2))
    out = tmp_path / "out.usda"
    assert_clean_failure(cli("bake", source, out), out, 65, f"{source}:",
                         "message that is not UTF-8 text")


def test_skeleton_joints_of_an_unknown_type_are_bad_input(tmp_path, cli):
    """A typo'd type name gives an unregistered value, which usd-core's own API rejects with
    a Python ArgumentError (found by the atheris harness): checked before any use."""
    text = (SAMPLES / "elbow.usda").read_text()
    source = tmp_path / "typo.usda"
    source.write_text(text.replace("uniform token[] joints", "uniform noken[] joints", 1))
    out = tmp_path / "out.usda"
    assert_clean_failure(cli("bake", source, out), out, 65, f"{source}:",
                         "/Character/Skeleton: joints holds a UnregisteredValue value")


def test_composition_errors_met_while_writing_name_the_input(tmp_path, cli):
    """A relationship where the schema has an attribute composes with an error only when the
    whole stage is flattened for the output (found by the atheris harness): bad input, 65."""
    text = (SAMPLES / "elbow.usda").read_text()
    source = tmp_path / "rel.usda"
    source.write_text(text.replace("rel skel:animationSource = </Character/Skeleton/Anim>",
                                   "rel primvars:skel:jointWeights = </Character/Skeleton/Anim>",
                                   1))
    assert source.read_text() != text
    out = tmp_path / "out.usda"
    assert_clean_failure(cli("bake", source, out), out, 65, f"{source}:",
                         "USD error while reading", "is not an attribute")

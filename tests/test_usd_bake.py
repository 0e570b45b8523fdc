"""USD bake with --method none: golden parity with Pixar's baselines and UsdSkel.BakeSkinning."""

from __future__ import annotations

import hashlib
import shutil

import numpy as np
import pytest
from conftest import OPENUSD, SAMPLES, USD_WG, peak_rss_of_cli
from make_samples import Character, write_character
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
from usdcompare import compare_stages

BASELINES = ["lbs", "dqs", "blendshapesWithNormals"]


def bake_reference(source, tmp_path):
    """``UsdSkel.BakeSkinning`` on a copy of ``source``: the independent reference."""
    copy = tmp_path / f"reference_{source.name}"
    shutil.copy(source, copy)
    stage = Usd.Stage.Open(str(copy))
    assert UsdSkel.BakeSkinning(stage.Traverse())
    return stage


@pytest.mark.parametrize("name", BASELINES)
def test_matches_pixar_baseline_bit_for_bit(name, tmp_path, cli):
    out = tmp_path / f"{name}.usda"
    result = cli("bake", OPENUSD / "bakeSkinning" / f"{name}.usda", out, "--method", "none",
                 "--quiet")
    assert result.returncode == 0, result.stderr
    ours = Usd.Stage.Open(str(out))
    baseline = Usd.Stage.Open(str(OPENUSD / "bakeSkinning" / "baseline" / f"{name}.baked.usda"))
    compared = compare_stages(ours, baseline, atol=1e-6,
                              bitwise=("points", "normals", "extent", "xformOp:transform"))
    assert compared >= 17
    for prim in baseline.Traverse():
        assert ours.GetPrimAtPath(prim.GetPath()).GetTypeName() == prim.GetTypeName()


def test_baseline_metadata_and_self_contained(tmp_path, cli):
    source = OPENUSD / "bakeSkinning" / "lbs.usda"
    out = tmp_path / "sub" / "lbs.usdc"
    out.parent.mkdir()
    assert cli("bake", source, out, "-q").returncode == 0
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert layer.GetFileFormat().formatId == "usdc"
    assert not layer.GetCompositionAssetDependencies()
    stage = Usd.Stage.Open(layer)
    src = Usd.Stage.Open(str(source))
    assert stage.GetStartTimeCode() == src.GetStartTimeCode() == 1
    assert stage.GetEndTimeCode() == src.GetEndTimeCode() == 30
    assert stage.GetTimeCodesPerSecond() == src.GetTimeCodesPerSecond()
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.GetStageUpAxis(src)
    assert stage.GetPrimAtPath("/Root").GetTypeName() == "Xform"


@pytest.mark.parametrize("suffix,magic", [(".usda", b"#usda 1.0"), (".usdc", b"PXR-USDC"),
                                          (".usd", b"PXR-USDC")])
def test_format_follows_extension(suffix, magic, tmp_path, cli):
    out = tmp_path / f"elbow{suffix}"
    assert cli("bake", SAMPLES / "elbow.usda", out, "-q").returncode == 0
    assert out.read_bytes().startswith(magic)
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]


GENERATED = {
    "several_meshes_and_rigid": Character(extra_meshes=2, rigid_prim=True),
    "mesh_xform_and_geom_bind": Character(
        mesh_xform=np.array([[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 1, 0], [0.5, 2, -1, 1.0]]),
        geom_bind=np.array([[1.5, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0.1, 0.2, 0.3, 1.0]])),
    "dual_quaternion_twist": Character(skinning_method="dualQuaternion", twist_degrees=150.0,
                                       bones=3, influences=3, root_motion=(1.0, 0.5, 0.0)),
    "hard_skin": Character(blend=0.0, influences=1, bones=4),
}


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_generated_assets_match_bake_skinning(name, tmp_path, cli):
    source = write_character(tmp_path / f"{name}.usda", GENERATED[name])
    out = tmp_path / "out" / f"{name}.usdc"
    out.parent.mkdir()
    result = cli("bake", source, out, "--method", "none", "-q")
    assert result.returncode == 0, result.stderr
    reference = bake_reference(source, tmp_path)
    compared = compare_stages(Usd.Stage.Open(str(out)), reference,
                              bitwise=("points", "extent", "xformOp:transform"))
    assert compared >= 24


def test_moving_mesh_and_animated_geom_bind_match_bake_skinning(tmp_path, cli):
    """The reader asks once what cannot change in time: here the mesh's own xformOp, the
    skeleton's xformOp and the mesh's geomBindTransform are time-sampled (each alone would
    do), so every frame needs its own skel-to-mesh and bind transform, as
    UsdSkel.BakeSkinning gives them; a second mesh (its own joint order) moves with the
    skeleton only."""
    source = write_character(tmp_path / "moving.usda", Character(extra_meshes=1))
    stage = Usd.Stage.Open(str(source))
    arm = stage.GetPrimAtPath("/Character/Arm")
    translate = UsdGeom.Xformable(arm).AddTranslateOp()
    skeleton = UsdGeom.Xformable(stage.GetPrimAtPath("/Character/Skeleton")).AddRotateZOp()
    binding = UsdSkel.BindingAPI(arm)
    bind = binding.GetGeomBindTransformAttr() or binding.CreateGeomBindTransformAttr()
    for frame in range(1, 25):
        translate.Set(Gf.Vec3d(0.1 * frame, 0.0, -0.05 * frame), frame)
        skeleton.Set(2.0 * frame, frame)
        bind.Set(Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0.0, 0.02 * frame, 0.0)), frame)
    stage.GetRootLayer().Save()
    out = tmp_path / "out" / "moving.usdc"
    out.parent.mkdir()
    result = cli("bake", source, out, "--method", "none", "-q")
    assert result.returncode == 0, result.stderr
    reference = bake_reference(source, tmp_path)
    compared = compare_stages(Usd.Stage.Open(str(out)), reference,
                              bitwise=("points", "extent"))
    assert compared >= 48


@pytest.mark.parametrize("sample", ["elbow.usda", "candy_wrapper.usda"])
def test_bundled_samples_match_bake_skinning(sample, tmp_path, cli):
    out = tmp_path / sample
    assert cli("bake", SAMPLES / sample, out, "--method", "none", "-q").returncode == 0
    reference = bake_reference(SAMPLES / sample, tmp_path)
    assert compare_stages(Usd.Stage.Open(str(out)), reference, bitwise=("points",)) == 48


def test_instanced_and_inherited_bindings(tmp_path, cli):
    """A skinned character referenced twice as instances bakes each instance."""
    asset = write_character(tmp_path / "asset.usda", Character())
    shot = tmp_path / "shot.usda"
    stage = Usd.Stage.CreateNew(str(shot))
    for k in range(2):
        prim = stage.DefinePrim(f"/Crowd/Char{k}")
        prim.GetReferences().AddReference(asset.name)
        prim.SetInstanceable(True)
        UsdGeom.XformCommonAPI(prim).SetTranslate((3.0 * k, 0, 0))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(24)
    stage.GetRootLayer().Save()
    out = tmp_path / "shot_baked.usda"
    result = cli("bake", shot, out, "--method", "none", "-q")
    assert result.returncode == 0, result.stderr
    baked = Usd.Stage.Open(str(out))
    expected = Usd.Stage.Open(str(asset))
    UsdSkel.BakeSkinning(expected.Traverse())
    want = np.array(UsdGeom.Mesh.Get(expected, "/Character/Arm").GetPointsAttr().Get(24))
    for k in range(2):
        got = np.array(UsdGeom.Mesh.Get(baked, f"/Crowd/Char{k}/Arm").GetPointsAttr().Get(24))
        np.testing.assert_array_equal(got, want)


def test_frames_option_selects_exact_frames(tmp_path, cli):
    out = tmp_path / "lbs.usda"
    assert cli("bake", OPENUSD / "bakeSkinning" / "lbs.usda", out, "--frames", "1-9x4,30",
               "--method", "none", "-q").returncode == 0
    stage = Usd.Stage.Open(str(out))
    assert stage.GetAttributeAtPath("/Root/Mesh.points").GetTimeSamples() == [1, 5, 9, 30]
    baseline = Usd.Stage.Open(str(OPENUSD / "bakeSkinning" / "baseline" / "lbs.baked.usda"))
    for t in (1, 5, 9, 30):
        np.testing.assert_array_equal(
            np.array(stage.GetAttributeAtPath("/Root/Mesh.points").Get(t)),
            np.array(baseline.GetAttributeAtPath("/Root/Mesh.points").Get(t)))


def test_real_usdz_input(tmp_path, cli):
    out = tmp_path / "rigged.usdc"
    result = cli("bake", USD_WG / "RiggedSimple.usdz", out, "--method", "none", "-q")
    assert result.returncode == 0, result.stderr
    reference = bake_reference(USD_WG / "RiggedSimple.usdz", tmp_path)
    assert compare_stages(Usd.Stage.Open(str(out)), reference, bitwise=("points",)) > 0


def test_input_is_never_modified(tmp_path, cli):
    source = tmp_path / "elbow.usdc"
    Usd.Stage.Open(str(SAMPLES / "elbow.usda")).Export(str(source))
    digest = hashlib.sha256(source.read_bytes()).hexdigest()
    assert cli("bake", source, tmp_path / "out.usdc", "-q").returncode == 0
    assert hashlib.sha256(source.read_bytes()).hexdigest() == digest


def test_repeated_bakes_are_byte_identical(tmp_path, cli):
    for name in ("a.usdc", "b.usdc"):
        assert cli("bake", SAMPLES / "candy_wrapper.usda", tmp_path / name, "-q").returncode == 0
    assert (tmp_path / "a.usdc").read_bytes() == (tmp_path / "b.usdc").read_bytes()


def _signed_zero_clouds():
    """Point clouds whose bounds are often exactly zero, with -0 and +0 mixed in every order
    (a limb along an axis from the origin has such bounds), a few large, plus inf and NaN."""
    rng = np.random.default_rng(7)
    values = np.array([-0.0, 0.0, 1.5, -2.0, 3e-39, -3e-39], np.float32)  # with subnormals
    for trial in range(120):
        size = 150_000 if trial % 40 == 0 else int(rng.integers(1, 30))
        cloud = values[rng.integers(0, 6, (size, 3))]
        if trial % 2:
            cloud = np.abs(cloud) * np.where(rng.random((size, 3)) < 0.5, -1, 1).astype(
                np.float32)
        yield cloud
    yield np.array([[0.0, -np.inf, 1.0], [-0.0, 2.0, np.inf]], np.float32)
    yield np.array([[np.nan, 0.0, 1.0], [-0.0, 2.0, 3.0]], np.float32)


def test_extent_is_usd_compute_extent_bit_for_bit():
    from volskin_cli.skinning import compute_extent

    for cloud in _signed_zero_clouds():
        expected = np.array(UsdGeom.PointBased.ComputeExtent(Vt.Vec3fArray.FromNumpy(cloud)),
                            np.float32)
        assert compute_extent(cloud).tobytes() == expected.tobytes(), cloud[:4]


def test_vec3f_arrays_hold_the_bytes_from_numpy_gives():
    from volskin_cli.formats.usd.write import vec3f_array

    rng = np.random.default_rng(3)
    bits = rng.integers(0, 2**32, (5000, 3), dtype=np.uint64).astype(np.uint32)
    frames = bits.view(np.float32)  # every float32 pattern: NaN payloads, -0, subnormals
    for values in (frames, frames[::2], frames.T.copy().T, frames[:0]):
        expected = Vt.Vec3fArray.FromNumpy(values)
        got = vec3f_array(values)
        assert len(got) == len(expected)
        assert np.asarray(got).tobytes() == np.asarray(expected).tobytes()


# A mesh under a transform of its own: the points go to its space by a full product.
_PLACED = np.array([[0.0, 1.0, 0.0, 0.0], [-2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                    [0.5, -1.0, 3.0, 1.0]])


@pytest.mark.parametrize("mesh_xform", [None, _PLACED], ids=["identity", "placed"])
def test_a_baked_frame_is_authored_as_the_vtarray_it_was_skinned_into(tmp_path, mesh_xform):
    """The kernel's points, when the caller reuses them, are moved to the mesh's space in
    place and the writer authors that VtArray itself; otherwise, and for other points
    (corrected, float64), they go into a VtArray of their own.
    Either way the values are what ``to_mesh_space`` gives from a separate copy, and moving
    one frame in place leaves the next frames' skinning untouched."""
    from volskin_cli import read_scene
    from volskin_cli.formats.usd.write import native_points
    from volskin_cli.skinning import NativeSkinner

    source = write_character(tmp_path / "arm.usda", Character(frames=4, mesh_xform=mesh_xform))
    mesh = read_scene(source).meshes[0]
    assert np.array_equal(mesh.skel_to_mesh[0], np.eye(4)) == (mesh_xform is None)
    skinner = NativeSkinner(mesh)
    first = skinner.skin_points(1).copy()
    for frame in range(4):
        skinned = skinner.skin_points(frame)
        before = skinned.copy()
        expected = skinner.to_mesh_space(before, frame)
        apart = skinner.mesh_space_frame(skinned, frame)  # not reused: left as it was
        assert apart.base.obj is not skinned.base.obj and skinned.tobytes() == before.tobytes()
        kept = skinner.mesh_space_frame(skinned, frame, reuse=True)
        assert kept.base.obj is skinned.base.obj is native_points(kept)  # the very VtArray
        assert apart.tobytes() == kept.tobytes()
        assert kept.tobytes() == expected.tobytes() and not kept.flags.writeable
        corrected = skinner.mesh_space_frame(skinned.astype(np.float64) * 1.01, frame)
        assert corrected.tobytes() == skinner.to_mesh_space(
            skinned.astype(np.float64) * 1.01, frame).tobytes()
    assert skinner.skin_points(1).tobytes() == first.tobytes()
    copied = native_points(first)
    assert np.asarray(copied).tobytes() == first.tobytes()
    first[0] += 1.0  # a plain array is copied: the authored value does not follow it
    assert np.asarray(copied).tobytes() != first.tobytes()


def test_a_plain_bake_holds_each_frame_once(tmp_path):
    """Peak memory grows by one copy of the frames, not two (numpy frames and the VtArrays
    authored from them): measured as the growth between a 10- and a 130-frame bake of a
    30k-point arm, in fresh processes."""
    def peak(frames: int) -> int:
        source = write_character(tmp_path / f"arm{frames}.usdc",
                                 Character(rings=299, sides=100, frames=frames, bones=3))
        return peak_rss_of_cli("bake", source, tmp_path / "out.usdc", "--method", "none", "-q")

    frames_bytes = 120 * 300 * 100 * 12  # 120 more frames of 30,000 float32 points
    growth = peak(130) - peak(10)
    assert growth < 1.3 * frames_bytes, growth / frames_bytes  # 1.02-1.04 measured, 1.6-2.0 before


def _parts_on_one_skeleton(tmp_path, method: str, mesh_xform: np.ndarray | None = None,
                           own_space: bool = False):
    """The arm and three copies of its mesh on the same joints, each under its own
    geomBindTransform (one of them putting a bound point's coordinate at −0), all under
    ``mesh_xform``; with ``own_space`` one copy has a transform of its own on top."""
    source = write_character(tmp_path / f"parts_{method}.usda", Character(
        bones=3, influences=3, twist_degrees=120.0, skinning_method=method,
        mesh_xform=mesh_xform))
    stage = Usd.Stage.Open(str(source))
    arm = UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Arm"))
    rest = np.array(arm.GetPointsAttr().Get(), np.float32)
    binds = [Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0.1, 0.7, -0.3)),
             Gf.Matrix4d(1).SetRotate(Gf.Rotation(Gf.Vec3d(0, 0, 1), 30)),
             Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(-0.0, 0.1, 0.0))]
    # -0·1 + y·0 + z·0 − 0 is −0 where y, z < 0: a point at x = −0 with y, z below the axis
    corner = np.flatnonzero((rest[:, 0] == 0) & (rest[:, 1] < 0) & (rest[:, 2] < 0))[0]
    for k, bind in enumerate(binds):
        copy = stage.DefinePrim(f"/Character/Part{k}", "Mesh")
        for prop in arm.GetPrim().GetAuthoredProperties():
            if isinstance(prop, Usd.Attribute):
                target = copy.CreateAttribute(prop.GetName(), prop.GetTypeName(),
                                              prop.IsCustom(), prop.GetVariability())
                value = prop.Get()
                if prop.GetName() == "points" and k == 2:
                    value = rest.copy()
                    value[corner, 0] = -0.0
                    value = Vt.Vec3fArray.FromNumpy(value)
                target.Set(value)
                for key in ("interpolation", "elementSize"):
                    if prop.HasMetadata(key):
                        target.SetMetadata(key, prop.GetMetadata(key))
        copy.ApplyAPI(UsdSkel.BindingAPI)
        UsdSkel.BindingAPI(copy).CreateGeomBindTransformAttr(bind)
        if own_space and k == 1:
            matrix = Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0.25, -1.5, 0.75))
            if mesh_xform is None:
                UsdGeom.Xformable(copy).AddTransformOp().Set(matrix)
            else:
                copy.GetAttribute("xformOp:transform").Set(
                    matrix * Gf.Matrix4d(*np.asarray(mesh_xform).ravel()))
    stage.GetRootLayer().Save()
    return source


@pytest.mark.parametrize("method,mesh_xform,own_space", [
    ("classicLinear", None, False), ("classicLinear", None, True),
    ("dualQuaternion", _PLACED, True)], ids=["one-space", "one-own-space", "placed-own-space"])
def test_meshes_of_one_skeleton_skinned_in_one_call_match_bake_skinning(
        method, mesh_xform, own_space, tmp_path, cli):
    """Meshes on one skeleton's joints are skinned in one native call a frame, their points
    bound first, and taken to their meshes' spaces in one pass (volskin_cli.skinning.
    SkinGroup): the same bits as UsdSkel.BakeSkinning, which does each mesh on its own; the
    mesh whose bound point has a −0 coordinate, which the identity bind would turn into +0,
    is skinned alone."""
    from volskin_cli import read_scene
    from volskin_cli.skinning import NativeSkinner, SkeletonFrames, Skinning

    source = _parts_on_one_skeleton(tmp_path, method, mesh_xform, own_space)
    meshes = read_scene(source).meshes
    skeletons = SkeletonFrames.of_meshes(list(meshes))
    grouped = Skinning([NativeSkinner(m, None, s) for m, s in zip(meshes, skeletons)])
    sizes = sorted(len(members) for members, group in grouped.groups if group is not None)
    assert sizes == [len(meshes) - 1]  # all but the −0 one
    out = tmp_path / "out" / "parts.usdc"
    out.parent.mkdir()
    result = cli("bake", source, out, "--method", "none", "-q")
    assert result.returncode == 0, result.stderr
    compared = compare_stages(Usd.Stage.Open(str(out)), bake_reference(source, tmp_path),
                              bitwise=("points", "extent"))
    assert compared >= 24 * len(meshes)


def test_meshes_skinned_in_one_call_get_their_own_hybrid_and_blend_loss(tmp_path):
    """The hybrid kernel and the blend loss of a group, worked out over all its points at
    once, give each mesh the bits of its own."""
    from volskin_cli import read_scene
    from volskin_cli.model import HYBRID
    from volskin_cli.skinning import NativeSkinner, SkeletonFrames, Skinning

    meshes = list(read_scene(_parts_on_one_skeleton(tmp_path, "classicLinear")).meshes)
    skeletons = SkeletonFrames.of_meshes(meshes)
    grouped = Skinning([NativeSkinner(m, HYBRID, s) for m, s in zip(meshes, skeletons)])
    alone = [NativeSkinner(m, HYBRID) for m in meshes]
    assert any(group is not None for _, group in grouped.groups)
    for frame in (0, 12, 23):
        for (points, linear), loss, skinner in zip(grouped.skin(frame),
                                                   grouped.blend_loss(frame), alone):
            own_points, own_linear = skinner.skin_with_reference(frame)
            assert points.tobytes() == own_points.tobytes()
            assert linear.tobytes() == own_linear.tobytes()
            assert loss.tobytes() == skinner.blend_loss(frame).tobytes()
    twisted = grouped.skin(23)[0]
    assert not np.array_equal(twisted[0], twisted[1])  # the twist moved points off linear

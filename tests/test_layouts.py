"""The USD output layouts (flatten, over), provenance and clean point caches, read back with
usd-core and checked against usd-core's own validators and UsdSkel.BakeSkinning."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest
from conftest import OPENUSD, SAMPLES, USD_WG
from pxr import Sdf, Usd, UsdGeom, UsdSkel, UsdValidation
from usdcompare import compare_stages

LBS = OPENUSD / "bakeSkinning" / "lbs.usda"
USD_ASSETS = [SAMPLES / "elbow.usda", SAMPLES / "candy_wrapper.usda", LBS,
              OPENUSD / "bakeSkinning" / "dqs.usda",
              OPENUSD / "bakeSkinning" / "blendshapesWithNormals.usda",
              OPENUSD / "skinnedArm.usda", USD_WG / "RiggedSimple.usdz",
              USD_WG / "RiggedFigure.usdz"]


def validation_errors(stage: Usd.Stage) -> set[tuple[str, str]]:
    """(error name, prim path) of every error usd-core's registered validators report."""
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    found = set()
    for error in context.Validate(stage):
        if error.GetType() != UsdValidation.ValidationErrorType.Error:
            continue
        sites = [str(s.GetPrim().GetPath()) for s in error.GetSites() if s.IsPrim()]
        found.add((error.GetName(), sites[0] if sites else ""))
    return found


def composed_points(stage: Usd.Stage) -> dict:
    values = {}
    for prim in stage.Traverse():
        for name in ("points", "normals", "extent", "xformOp:transform"):
            attr = prim.GetAttribute(name)
            for time in attr.GetTimeSamples() if attr else ():
                values[(str(prim.GetPath()), name, time)] = np.array(attr.Get(time)).tobytes()
    return values


@pytest.mark.parametrize("source", USD_ASSETS, ids=lambda p: p.name)
@pytest.mark.parametrize("layout", ["flatten", "over"])
def test_outputs_have_no_validation_error_their_input_lacks(source, layout, tmp_path, cli):
    out = tmp_path / f"out-{layout}.usda"
    result = cli("bake", source, out, "--layout", layout, "--method", "none", "-q")
    assert result.returncode == 0, result.stderr
    input_errors = validation_errors(Usd.Stage.Open(str(source)))
    ours = validation_errors(Usd.Stage.Open(str(out)))
    # Stage-level metadata faults (no defaultPrim, no metersPerUnit) are the input's own.
    own = {name for name, _ in input_errors if name.startswith("Missing")}
    new = {(name, site) for name, site in ours
           if (name, site) not in input_errors and name not in own}
    assert not new, new
    assert not any(name == "InvalidSkelBindingAPIApply" for name, _ in ours)


@pytest.mark.parametrize("source", [LBS, SAMPLES / "elbow.usda"], ids=lambda p: p.name)
def test_over_layer_composes_to_the_flattened_bake(source, tmp_path, cli):
    flat, over = tmp_path / "flat.usda", tmp_path / "sub" / "over.usda"
    over.parent.mkdir()
    assert cli("bake", source, flat, "-q", "--frames", "1-6,6.5").returncode == 0
    assert cli("bake", source, over, "-q", "--frames", "1-6,6.5",
               "--layout", "over").returncode == 0
    layer = Sdf.Layer.FindOrOpen(str(over))
    assert list(layer.subLayerPaths) == [Sdf.ComputeAssetPathRelativeToLayer(
        layer, str(source))] or (over.parent / layer.subLayerPaths[0]).resolve() == source
    assert not layer.subLayerPaths[0].startswith("/")
    assert all(spec.specifier == Sdf.SpecifierOver for spec in layer.rootPrims)
    flat_values, over_values = (composed_points(Usd.Stage.Open(str(p))) for p in (flat, over))
    assert len(flat_values) >= 7 and flat_values == over_values
    stage = Usd.Stage.Open(str(over))
    for prim in stage.Traverse():  # nothing is bound to a skeleton: nothing is skinned twice
        assert not UsdSkel.BindingAPI(prim).GetSkeletonRel().GetTargets()


def test_over_keeps_variants_payloads_and_asset_paths(tmp_path, cli):
    """An asset with a variant set, a payload and a relative texture path."""
    (tmp_path / "asset").mkdir()
    shutil.copy(SAMPLES / "elbow.usda", tmp_path / "asset" / "elbow.usda")
    asset = tmp_path / "asset" / "character.usda"
    asset.write_text("""#usda 1.0
(
    defaultPrim = "Character"
    endTimeCode = 24
    metersPerUnit = 1
    startTimeCode = 1
    subLayers = [@./elbow.usda@]
    timeCodesPerSecond = 24
    upAxis = "Y"
)

over "Character" (
    variants = {
        string look = "red"
    }
    prepend variantSets = "look"
)
{
    variantSet "look" = {
        "blue" {
            asset texture = @./tex/blue.png@
        }
        "red" {
            asset texture = @./tex/red.png@
        }
    }
    def Xform "Prop" (
        prepend payload = @./elbow.usda@</Character/Skeleton>
    )
    {
    }
}
""")
    out = tmp_path / "caches" / "cache.usda"
    out.parent.mkdir()
    assert cli("bake", asset, out, "--layout", "over", "-q").returncode == 0
    stage = Usd.Stage.Open(str(out))
    character = stage.GetPrimAtPath("/Character")
    texture = character.GetAttribute("texture")
    assert texture.Get().path == "./tex/red.png"
    character.GetVariantSets().GetVariantSet("look").SetVariantSelection("blue")
    assert texture.Get().path == "./tex/blue.png"
    assert stage.GetPrimAtPath("/Character/Prop").HasAuthoredPayloads()
    # The flattened layout keeps the texture reachable from the output's folder.
    flat = tmp_path / "caches" / "flat.usda"
    assert cli("bake", asset, flat, "-q").returncode == 0
    flat_stage = Usd.Stage.Open(str(flat))
    assert flat_stage.GetPrimAtPath("/Character").GetAttribute("texture").Get().path == \
        "../asset/tex/red.png"


def test_flatten_keeps_bake_skinning_parity_and_types(tmp_path, cli):
    out = tmp_path / "lbs.usda"
    assert cli("bake", LBS, out, "--method", "none", "-q").returncode == 0
    baseline = Usd.Stage.Open(str(OPENUSD / "bakeSkinning" / "baseline" / "lbs.baked.usda"))
    ours = Usd.Stage.Open(str(out))
    assert compare_stages(ours, baseline, bitwise=("points", "normals", "extent",
                                                   "xformOp:transform")) >= 17
    assert ours.GetPrimAtPath("/Root").GetTypeName() == "Xform"
    for prim in ours.Traverse():
        assert not prim.HasAPI(UsdSkel.BindingAPI), prim.GetPath()
        assert not [n for n in prim.GetPropertyNames() if n.startswith("primvars:skel:")]


def test_provenance_is_recorded_and_deterministic(tmp_path, cli):
    source = tmp_path / "in" / "elbow.usda"
    source.parent.mkdir()
    shutil.copy(SAMPLES / "elbow.usda", source)
    outs = [tmp_path / "a" / "x.usdc", tmp_path / "b" / "x.usdc"]
    for out in outs:
        out.parent.mkdir()
        assert cli("bake", source, out, "--frames", "3-5,7", "-q").returncode == 0
    assert outs[0].read_bytes() == outs[1].read_bytes()
    data = Sdf.Layer.FindOrOpen(str(outs[0])).customLayerData["volskin"]
    assert data["input"] == "../in/elbow.usda"
    assert data["input_sha256"] == hashlib.sha256(source.read_bytes()).hexdigest()
    assert data["frames"] == "3-5,7"
    assert data["layout"] == "flatten"
    settings = json.loads(data["settings"])
    assert settings["method"] == "local" and "frames" not in settings
    from volskin_cli import __version__

    assert data["version"] == __version__


def test_tangents_are_blocked_with_a_warning(tmp_path, cli):
    source = tmp_path / "elbow.usda"
    shutil.copy(SAMPLES / "elbow.usda", source)
    stage = Usd.Stage.Open(str(source))
    mesh = UsdGeom.Mesh.Get(stage, "/Character/Arm")
    count = len(mesh.GetPointsAttr().Get())
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "tangents", Sdf.ValueTypeNames.Float3Array, UsdGeom.Tokens.vertex).Set(
        [(1.0, 0.0, 0.0)] * count)
    stage.Save()
    out = tmp_path / "out.usda"
    result = cli("bake", source, out, "--frames", "1-2")
    assert result.returncode == 0, result.stderr
    assert "primvars:tangents blocked" in result.stderr
    baked = Usd.Stage.Open(str(out))
    assert UsdGeom.PrimvarsAPI(baked.GetPrimAtPath("/Character/Arm")).GetPrimvar(
        "tangents").Get() is None


def test_over_layout_needs_usd_input(tmp_path, cli):
    from conftest import KHRONOS

    out = tmp_path / "o.usda"
    result = cli("bake", KHRONOS / "RiggedSimple.gltf", out, "--layout", "over")
    assert result.returncode == 2 and "--layout over" in result.stderr
    assert not out.exists()

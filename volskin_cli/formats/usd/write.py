"""Write a baked scene as a USD point cache, built from one unit: the cache layer.

The cache layer holds ``over`` specs at the baked prims' paths with only what the bake made:
time-sampled ``points``, ``normals`` and ``extent``, rigid ``xformOp:transform`` samples,
refreshed ``extentsHint`` of models above them, and the overrides that stop the prims being
skinned again: every ``skel:skeleton`` binding under a baked SkelRoot blocked, the root's stale
``extent`` blocked, tangents blocked since they would not follow the points. The volskin
primvars go in once, as defaults. Every USD output is that layer, laid out one of three ways
(``WriteOptions``):

- ``over``: the cache layer with the source as a relative sublayer (paths, variants, payloads
  and the source's own asset paths stay as published);
- ``flatten``: the composition of the cache layer over the source, flattened; baked SkelRoots
  become ``Xform`` and lose SkelBindingAPI and ``skel:`` properties (``clean_flattened``), asset
  paths are made relative to the output's folder where the source had them relative (the
  stand-alone file ``UsdSkel.BakeSkinning`` users expect); a glTF input's base is a fresh stage
  from the model, its hierarchy rebuilt from the placements (``usd.scene_write``);
- ``clip``: the cache layer alone, for its own frames (start/end time codes = its first/last
  frame), no sublayer: a value clip for ``clips.stitched_layers``.

Every output records ``customLayerData["volskin"]`` (the bake's provenance); a chunk also its
content hash (``records``).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdUtils, Vt

from ..._vt import in_vtarray, vtarray_of
from ...errors import InputError, native_message
from ...model import MESH, BakedScene, MeshCache, StageInfo
from .. import WriteOptions, relative_path
from .looks_write import SurfaceWriter, publish_beside, write_corner_primvars
from .records import record_content, set_provenance
from .scene_write import define_ancestors, place, reset_stack, write_static

REGION_PRIMVAR = "volskin:region"
ZONE_PRIMVAR = "volskin:zone"
GAMMA_PRIMVAR = "volskin:gamma"
SMALL_ARRAY = 16  # rows vec3f_array converts with FromNumpy
_TANGENTS = re.compile(r"^primvars:(?:\w+:)*(?:tangents?|bitangents?|binormals?)$", re.I)
_SKIP_INFO = ("subLayers", "subLayerOffsets", "customLayerData")


def write_usd(baked: BakedScene, path: Path, options: WriteOptions = WriteOptions()) -> list[str]:
    """Write ``baked`` to ``path`` (format from the extension: .usda, .usdc, .usd = usdc) in
    ``options.layout``; return warnings for the user."""
    target = Path(options.target or path)
    try:  # composing the source again may meet values its reading never touched
        stage, layer, warnings, files = _laid_out(baked, options.layout, target)
    except Tf.ErrorException as error:
        raise InputError(baked.scene.source, "USD error while reading "
                                             f"({native_message(error)})") from None
    set_provenance(layer, baked.provenance)
    if options.layout == "clip":  # what the farm checks before it keeps or stitches a chunk
        record_content(layer, target, files)
    with publish_beside(target.parent, files):
        export_layer(layer, path)
    del stage  # it owns an in-memory root layer: alive until the export is done
    return warnings


def _laid_out(baked: BakedScene, layout: str, target: Path
              ) -> tuple[Usd.Stage, Sdf.Layer, list[str], dict[str, bytes]]:
    """The stage composing ``baked``'s cache, the layer to write in ``layout``, warnings for
    the user and the files (texture images) to publish beside it, by relative path."""
    stage, source_layer = _cache_stage(baked)
    surfaces = SurfaceWriter(stage, f"{target.stem}.textures")
    roots, warnings = _author_cache(stage, baked, surfaces)
    cache = stage.GetRootLayer()
    if source_layer is None or layout == "clip":
        cache.subLayerPaths.clear()
        layer = cache
        if layout == "clip":
            times = np.concatenate([c.times for c in baked.meshes]
                                   + [r.times for r in baked.scene.rigid_prims])
            layer.startTimeCode, layer.endTimeCode = float(times.min()), float(times.max())
    elif layout == "over":
        cache.subLayerPaths[:] = [relative_path(Path(source_layer.realPath), target.parent)]
        layer = cache
    else:
        layer = stage.Flatten(addSourceFileComment=False)
        _drop_defaults(layer, cache)
        clean_flattened(layer, roots)
        relative_asset_paths(layer, stage, target.parent)
    return stage, layer, warnings, surfaces.files


def export_layer(layer: Sdf.Layer, path: Path) -> None:
    """Export ``layer`` to ``path`` (.usd is crate); a failed write is an OSError."""
    args = {"format": "usdc"} if path.suffix == ".usd" else {}
    try:
        written = layer.Export(str(path), args=args)
    except Tf.ErrorException as error:  # disk full, I/O error: an OSError like any other write
        raise OSError(_first_problem(error)) from None
    if not written:
        raise OSError("USD could not write the layer")


def _first_problem(error: Exception) -> str:
    """The first quoted message of a Tf error (the rest repeats it per buffer flush)."""
    try:
        text = str(error)
    except UnicodeDecodeError:  # Tf's text can carry bytes of a non-UTF-8 path
        return "USD could not write the layer"
    found = re.search(r" : '(.*?)'\s*(?:Error in |\Z)", text, re.S)
    return found.group(1) if found else " ".join(text.split())[:200]


def _cache_stage(baked: BakedScene) -> tuple[Usd.Stage, Sdf.Layer | None]:
    """A stage whose root (edit target) is an empty cache layer over the source (USD input),
    with the source's layer metadata; or a fresh stage for a non-USD input."""
    scene = baked.scene
    if scene.format == "usd":
        try:  # the source is read once more, whole: corrupt values may surface only here
            source = Sdf.Layer.FindOrOpen(str(Path(scene.source).resolve()))
            cache = Sdf.Layer.CreateAnonymous(".usda")
            # In key order: ListInfoKeys' order varies between processes, and a crate file
            # writes a layer's metadata in the order it was set (chunks: same bytes per run).
            for key in sorted(source.pseudoRoot.ListInfoKeys()):
                if key not in _SKIP_INFO:
                    cache.pseudoRoot.SetInfo(key, source.pseudoRoot.GetInfo(key))
            cache.subLayerPaths.append(source.identifier)
            stage = open_quietly(cache)
            _uninstance(stage, [c.mesh.prim_path for c in baked.meshes]
                        + [rigid.prim_path for rigid in scene.rigid_prims])
            return stage, source
        except Tf.ErrorException as error:
            raise InputError(scene.source, "USD error while reading "
                                           f"({native_message(error)})") from None
    stage = Usd.Stage.CreateInMemory()
    _set_stage_info(stage, scene.stage)
    return stage, None


def open_quietly(layer: Sdf.Layer) -> Usd.Stage:
    """A stage on ``layer`` (a cache over the source), without USD's diagnostics: composing the
    source again repeats what reading it already reported (missing layers), under the name of
    an anonymous layer."""
    quiet = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        return Usd.Stage.Open(layer, Usd.Stage.LoadAll)
    finally:
        quiet.TakeUncoalescedDiagnostics()


def _author_cache(stage: Usd.Stage, baked: BakedScene,
                  surfaces: SurfaceWriter) -> tuple[set[Sdf.Path], list[str]]:
    """Author every baked value and override into ``stage``'s root layer; return the
    SkelRoots above baked prims and warnings."""
    roots: set[Sdf.Path] = set()
    tangents: list[tuple[str, str]] = []
    for cache in baked.meshes:
        prim = _mesh_prim(stage, cache, surfaces)
        _write_points(prim, cache)
        _write_primvars(prim, cache)
        tangents.extend(_block_tangents(prim))
        _skel_root(prim, roots)
    for rigid in baked.scene.rigid_prims:
        prim = stage.GetPrimAtPath(rigid.prim_path)
        xformable = UsdGeom.Xformable(prim)
        op_attr = prim.CreateAttribute("xformOp:transform", Sdf.ValueTypeNames.Matrix4d)
        for time, matrix in zip(_time_codes(rigid.times), rigid.local_xforms, strict=True):
            op_attr.Set(_gf_matrix(matrix), time)
        xformable.GetXformOpOrderAttr().Set(Vt.TokenArray(["xformOp:transform"]))
        _skel_root(prim, roots)
    if baked.scene.format != "usd":  # a fresh stage: the rest of the scene goes in too
        for static in baked.scene.static_prims:
            write_static(stage, static, surfaces)
    for root in sorted(roots):
        _unbind(stage.GetPrimAtPath(root))
    with Usd.EditContext(stage, stage.GetSessionLayer()):  # bounds as the flattened cache's
        for root in roots:
            stage.GetPrimAtPath(root).SetTypeName("Xform")
    _update_extents_hints(stage, baked)
    stage.GetSessionLayer().Clear()
    warnings = [f"{path}: {name} blocked (tangents do not follow the baked points)"
                for path, name in tangents]
    return roots, warnings + surfaces.warnings()


def _uninstance(stage: Usd.Stage, prim_paths: list[str]) -> None:
    """Make instances above baked prims editable: a point cache is per instance."""
    for prim_path in prim_paths:
        prim = stage.GetPrimAtPath(prim_path)
        while prim and prim.IsInstanceProxy():
            ancestor = prim.GetParent()
            while ancestor and not ancestor.IsInstance():
                ancestor = ancestor.GetParent()
            ancestor.SetInstanceable(False)
            prim = stage.GetPrimAtPath(prim_path)


def _set_stage_info(stage: Usd.Stage, info: StageInfo) -> None:
    stage.SetTimeCodesPerSecond(info.time_codes_per_second)
    stage.SetFramesPerSecond(info.frames_per_second)
    if info.start_time_code is not None:
        stage.SetStartTimeCode(info.start_time_code)
    if info.end_time_code is not None:
        stage.SetEndTimeCode(info.end_time_code)
    UsdGeom.SetStageUpAxis(stage, info.up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, info.meters_per_unit)


def usd_prim_path(name: str) -> Sdf.Path:
    """A valid absolute prim path for a foreign (e.g. glTF) prim name like ``/scene/node 1``."""
    parts = [re.sub(r"\W", "_", part) or "_" for part in name.strip("/").split("/")]
    parts = [f"_{part}" if part[0].isdigit() else part for part in parts]
    return Sdf.Path("/" + "/".join(parts))


def _mesh_prim(stage: Usd.Stage, cache: MeshCache, surfaces: SurfaceWriter) -> Usd.Prim:
    mesh = cache.mesh
    prim = stage.GetPrimAtPath(mesh.prim_path) if Sdf.Path.IsValidPathString(
        mesh.prim_path) else None
    if prim:
        return prim
    path = usd_prim_path(mesh.prim_path)
    if mesh.placement is not None and mesh.placement.paths[-1] == str(path):
        place(stage, mesh.placement, _time_codes(cache.times))
    else:
        define_ancestors(stage, path)
    usd_mesh = UsdGeom.Mesh.Define(stage, path)
    if mesh.placement is not None:
        reset_stack(usd_mesh.GetPrim(), mesh.placement)
    usd_mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(mesh.face_vertex_counts))
    usd_mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh.face_vertex_indices))
    usd_mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    usd_mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(mesh.rest_points))
    if mesh.normals is not None:
        usd_mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(mesh.normals))
        usd_mesh.SetNormalsInterpolation(mesh.normals_interpolation)
    write_corner_primvars(usd_mesh.GetPrim(), mesh.num_points, mesh.face_vertex_indices,
                          mesh.primvars, skip=frozenset(
                              () if cache.point_colors is None else ("displayColor",)))
    if mesh.surface is not None:
        surfaces.bind(usd_mesh.GetPrim(), mesh.surface)
    return usd_mesh.GetPrim()


def _time_codes(times: np.ndarray) -> list[Usd.TimeCode]:
    """Time codes to author at; a single NaN time means 'nothing varies: author the default'."""
    if len(times) == 1 and np.isnan(times[0]):
        return [Usd.TimeCode.Default()]
    return [Usd.TimeCode(float(t)) for t in times]


def vec3f_array(values: np.ndarray) -> Vt.Vec3fArray:
    """``Vt.Vec3fArray.FromNumpy(values)`` of (N, 3) float32 values, bit for bit, by one copy
    (:func:`volskin_cli._vt.in_vtarray`); a few values (an extent) by ``FromNumpy`` itself,
    which is faster for them than the copy's set-up."""
    values = np.asarray(values, np.float32).reshape(-1, 3)
    if len(values) <= SMALL_ARRAY:
        return Vt.Vec3fArray.FromNumpy(values)
    return vtarray_of(in_vtarray(values))


def native_points(values: np.ndarray) -> Vt.Vec3fArray:
    """The VtArray a baked frame already lives in, shared with no copy
    (:mod:`volskin_cli._vt`); else :func:`vec3f_array`'s copy."""
    owner = vtarray_of(values)
    return vec3f_array(values) if owner is None else owner


def _set_samples(attr: Usd.Attribute, times: list[Usd.TimeCode],
                 values: Sequence[np.ndarray]) -> None:
    """Author ``values[i]`` at ``times[i]``: the first through USD, which creates the spec in
    the edit target as USD would, the rest straight into that layer in one change block (USD's
    change processing per ``Set`` costs as much as copying a 100k-point frame). The times go
    in unmapped: right for the cache layer, the root layer, which has no time offset."""
    if not len(times):
        return
    attr.Set(native_points(values[0]), times[0])
    target = attr.GetStage().GetEditTarget()
    layer, path = target.GetLayer(), target.MapToSpecPath(attr.GetPath())
    with Sdf.ChangeBlock():
        for time, value in zip(times[1:], values[1:], strict=True):
            layer.SetTimeSample(path, time.GetValue(), native_points(value))


def _write_points(prim: Usd.Prim, cache: MeshCache) -> None:
    point_based = UsdGeom.PointBased(prim)
    times = _time_codes(cache.times)
    _set_samples(point_based.GetPointsAttr(), times, cache.points)
    if cache.normals is not None:
        _set_samples(point_based.GetNormalsAttr(), times, cache.normals)
    extent_attr = point_based.CreateExtentAttr()
    if cache.mesh.kind == MESH:
        _set_samples(extent_attr, times, cache.extents)
        return
    for time, extent in zip(times, cache.extents, strict=True):
        # curves and points: widths count, as in the bake (from the points authored above)
        value = UsdGeom.Boundable.ComputeExtentFromPlugins(point_based, time)
        extent_attr.Set(value or vec3f_array(extent), time)


def _write_primvars(prim: Usd.Prim, cache: MeshCache) -> None:
    primvars = UsdGeom.PrimvarsAPI(prim)
    if cache.face_regions is not None:
        primvars.CreatePrimvar(REGION_PRIMVAR, Sdf.ValueTypeNames.IntArray,
                               UsdGeom.Tokens.uniform).Set(
            Vt.IntArray.FromNumpy(np.ascontiguousarray(cache.face_regions, np.int32)))
    if cache.face_zones is not None:
        primvars.CreatePrimvar(ZONE_PRIMVAR, Sdf.ValueTypeNames.IntArray,
                               UsdGeom.Tokens.uniform).Set(
            Vt.IntArray.FromNumpy(np.ascontiguousarray(cache.face_zones, np.int32)))
    if cache.point_gamma is not None:
        primvars.CreatePrimvar(GAMMA_PRIMVAR, Sdf.ValueTypeNames.FloatArray,
                               UsdGeom.Tokens.vertex).Set(
            Vt.FloatArray.FromNumpy(np.ascontiguousarray(cache.point_gamma, np.float32)))
    if cache.point_colors is not None:
        UsdGeom.Gprim(prim).CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(
            Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(cache.point_colors, np.float32)))


def _block_tangents(prim: Usd.Prim) -> list[tuple[str, str]]:
    """Block authored tangent primvars of a deforming prim: static tangents would be wrong
    on every moved frame, and recomputing them needs the UVs' parametrisation."""
    blocked = []
    for attr in prim.GetAttributes():
        name = attr.GetName()
        base = name.removesuffix(":indices")
        if _TANGENTS.match(base) and attr.HasAuthoredValue():
            attr.Block()
            if name == base:
                blocked.append((str(prim.GetPath()), name))
    return blocked


def _skel_root(prim: Usd.Prim, done: set[Sdf.Path]) -> None:
    root = UsdSkel.Root.Find(prim)
    if root:
        done.add(root.GetPath())


def _unbind(root: Usd.Prim) -> None:
    """Nothing under a baked SkelRoot is skinned any more: block every ``skel:skeleton``
    binding there (no skeleton, no skinning, so nothing is deformed twice) and the root's
    stale ``extent``. SkelBindingAPI and the skel primvars stay: an ``over`` cannot remove the
    source's properties, and USD's validators reject them on a prim without the API or outside
    a SkelRoot (the flatten layout removes all three, ``clean_flattened``)."""
    extent = root.GetAttribute("extent")
    if extent and extent.HasAuthoredValue():
        extent.Block()
    for prim in Usd.PrimRange(root):
        rel = prim.GetRelationship("skel:skeleton")
        if rel or (prim == root and prim.HasAPI(UsdSkel.BindingAPI)):
            prim.CreateRelationship("skel:skeleton", custom=False).SetTargets([])


def _drop_defaults(flat: Sdf.Layer, cache: Sdf.Layer) -> None:
    """A baked attribute of a flattened cache holds its samples only, as a chunk's does: the
    source's rest value beside them would also let crate share one array between equal
    values that differ in the sign of a zero."""

    def visit(path: Sdf.Path) -> None:
        if path.IsPropertyPath() and cache.GetNumTimeSamplesForPath(path):
            spec = flat.GetAttributeAtPath(path)
            if spec is not None and spec.HasDefaultValue():
                spec.ClearDefaultValue()

    cache.Traverse(Sdf.Path.absoluteRootPath, visit)


def clean_flattened(flat: Sdf.Layer, roots: set[Sdf.Path]) -> None:
    """In a flattened cache nothing is skinned any more: each baked SkelRoot becomes an
    ``Xform`` (as ``UsdSkel.BakeSkinning`` does), and every prim under it loses
    SkelBindingAPI, its ``skel:`` properties and, on the root, the stale ``extent``."""
    for root in roots:
        root_spec = flat.GetPrimAtPath(root)
        if root_spec is None:
            continue
        root_spec.typeName = "Xform"
        if "extent" in root_spec.properties:
            root_spec.RemoveProperty(root_spec.properties["extent"])
        specs = [root_spec]
        while specs:
            spec = specs.pop()
            specs.extend(spec.nameChildren)
            schemas = spec.GetInfo("apiSchemas") if spec.HasInfo("apiSchemas") else None
            if schemas is None or "SkelBindingAPI" not in schemas.ApplyOperations([]):
                continue
            kept = [name for name in schemas.ApplyOperations([]) if name != "SkelBindingAPI"]
            if kept:
                spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=kept))
            else:
                spec.ClearInfo("apiSchemas")
            for prop in list(spec.properties):
                if prop.name.startswith(("skel:", "primvars:skel:")):
                    spec.RemoveProperty(prop)


def _update_extents_hints(stage: Usd.Stage, baked: BakedScene) -> None:
    """Refresh authored ``extentsHint`` of models above baked prims, at the baked times."""
    times: dict[str, set[float]] = {}
    paths = [c.mesh.prim_path for c in baked.meshes] + [
        r.prim_path for r in baked.scene.rigid_prims]
    baked_times = [c.times for c in baked.meshes] + [r.times for r in baked.scene.rigid_prims]
    for prim_path, prim_times in zip(paths, baked_times, strict=True):
        prim = stage.GetPrimAtPath(prim_path)
        while prim and not prim.IsPseudoRoot():
            if prim.IsModel() and UsdGeom.ModelAPI(prim).GetExtentsHintAttr().HasAuthoredValue():
                times.setdefault(str(prim.GetPath()), set()).update(map(float, prim_times))
            prim = prim.GetParent()
    for model_path, model_times in times.items():
        model = UsdGeom.ModelAPI(stage.GetPrimAtPath(model_path))
        for time in _time_codes(np.array(sorted(model_times))):
            cache = UsdGeom.BBoxCache(time, UsdGeom.Imageable.GetOrderedPurposeTokens(),
                                      useExtentsHint=False)
            model.SetExtentsHint(model.ComputeExtentsHint(cache), time)


def relative_asset_paths(flat: Sdf.Layer, stage: Usd.Stage, folder: Path) -> None:
    """Flattening anchors every asset path (absolute); make those the source authored relative
    relative again, to the output's folder, so the cache moves with its assets."""
    anchored: set[str] = set()
    for layer in stage.GetUsedLayers():
        if layer.anonymous:
            continue

        def record(asset: str, layer: Sdf.Layer = layer) -> str:
            if asset and not os.path.isabs(asset) and not asset.startswith("@"):
                anchored.add(layer.ComputeAbsolutePath(asset))
            return asset

        UsdUtils.ModifyAssetPaths(layer, record)
    if anchored:
        UsdUtils.ModifyAssetPaths(
            flat, lambda asset: relative_path(Path(asset), folder) if asset in anchored
            else asset)


def _gf_matrix(matrix: np.ndarray) -> Gf.Matrix4d:
    return Gf.Matrix4d(*matrix.ravel())

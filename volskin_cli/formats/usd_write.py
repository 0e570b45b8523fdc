"""Write a baked scene as a USD point cache, laid out as ``UsdSkel.BakeSkinning`` writes it.

A USD input is flattened into the output (so the file stands on its own), then every baked prim
gets time-sampled ``points`` (and ``normals``, ``extent``), rigid prims get
``xformOp:transform`` samples, ancestor ``extentsHint`` values are refreshed where authored, and
each SkelRoot above a baked prim becomes an ``Xform`` (usdskel.md §4). A non-USD input gets a
fresh stage with one Mesh per baked mesh.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt

from ..errors import InputError, native_message
from ..model import MESH, BakedScene, MeshCache, StageInfo

REGION_PRIMVAR = "volskin:region"
ZONE_PRIMVAR = "volskin:zone"
GAMMA_PRIMVAR = "volskin:gamma"


def write_usd(baked: BakedScene, path: Path) -> None:
    """Write ``baked`` to ``path`` (format from the extension: .usda, .usdc, .usd = usdc)."""
    stage = _output_stage(baked)
    retyped: set[Sdf.Path] = set()
    for cache in baked.meshes:
        prim = _mesh_prim(stage, cache)
        _write_points(prim, cache)
        _write_primvars(prim, cache)
        _retype_skel_root(prim, retyped)
    for rigid in baked.scene.rigid_prims:
        prim = stage.GetPrimAtPath(rigid.prim_path)
        xformable = UsdGeom.Xformable(prim)
        op_attr = prim.CreateAttribute("xformOp:transform", Sdf.ValueTypeNames.Matrix4d)
        op_attr.Clear()
        for time, matrix in zip(_time_codes(rigid.times), rigid.local_xforms, strict=True):
            op_attr.Set(_gf_matrix(matrix), time)
        xformable.GetXformOpOrderAttr().Set(Vt.TokenArray(["xformOp:transform"]))
        _retype_skel_root(prim, retyped)
    _update_extents_hints(stage, baked)
    args = {"format": "usdc"} if path.suffix == ".usd" else {}
    try:
        written = stage.GetRootLayer().Export(str(path), args=args)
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


def _output_stage(baked: BakedScene) -> Usd.Stage:
    scene = baked.scene
    if scene.format == "usd":
        try:  # the source is read once more, whole: corrupt values may surface only here
            source = Usd.Stage.Open(str(scene.source), Usd.Stage.LoadAll)
            _uninstance(source, [cache.mesh.prim_path for cache in baked.meshes]
                        + [rigid.prim_path for rigid in scene.rigid_prims])
            return Usd.Stage.Open(source.Flatten(addSourceFileComment=False))
        except Tf.ErrorException as error:
            raise InputError(scene.source, "USD error while reading "
                                           f"({native_message(error)})") from None
    stage = Usd.Stage.CreateInMemory()
    _set_stage_info(stage, scene.stage)
    return stage


def _uninstance(stage: Usd.Stage, prim_paths: list[str]) -> None:
    """Make instances above baked prims editable: a point cache is per instance."""
    with Usd.EditContext(stage, stage.GetSessionLayer()):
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


def _mesh_prim(stage: Usd.Stage, cache: MeshCache) -> Usd.Prim:
    mesh = cache.mesh
    prim = stage.GetPrimAtPath(mesh.prim_path) if Sdf.Path.IsValidPathString(
        mesh.prim_path) else None
    if prim:
        return prim
    path = usd_prim_path(mesh.prim_path)
    for ancestor in path.GetPrefixes()[:-1]:
        if not stage.GetPrimAtPath(ancestor):
            UsdGeom.Xform.Define(stage, ancestor)
    if not stage.GetDefaultPrim():
        stage.SetDefaultPrim(stage.GetPrimAtPath(path.GetPrefixes()[0]))
    usd_mesh = UsdGeom.Mesh.Define(stage, path)
    usd_mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(mesh.face_vertex_counts))
    usd_mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh.face_vertex_indices))
    usd_mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    usd_mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(mesh.rest_points))
    if mesh.normals is not None:
        usd_mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(mesh.normals))
        usd_mesh.SetNormalsInterpolation(mesh.normals_interpolation)
    return usd_mesh.GetPrim()


def _time_codes(times: np.ndarray) -> list[Usd.TimeCode]:
    """Time codes to author at; a single NaN time means 'nothing varies: author the default'."""
    if len(times) == 1 and np.isnan(times[0]):
        return [Usd.TimeCode.Default()]
    return [Usd.TimeCode(float(t)) for t in times]


def _write_points(prim: Usd.Prim, cache: MeshCache) -> None:
    point_based = UsdGeom.PointBased(prim)
    times = _time_codes(cache.times)
    points_attr = point_based.GetPointsAttr()
    points_attr.Clear()
    for time, points in zip(times, cache.points, strict=True):
        points_attr.Set(Vt.Vec3fArray.FromNumpy(points), time)
    if cache.normals is not None:
        normals_attr = point_based.GetNormalsAttr()
        normals_attr.Clear()
        for time, normals in zip(times, cache.normals, strict=True):
            normals_attr.Set(Vt.Vec3fArray.FromNumpy(normals), time)
    extent_attr = point_based.CreateExtentAttr()
    extent_attr.Clear()
    for time, extent in zip(times, cache.extents, strict=True):
        value = Vt.Vec3fArray.FromNumpy(extent)
        if cache.mesh.kind != MESH:  # curves and points: widths count, as in the bake
            value = UsdGeom.Boundable.ComputeExtentFromPlugins(point_based, time) or value
        extent_attr.Set(value, time)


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


def _retype_skel_root(prim: Usd.Prim, done: set[Sdf.Path]) -> None:
    root = UsdSkel.Root.Find(prim)
    if root and root.GetPath() not in done:
        done.add(root.GetPath())
        root.GetPrim().SetTypeName("Xform")
        root.GetPrim().SetSpecifier(Sdf.SpecifierDef)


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
        model.GetExtentsHintAttr().Clear()
        for time in _time_codes(np.array(sorted(model_times))):
            cache = UsdGeom.BBoxCache(time, UsdGeom.Imageable.GetOrderedPurposeTokens(),
                                      useExtentsHint=False)
            model.SetExtentsHint(model.ComputeExtentsHint(cache), time)


def _gf_matrix(matrix: np.ndarray) -> Gf.Matrix4d:
    return Gf.Matrix4d(*matrix.ravel())

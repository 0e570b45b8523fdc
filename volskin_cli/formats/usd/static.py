"""Read what moves only as a whole: prim placements, and the meshes no skeleton deforms.

A glTF output rebuilds the scene around the baked characters, so it needs the unskinned
meshes too (props, sets), each with its ancestors' transforms at the bake's times, and the
geometry of rigidly bound meshes. A malformed unskinned mesh is left out with a warning: it
never stops the bake of the characters.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdLux

from ...errors import InputError
from ...model import Camera, Light, Placement, RigidPrim, StaticGeometry
from .looks import read_surface
from .primvars import read_corner_primvars

VERTEX_NORMALS = (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying)


def placement_of(prim: Usd.Prim, times: list[Usd.TimeCode],
                 caches: list[UsdGeom.XformCache] | None = None,
                 shared: dict | None = None) -> Placement:
    """The prim and its ancestors (up to the root, or to the nearest one that resets the
    transform stack), each with its local transform at every time.

    ``caches``: an ``XformCache`` per time to ask; ``shared``: each link's transforms kept for
    other prims placed at the same times (the meshes of a character share their ancestors).
    A link whose transform cannot vary in time is asked once."""
    chain = []
    while prim and not prim.IsPseudoRoot():
        chain.append(prim)
        if prim.IsA(UsdGeom.Xformable) and UsdGeom.Xformable(prim).GetResetXformStack():
            break
        prim = prim.GetParent()
    caches = caches or [UsdGeom.XformCache(time) for time in times]
    key_times = tuple(times)  # TimeCodes: the default time (NaN as a float) matches itself
    locals_ = np.empty((len(chain), len(times), 4, 4))
    for k, link in enumerate(chain):
        key = ("local transforms", link.GetPath(), key_times)
        kept = None if shared is None else shared.get(key)
        if kept is None:
            kept = _local_transforms(link, caches)
            if shared is not None:
                shared[key] = kept
        locals_[k] = kept
    return Placement(paths=tuple(str(p.GetPath()) for p in reversed(chain)),
                     local_xforms=locals_[::-1])


def _local_transforms(prim: Usd.Prim, caches: list[UsdGeom.XformCache]) -> np.ndarray:
    """(T, 4, 4) ``prim``'s local transform at each cache's time (the identity if it is not
    Xformable), asked once where it cannot vary in time."""
    out = np.empty((len(caches), 4, 4))
    if not prim.IsA(UsdGeom.Xformable):
        out[:] = np.eye(4)
        return out
    if not UsdGeom.Xformable(prim).TransformMightBeTimeVarying():
        out[:] = np.array(caches[0].GetLocalTransformation(prim)[0]) if caches else np.eye(4)
        return out
    for t, xf_cache in enumerate(caches):
        out[t] = np.array(xf_cache.GetLocalTransformation(prim)[0])
    return out


def read_geometry(path: Path, prim: Usd.Prim, time: Usd.TimeCode,
                  images: dict) -> StaticGeometry:
    """The mesh at ``time``: points, polygons, vertex normals, UVs, colours, material."""
    def error(problem: str) -> InputError:
        return InputError(path, problem, prim=str(prim.GetPath()))

    mesh = UsdGeom.Mesh(prim)
    points = np.array(mesh.GetPointsAttr().Get(time) or [], np.float32).reshape(-1, 3)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get(time) or [], np.int32)
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(time) or [], np.int32)
    if not np.isfinite(points).all():
        raise error("points are not finite")
    if (counts < 0).any() or counts.sum(dtype=np.int64) != len(indices):
        raise error("faceVertexCounts do not add up to faceVertexIndices")
    if ((indices < 0) | (indices >= len(points))).any():
        raise error("faceVertexIndices refer to points that do not exist")
    normals = None
    if mesh.GetNormalsInterpolation() in VERTEX_NORMALS:
        authored = mesh.GetNormalsAttr().Get(time)
        if authored is not None and len(authored) == len(points):
            normals = np.array(authored, np.float32)
            if not np.isfinite(normals).all():
                normals = None
    return StaticGeometry(
        points=points, face_vertex_counts=counts, face_vertex_indices=indices,
        normals=normals,
        primvars=read_corner_primvars(prim, counts, indices, len(points), time, error),
        surface=read_surface(prim, images))


def read_static_prims(path: Path, stage: Usd.Stage, predicate, skinned: set[Sdf.Path],
                      times: np.ndarray, images: dict) -> tuple[list[RigidPrim], list[str]]:
    """Every renderable mesh that is not skinned, every camera and light, placed at
    ``times``; warnings for the ones left out."""
    samples = [Usd.TimeCode(float(t)) for t in times]
    prims, warnings = [], []
    for prim in stage.Traverse(predicate):
        if prim.GetPath() in skinned:
            continue
        what = {}
        if prim.IsA(UsdGeom.Mesh):
            if UsdGeom.Imageable(prim).ComputePurpose() in (UsdGeom.Tokens.guide,
                                                            UsdGeom.Tokens.proxy):
                continue
            try:
                what["geometry"] = read_geometry(path, prim, samples[0], images)
            except InputError as problem:
                warnings.append(f"{prim.GetPath()}: not written to glTF: {problem.problem}")
                continue
        elif prim.IsA(UsdGeom.Camera):
            what["camera"] = _camera(UsdGeom.Camera(prim), samples[0])
        elif prim.HasAPI(UsdLux.LightAPI):
            what["light"] = _light(prim, samples[0])
        else:
            continue
        placement = placement_of(prim, samples)
        if not np.isfinite(placement.local_xforms).all():
            warnings.append(f"{prim.GetPath()}: not written to glTF: xformOps are not finite")
            continue
        prims.append(RigidPrim(prim_path=str(prim.GetPath()), times=times,
                               local_xforms=placement.local_xforms[-1], placement=placement,
                               **what))
    return prims, warnings


def _camera(camera: UsdGeom.Camera, time: Usd.TimeCode) -> Camera:
    """The camera at ``time`` (apertures and focal length in tenths of a scene unit)."""
    gf = camera.GetCamera(time)
    near, far = gf.clippingRange.min, gf.clippingRange.max
    aspect = gf.horizontalAperture / gf.verticalAperture if gf.verticalAperture else 1.0
    if gf.projection == gf.Orthographic:
        return Camera(projection="orthographic", aspect=aspect, near=near, far=far,
                      half_height=gf.verticalAperture / 20)
    return Camera(projection="perspective", aspect=aspect, near=near, far=far,
                  vertical_fov=2 * math.atan2(gf.verticalAperture, 2 * gf.focalLength))


def _light(prim: Usd.Prim, time: Usd.TimeCode) -> Light:
    """The light's type, colour, intensity × 2^exposure and, when shaped, its cone."""
    light = UsdLux.LightAPI(prim)
    color = tuple(float(c) for c in (light.GetColorAttr().Get(time) or (1, 1, 1)))
    intensity = float(light.GetIntensityAttr().Get(time) or 0.0) * \
        2.0 ** float(light.GetExposureAttr().Get(time) or 0.0)
    cone = None
    if prim.HasAPI(UsdLux.ShapingAPI):
        shaping = UsdLux.ShapingAPI(prim)
        angle = shaping.GetShapingConeAngleAttr().Get(time)
        if angle is not None and angle < 90:
            outer = math.radians(float(angle))
            softness = min(max(float(shaping.GetShapingConeSoftnessAttr().Get(time) or 0), 0),
                           1)
            cone = (outer, outer * (1 - softness))
    return Light(kind=prim.GetTypeName(), color=color, intensity=intensity, cone=cone)

"""Rebuild a non-USD input's prim hierarchy on a fresh stage: Xforms with their transforms.

A placement's prims (``model.Placement``) become ``Xform`` prims, each with its local transform:
a static one as one ``xformOp:transform`` value (none when it is the identity), an animated one
(the source animates it) as time-sampled ``translate``, ``orient`` and ``scale`` ops, the
transform glTF animates, decomposed per frame (``S · R · T`` in Gf's row form, USD's op order).
An animated transform that is no such product (a zero scale) is keyed whole as
``xformOp:transform:animated``: the name ``xformOp:transform`` alone marks a baked rigid prim
in a volskin cache. A prim that resets the transform stack gets ``!resetXformStack!``.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from ..model import Placement

SCALE_FLOOR = 1e-12  # of the matrix's largest entry: below it a scale is zero


def define_ancestors(stage: Usd.Stage, path: Sdf.Path) -> None:
    """Make every missing ancestor of ``path`` an Xform; the first one is the default prim."""
    for ancestor in path.GetPrefixes()[:-1]:
        if not stage.GetPrimAtPath(ancestor):
            UsdGeom.Xform.Define(stage, ancestor)
    if not stage.GetDefaultPrim():
        stage.SetDefaultPrim(stage.GetPrimAtPath(path.GetPrefixes()[0]))


def place(stage: Usd.Stage, placement: Placement, times: list[Usd.TimeCode]) -> None:
    """Author ``placement``'s ancestors (the paths above its last) as Xforms with their local
    transforms at ``times``, each once; the last prim, which the caller defines, only resets
    the transform stack when the placement says so."""
    *above, leaf = placement.paths
    define_ancestors(stage, Sdf.Path(leaf))
    animated = placement.animated or (False,) * len(placement.paths)
    for path, local, moving in zip(above, placement.local_xforms, animated):
        prim = stage.GetPrimAtPath(path)
        xformable = UsdGeom.Xformable(prim)
        if xformable.GetXformOpOrderAttr().HasAuthoredValue():
            continue  # placed for another prim below it
        if moving:
            _animated_ops(xformable, local, times)
        elif not np.array_equal(local[0], np.eye(4)):
            xformable.AddTransformOp().Set(Gf.Matrix4d(*local[0].ravel()))
        else:
            xformable.ClearXformOpOrder()


def reset_stack(prim: Usd.Prim, placement: Placement) -> None:
    if placement.resets_xform_stack:
        UsdGeom.Xformable(prim).SetResetXformStack(True)


def _animated_ops(xformable: UsdGeom.Xformable, local: np.ndarray,
                  times: list[Usd.TimeCode]) -> None:
    translation = local[:, 3, :3]
    linear = local[:, :3, :3]
    scales = np.linalg.norm(linear, axis=2)
    floor = SCALE_FLOOR * max(float(np.abs(local).max()), 1.0)
    if not (scales > floor).all():
        op = xformable.AddTransformOp(opSuffix="animated")
        for time, matrix in zip(times, local, strict=True):
            op.Set(Gf.Matrix4d(*matrix.ravel()), time)
        return
    rotations = linear / scales[:, :, None]
    flip = np.linalg.det(rotations) < 0  # a mirror: negate the scale, keep a rotation
    scales[flip] *= -1
    rotations[flip] *= -1
    translate = xformable.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
    orient = xformable.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
    scale = xformable.AddScaleOp(UsdGeom.XformOp.PrecisionDouble)
    for k, time in enumerate(times):
        translate.Set(Gf.Vec3d(*translation[k]), time)
        orient.Set(Gf.Matrix3d(*rotations[k].ravel()).ExtractRotation().GetQuat(), time)
        scale.Set(Gf.Vec3d(*scales[k]), time)

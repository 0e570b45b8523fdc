"""Author a non-USD input's looks on the meshes of a fresh stage: its corner primvars.

Texture coordinates become ``texCoord2f[]`` primvars (``st``, ``st1``, …), display colour and
opacity ``primvars:displayColor`` / ``displayOpacity``: ``vertex`` interpolation when every
point's corners agree (always, from glTF, whose attributes live per vertex), else
``faceVarying``.
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from ..model import COLOR, OPACITY, TEXCOORD, CornerPrimvar

_TYPES = {TEXCOORD: (Sdf.ValueTypeNames.TexCoord2fArray, Vt.Vec2fArray),
          COLOR: (Sdf.ValueTypeNames.Color3fArray, Vt.Vec3fArray),
          OPACITY: (Sdf.ValueTypeNames.FloatArray, Vt.FloatArray)}


def write_corner_primvars(prim: Usd.Prim, num_points: int, face_indices: np.ndarray,
                          primvars: tuple[CornerPrimvar, ...], *,
                          skip: frozenset[str] = frozenset()) -> None:
    """Author ``primvars`` (except the names in ``skip``) on the mesh ``prim``."""
    api = UsdGeom.PrimvarsAPI(prim)
    for primvar in primvars:
        if primvar.name in skip:
            continue
        per_point = np.zeros((num_points, primvar.values.shape[1]), np.float32)
        per_point[face_indices] = primvar.values
        vertex = np.array_equal(per_point[face_indices], primvar.values)
        values = per_point if vertex else primvar.values
        type_name, array = _TYPES[primvar.role]
        if primvar.role == OPACITY:
            values = values[:, 0]
        api.CreatePrimvar(primvar.name, type_name,
                          UsdGeom.Tokens.vertex if vertex else UsdGeom.Tokens.faceVarying
                          ).Set(array.FromNumpy(np.ascontiguousarray(values)))

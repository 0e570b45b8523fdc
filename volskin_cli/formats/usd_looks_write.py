"""Author a non-USD input's looks on the meshes of a fresh stage: corner primvars, materials.

Texture coordinates become ``texCoord2f[]`` primvars (``st``, ``st1``, …), display colour and
opacity ``primvars:displayColor`` / ``displayOpacity``: ``vertex`` interpolation when every
point's corners agree (always, from glTF, whose attributes live per vertex), else
``faceVarying``. A ``Surface`` becomes a Material whose ``UsdPreviewSurface`` holds its
values; its texture lookups are counted, not written (one warning).
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt

from ..model import COLOR, OPACITY, TEXCOORD, CornerPrimvar, Surface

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


class SurfaceWriter:
    """Each ``Surface`` once as a Material with a ``UsdPreviewSurface`` under ``<root>/Looks``,
    bound to the meshes that use it (``UsdShade.MaterialBindingAPI``)."""

    def __init__(self, stage: Usd.Stage):
        self.stage = stage
        self.materials: dict[int, UsdShade.Material] = {}
        self.textures = 0
        self.problems: dict[str, int] = {}

    def bind(self, prim: Usd.Prim, surface: Surface) -> None:
        if id(surface) not in self.materials:
            self.materials[id(surface)] = self._material(prim, surface)
        UsdShade.MaterialBindingAPI.Apply(prim).Bind(self.materials[id(surface)])

    def _material(self, prim: Usd.Prim, surface: Surface) -> UsdShade.Material:
        looks = prim.GetPath().GetPrefixes()[0].AppendChild("Looks")
        if not self.stage.GetPrimAtPath(looks):
            UsdGeom.Scope.Define(self.stage, looks)
        name = Tf.MakeValidIdentifier(surface.name)
        path, extra = looks.AppendChild(name), 1
        while self.stage.GetPrimAtPath(path):
            path, extra = looks.AppendChild(f"{name}_{extra}"), extra + 1
        material = UsdShade.Material.Define(self.stage, path)
        shader = UsdShade.Shader.Define(self.stage, path.AppendChild("PreviewSurface"))
        shader.CreateIdAttr("UsdPreviewSurface")
        for input_name, value in surface.values.items():
            type_name = _INPUTS.get(input_name)
            if type_name is not None:
                shader.CreateInput(input_name, type_name).Set(
                    Gf.Vec3f(*value) if len(value) == 3 else float(value[0]))
        material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        self.textures += len(surface.textures)
        for problem in surface.problems:
            self.problems[problem] = self.problems.get(problem, 0) + 1
        return material

    def warnings(self) -> list[str]:
        """One line per kind of what did not cross, with the number of materials."""
        lines = [f"{problem}: not carried to USD ({count} material(s))"
                 for problem, count in sorted(self.problems.items())]
        if self.textures:
            lines.append(f"{self.textures} texture lookup(s) not carried to USD (texture "
                         "files are not written yet; the factors are)")
        return lines


_INPUTS = {"diffuseColor": Sdf.ValueTypeNames.Color3f,
           "emissiveColor": Sdf.ValueTypeNames.Color3f,
           "metallic": Sdf.ValueTypeNames.Float, "roughness": Sdf.ValueTypeNames.Float,
           "opacity": Sdf.ValueTypeNames.Float, "opacityThreshold": Sdf.ValueTypeNames.Float,
           "occlusion": Sdf.ValueTypeNames.Float}

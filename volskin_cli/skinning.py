"""Skinning with the native UsdSkel kernel (C++), bit-identical to ``UsdSkel.BakeSkinning``.

Only the kernel's inputs are converted here; the arithmetic is Pixar's (usdskel.md §2, §5).
The transforms to the mesh's space replay Gf's operation order so the result matches
``GfMatrix4d::Transform`` bit for bit.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, UsdGeom, UsdSkel, Vt

from .model import DUAL_QUATERNION, SkinnedMesh

_METHOD_TOKENS = {
    "classicLinear": UsdSkel.Tokens.classicLinear,
    DUAL_QUATERNION: UsdSkel.Tokens.dualQuaternion,
}


IDENTITY = np.eye(4)


def transform_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """(V, 3) points through a row-vector (4, 4) matrix, summed in Gf's order, as float64."""
    p = points.astype(np.float64, copy=False)
    m = matrix
    out = np.multiply(p[:, 0:1], m[0, :3])
    term = np.empty_like(out)
    for row in (1, 2):
        np.multiply(p[:, row:row + 1], m[row, :3], out=term)
        out += term
    out += m[3, :3]
    return out


def transform_points_f32(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``float32(GfMatrix4d::Transform(p))``, bit for bit (points float32 or float64).

    For the identity Gf computes ``((x·1 + y·0) + z·0) + 0``, which is exactly ``x + 0``
    for finite points (it only turns -0 into +0), so that common case skips the products.
    """
    if np.array_equal(matrix, IDENTITY):
        return (points + points.dtype.type(0.0)).astype(np.float32, copy=False)
    return transform_points(points, matrix).astype(np.float32)


def transform_directions(vectors: np.ndarray, matrix3: np.ndarray) -> np.ndarray:
    """(N, 3) vectors through a row-vector (3, 3) matrix, summed in Gf's order, as float64."""
    v = vectors.astype(np.float64, copy=False)
    out = v[:, 0:1] * matrix3[0] + v[:, 1:2] * matrix3[1]
    out += v[:, 2:3] * matrix3[2]
    return out


def compute_extent(points: np.ndarray) -> np.ndarray:
    """(2, 3) float32 bounding box, by ``UsdGeom.PointBased.ComputeExtent`` itself."""
    if len(points) == 0:
        return np.zeros((2, 3), np.float32)
    return np.array(UsdGeom.PointBased.ComputeExtent(Vt.Vec3fArray.FromNumpy(points)),
                    dtype=np.float32)


class NativeSkinner:
    """Skins one mesh frame by frame with ``UsdSkel.SkinPoints``; influences converted once."""

    def __init__(self, mesh: SkinnedMesh):
        self.mesh = mesh
        self._method = _METHOD_TOKENS[mesh.skinning_method]
        self._indices = Vt.IntArray.FromNumpy(np.ascontiguousarray(mesh.joint_indices.ravel()))
        self._weights = Vt.FloatArray.FromNumpy(np.ascontiguousarray(mesh.joint_weights.ravel()))
        self._rest = Vt.Vec3fArray.FromNumpy(mesh.rest_points)
        self._normal_indices, self._normal_weights = self._indices, self._weights
        if mesh.normals_interpolation == "faceVarying":
            # One influence set per face-vertex, taken from the point it refers to.
            corners = mesh.face_vertex_indices
            self._normal_indices = Vt.IntArray.FromNumpy(mesh.joint_indices[corners].ravel())
            self._normal_weights = Vt.FloatArray.FromNumpy(mesh.joint_weights[corners].ravel())

    @property
    def deforms(self) -> bool:
        """False for prims moved by blend shapes only: their points stay in the prim's space."""
        return self.mesh.influences_per_point > 0

    def skin_points(self, frame: int) -> np.ndarray:
        """(V, 3) float32 skinned points in skeleton space at ``mesh.times[frame]``."""
        mesh = self.mesh
        source = mesh.posed_rest_points
        if not self.deforms:
            return (source[frame] if source is not None else mesh.rest_points).copy()
        points = (Vt.Vec3fArray.FromNumpy(source[frame]) if source is not None
                  else Vt.Vec3fArray(self._rest))
        ok = UsdSkel.SkinPoints(
            self._method, Gf.Matrix4d(*mesh.geom_bind[frame].ravel()),
            Vt.Matrix4dArray.FromNumpy(mesh.skinning_xforms[frame]),
            self._indices, self._weights, mesh.influences_per_point, points, False)
        if not ok:
            raise ValueError(f"{mesh.prim_path}: native skinning failed at frame {frame}")
        return np.array(points, dtype=np.float32)

    def to_mesh_space(self, skel_points: np.ndarray, frame: int) -> np.ndarray:
        """(V, 3) float32 points in the mesh's own space (the bake's ``skelToGprim``).

        ``skel_points`` may be float64 (corrected points): they are transformed in double and
        rounded once, as Gf does for float input.
        """
        if not self.deforms:
            return skel_points.astype(np.float32)
        return transform_points_f32(skel_points, self.mesh.skel_to_mesh[frame])

    def skin_normals(self, frame: int) -> np.ndarray | None:
        """(N, 3) float32 normals in the mesh's own space, as the bake skins them, or None."""
        mesh = self.mesh
        if mesh.normals is None:
            return None
        source = mesh.posed_rest_normals
        normals = source[frame] if source is not None else mesh.normals
        if not self.deforms:
            return normals.copy()
        values = Vt.Vec3fArray.FromNumpy(normals)
        ok = UsdSkel.SkinNormals(
            self._method, _inverse_transpose(mesh.geom_bind[frame]),
            Vt.Matrix3dArray([_inverse_transpose(m) for m in mesh.skinning_xforms[frame]]),
            self._normal_indices, self._normal_weights, mesh.influences_per_point, values, False)
        if not ok:
            raise ValueError(f"{mesh.prim_path}: native normal skinning failed at frame {frame}")
        s2g = _inverse_transpose(mesh.skel_to_mesh[frame])
        return transform_directions(np.array(values, np.float32),
                                    np.array(s2g, np.float64).reshape(3, 3)).astype(np.float32)


def _inverse_transpose(matrix: np.ndarray) -> Gf.Matrix3d:
    """Gf's own inverse transpose of the rotation part, as the bake computes it."""
    return Gf.Matrix4d(*matrix.ravel()).ExtractRotationMatrix().GetInverse().GetTranspose()

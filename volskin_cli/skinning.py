"""Skinning with the native UsdSkel kernel (C++), bit-identical to ``UsdSkel.BakeSkinning``.

Only the kernel's inputs are converted here; the arithmetic is Pixar's (usdskel.md §2, §5).
The transforms to the mesh's space replay Gf's operation order so the result matches
``GfMatrix4d::Transform`` bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache, partial

import numpy as np
from pxr import Gf, UsdGeom, UsdSkel, Vt

from ._vt import in_vtarray, vtarray_of, writable
from .model import DUAL_QUATERNION, HYBRID, LINEAR, SkinnedMesh, bone_axes

_METHOD_TOKENS = {
    LINEAR: UsdSkel.Tokens.classicLinear,
    DUAL_QUATERNION: UsdSkel.Tokens.dualQuaternion,
}
# Relative rotations smaller than this (as 1 − cos φ) count as no twist: both kernels agree
# there, and it keeps the blend a smooth function of the pose through the rest pose.
_TWIST_SOFTENING = 2e-3
_NO_TWIST = 1e-9
# Frames of a skeleton's joint values kept for its meshes (frames in flight on the threads).
_KEPT_FRAMES = 16


IDENTITY = np.eye(4)


def transform_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """(V, 3) points through a row-vector (4, 4) matrix, summed in Gf's order, as float64."""
    p = points.astype(np.float64, copy=False)
    out = np.multiply(p[:, 0:1], matrix[0, :3])
    term = np.empty_like(out)
    for row in (1, 2):
        np.multiply(p[:, row:row + 1], matrix[row, :3], out=term)
        out += term
    out += matrix[3, :3]
    return out


def transform_points_f32(points: np.ndarray, matrix: np.ndarray,
                         out: np.ndarray | None = None) -> np.ndarray:
    """``float32(GfMatrix4d::Transform(p))``, bit for bit (points float32 or float64), into
    ``out`` if given (a bake's frame, in place or in its VtArray: no temporary of a frame's
    size).

    For the identity Gf computes ``((x·1 + y·0) + z·0) + 0``, which is exactly ``x + 0``
    for finite points (it only turns -0 into +0), so that common case skips the products:
    the identity bit for bit (with −0 entries the sum may keep a −0, so those take it).
    """
    if out is None:
        out = np.empty(points.shape, np.float32)
    if _same_bits(matrix, IDENTITY):
        return np.add(points, points.dtype.type(0.0), out=out, casting="same_kind")
    out[...] = transform_points(points, matrix)
    return out


def transform_directions(vectors: np.ndarray, matrix3: np.ndarray,
                         dtype: type = np.float64) -> np.ndarray:
    """(N, 3) vectors through a row-vector (3, 3) matrix, summed in Gf's order in float64,
    stored as ``dtype`` (float32: rounded once, as ``astype`` would).

    One output column at a time from a contiguous float64 copy of the input's columns:
    three times faster than broadcasting each (N, 1) column against a matrix row.
    """
    columns = np.ascontiguousarray(np.asarray(vectors).T, np.float64)
    out = np.empty((columns.shape[1], 3), dtype)
    for j in range(3):
        column = columns[0] * matrix3[0, j]
        column += columns[1] * matrix3[1, j]
        column += columns[2] * matrix3[2, j]
        out[:, j] = column
    return out


def compute_extent(points: np.ndarray) -> np.ndarray:
    """(2, 3) float32 bounding box of float32 points, as ``UsdGeom.PointBased.ComputeExtent``
    (:func:`compute_extents` of one block)."""
    if len(points) == 0:
        return np.zeros((2, 3), np.float32)
    return compute_extents(points, np.array([0, len(points)]))[0]


def compute_extents(points: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """(M, 2, 3) float32 :func:`compute_extent` of each block of rows ``starts[m]`` to
    ``starts[m + 1]`` (none empty), in one reduction over all of them.

    A minimum or maximum of finite floats is one of them whatever the order, so numpy's
    reductions give USD's values; USD keeps the first of equal candidates, so a zero bound
    carries the sign of its axis' first zero (-0 and +0 compare equal). A block with
    non-finite points goes to USD itself. Copying a frame into a ``VtArray`` for USD costs
    four times this (the reductions run on a transposed copy: numpy reduces (V, 3) along V
    one row at a time).
    """
    columns = np.ascontiguousarray(points.T, np.float32)
    first = starts[:-1]
    extents = np.stack([np.minimum.reduceat(columns, first, axis=1).T,
                        np.maximum.reduceat(columns, first, axis=1).T], axis=1)
    for block in np.flatnonzero(~np.isfinite(extents).all(axis=(1, 2))):
        extents[block] = UsdGeom.PointBased.ComputeExtent(Vt.Vec3fArray.FromNumpy(
            np.ascontiguousarray(points[starts[block]:starts[block + 1]], np.float32)))
    for block, row, axis in zip(*np.nonzero(extents == 0), strict=True):
        column = columns[axis, starts[block]:starts[block + 1]]
        extents[block, row, axis] = column[np.argmax(column == 0)]
    return extents


class SkeletonFrames:
    """What every mesh bound to one skeleton's motion shares at a frame: its joints'
    rotations and the inverse transposes that skin normals. A character of many meshes works
    them out once per frame, not once per mesh; the last frames' are kept (frames baked on
    several threads may ask in any order)."""

    def __init__(self, skinning_xforms: np.ndarray):
        self.skinning_xforms = skinning_xforms
        self.rotations = lru_cache(maxsize=_KEPT_FRAMES)(self._rotations)
        self.normal_xforms = lru_cache(maxsize=_KEPT_FRAMES)(self._normal_xforms)
        self.vt_xforms = lru_cache(maxsize=_KEPT_FRAMES)(self._vt_xforms)
        self._bends: dict[bytes, Callable[[int], np.ndarray]] = {}

    @classmethod
    def of_meshes(cls, meshes: list[SkinnedMesh]) -> list[SkeletonFrames]:
        """One per mesh, the same one for the meshes one skeleton's motion drives."""
        skeletons: list[SkeletonFrames] = []
        out = []
        for mesh in meshes:
            skeleton = next((s for s in skeletons if s.drives(mesh.skinning_xforms)), None)
            if skeleton is None:
                skeleton = cls(mesh.skinning_xforms)
                skeletons.append(skeleton)
            out.append(skeleton)
        return out

    def drives(self, skinning_xforms: np.ndarray) -> bool:
        """True if a mesh of these ``skinning_xforms`` moves with this skeleton's motion."""
        return (skinning_xforms is self.skinning_xforms
                or (skinning_xforms.shape == self.skinning_xforms.shape
                    and _same_bits(skinning_xforms, self.skinning_xforms)))

    def _rotations(self, frame: int) -> np.ndarray:
        """(J, 3, 3) the rotation part of each joint's motion, scale removed."""
        u, _, vt = np.linalg.svd(self.skinning_xforms[frame][:, :3, :3])
        rotations = u @ vt
        rotations.flags.writeable = False  # one array for every mesh that asks
        return rotations

    def _normal_xforms(self, frame: int) -> Vt.Matrix3dArray:
        return Vt.Matrix3dArray([_inverse_transpose(m) for m in self.skinning_xforms[frame]])

    def bends_of(self, parents: np.ndarray, back: np.ndarray, on: np.ndarray
                 ) -> Callable[[int], np.ndarray]:
        """:meth:`JointPairs.bends` by frame for a joint structure (``parents`` and the unit
        bone directions ``back`` and ``on`` at bind time), shared by every mesh of this
        motion with the same structure (a character's meshes each worked it out again)."""
        key = b"".join(np.ascontiguousarray(a).tobytes() for a in (parents, back, on))
        found = self._bends.get(key)
        if found is None:
            found = self._bends[key] = lru_cache(maxsize=_KEPT_FRAMES)(
                partial(_joint_bends, self.rotations, parents, back, on))
        return found

    def _vt_xforms(self, frame: int) -> Vt.Matrix4dArray:
        """The frame's skinning transforms as the kernel takes them (usd-core's arrays are
        copy-on-write: the kernel only reads them)."""
        return Vt.Matrix4dArray.FromNumpy(self.skinning_xforms[frame])


class NativeSkinner:
    """Skins one mesh frame by frame with ``UsdSkel.SkinPoints``; influences converted once."""

    def __init__(self, mesh: SkinnedMesh, method: str | None = None,
                 skeleton: SkeletonFrames | None = None):
        """``method``: a kernel other than the prim's own (``skel:skinningMethod``);
        ``skeleton``: the per-frame joint values shared with other meshes of its motion."""
        self.mesh = mesh
        self.skeleton = skeleton or SkeletonFrames(mesh.skinning_xforms)
        self.method = method or mesh.skinning_method
        self._method = _METHOD_TOKENS.get(self.method)
        self._pairs: JointPairs | None = None
        self._twist = self.pairs if self.method == HYBRID else None
        self._indices = Vt.IntArray.FromNumpy(np.ascontiguousarray(mesh.joint_indices.ravel()))
        self._weights = Vt.FloatArray.FromNumpy(np.ascontiguousarray(mesh.joint_weights.ravel()))
        self._rest = Vt.Vec3fArray.FromNumpy(mesh.rest_points)
        # Copied per frame; posed normals (blend shapes) come per frame instead.
        self._rest_normals = (None if mesh.normals is None or mesh.posed_rest_normals is not None
                              else Vt.Vec3fArray.FromNumpy(mesh.normals))
        self._normal_indices, self._normal_weights = self._indices, self._weights
        # One Gf matrix when the bind transform does not change (it rarely does).
        binds = mesh.geom_bind
        constant = len(binds) and _same_bits(binds, np.broadcast_to(binds[0], binds.shape))
        self._geom_bind = Gf.Matrix4d(*binds[0].ravel()) if constant else None
        self._normal_bind = _inverse_transpose(binds[0]) if constant else None
        # And one for the normals' way into the mesh's space when the mesh does not move
        # against its skeleton (a Gf inverse a mesh-frame cost a character 1 % of its bake).
        moves = mesh.skel_to_mesh
        self._normals_to_mesh = (
            _normal_matrix(moves[0]) if mesh.normals is not None and len(moves)
            and _same_bits(moves, np.broadcast_to(moves[0], moves.shape)) else None)
        if mesh.normals_interpolation == "faceVarying":
            # One influence set per face-vertex, taken from the point it refers to.
            corners = mesh.face_vertex_indices
            self._normal_indices = Vt.IntArray.FromNumpy(mesh.joint_indices[corners].ravel())
            self._normal_weights = Vt.FloatArray.FromNumpy(mesh.joint_weights[corners].ravel())

    @property
    def pairs(self) -> JointPairs:
        """The influence pairs' twist and bend sides (built on first use)."""
        if self._pairs is None:
            self._pairs = JointPairs(self.mesh, self.skeleton)
        return self._pairs

    def joint_bends(self, frame: int) -> np.ndarray:
        """(J, 2, 3) into which side each joint bends (:meth:`JointPairs.bends`)."""
        return self.pairs.bends(frame)

    def blend_loss(self, frame: int) -> np.ndarray:
        """(V,) how much volume linear blending takes from each point (:meth:`JointPairs.
        blend_loss`); the hybrid kernel's twist share loses none."""
        return self.pairs.blend_loss(frame, twist_kept=self.method == HYBRID)

    @property
    def deforms(self) -> bool:
        """False for prims moved by blend shapes only: their points stay in the prim's space."""
        return self.mesh.influences_per_point > 0

    def skin_points(self, frame: int) -> np.ndarray:
        """(V, 3) float32 skinned points in skeleton space at ``mesh.times[frame]``."""
        return self.skin_with_reference(frame)[0]

    def skin_with_reference(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """The skinned points and the points of the kernel that skins the normals.

        They are the same array except for the hybrid kernel, whose normals are skinned
        linearly (a blend of two kernels' normals would not match either surface).
        """
        mesh = self.mesh
        source = mesh.posed_rest_points
        if not self.deforms:
            points = (source[frame] if source is not None else mesh.rest_points).copy()
            return points, points
        if self._twist is None:
            points = self._skin(self._method, frame=frame)
            return points, points
        return _hybrid(partial(self._skin, frame=frame), self._twist.twist(frame))

    def _skin(self, method, subset: np.ndarray | None = None, *, frame: int) -> np.ndarray:
        """(V, 3) float32 points skinned by ``method``, or only those at ``subset``'s indices."""
        mesh = self.mesh
        source = mesh.posed_rest_points
        rest = source[frame] if source is not None else mesh.rest_points
        geom_bind = (self._geom_bind if self._geom_bind is not None
                     else Gf.Matrix4d(*mesh.geom_bind[frame].ravel()))
        return _native_skin(method, geom_bind, self.skeleton.vt_xforms(frame), rest,
                            (mesh.joint_indices, mesh.joint_weights),
                            (None if source is not None else self._rest, self._indices,
                             self._weights), subset,
                            f"{mesh.prim_path}: native skinning failed at frame {frame}")

    def to_mesh_space(self, skel_points: np.ndarray, frame: int,
                      out: np.ndarray | None = None) -> np.ndarray:
        """(V, 3) float32 points in the mesh's own space (the bake's ``skelToGprim``), into
        ``out`` if given.

        ``skel_points`` may be float64 (corrected points): they are transformed in double and
        rounded once, as Gf does for float input.
        """
        if not self.deforms:
            if out is None:
                return skel_points.astype(np.float32)
            out[...] = skel_points
            return out
        return transform_points_f32(skel_points, self.mesh.skel_to_mesh[frame], out)

    def mesh_space_frame(self, skel_points: np.ndarray, frame: int, *,
                         reuse: bool = False) -> np.ndarray:
        """:meth:`to_mesh_space` as a read-only view of a ``Vt.Vec3fArray``, which the USD
        writer authors as it is (:mod:`volskin_cli._vt`).

        With ``reuse`` the caller says it is done with ``skel_points``: points that are a
        VtArray's whole storage (the kernel's output, as :meth:`skin_with_reference` returns
        it, in storage of its own) are then moved in place. Other points (corrected, float64),
        or any without ``reuse``, go into a new VtArray.
        """
        kept = skel_points if reuse and vtarray_of(skel_points) is not None else np.asarray(
            Vt.Vec3fArray(len(skel_points)))
        self.to_mesh_space(skel_points, frame, out=writable(kept))
        return kept

    def skin_normals(self, frame: int, turn=None, skel_normals: np.ndarray | None = None
                     ) -> np.ndarray | None:
        """(N, 3) float32 normals in the mesh's own space, as the bake skins them, or None.

        The hybrid kernel skins normals linearly (the bake then turns them onto its surface).
        ``turn``, if given, maps the (N, 3) skeleton-space normals to new ones before they go
        to the mesh's space (the corrected surface's tilt, :mod:`volskin_cli.normals`);
        ``skel_normals`` are skeleton-space normals to take instead (:meth:`skinned_normals`,
        turned with other meshes' in one pass).
        """
        mesh = self.mesh
        if mesh.normals is None:
            return None
        source = mesh.posed_rest_normals
        if not self.deforms:
            return (source[frame] if source is not None else mesh.normals).copy()
        skinned = skel_normals
        if skinned is None:
            skinned = self.skinned_normals(frame)
            if turn is not None:
                skinned = turn(skinned.astype(np.float64))
        to_mesh = (self._normals_to_mesh if self._normals_to_mesh is not None
                   else _normal_matrix(mesh.skel_to_mesh[frame]))
        return transform_directions(skinned, to_mesh, np.float32)

    def skinned_normals(self, frame: int) -> np.ndarray:
        """(N, 3) float32 skeleton-space normals as the kernel skins them (of a deformed prim
        with normals; :meth:`skin_normals` takes them to the mesh's space)."""
        source = self.mesh.posed_rest_normals
        method = self._method if self._twist is None else _METHOD_TOKENS[LINEAR]
        return self._skin_normals(method, None if source is None else source[frame], frame)

    def _skin_normals(self, method, normals: np.ndarray | None, frame: int) -> np.ndarray:
        """(N, 3) float32 skinned ``normals`` (a read-only view of the kernel's VtArray), or
        the mesh's rest normals where None (copied from a VtArray made once: ``FromNumpy``
        converts float by float, twice as slow)."""
        mesh = self.mesh
        values = (Vt.Vec3fArray(self._rest_normals) if normals is None
                  else Vt.Vec3fArray.FromNumpy(normals))
        ok = UsdSkel.SkinNormals(
            method, (self._normal_bind if self._normal_bind is not None
                     else _inverse_transpose(mesh.geom_bind[frame])),
            self.skeleton.normal_xforms(frame),
            self._normal_indices, self._normal_weights, mesh.influences_per_point, values, False)
        if not ok:
            raise ValueError(f"{mesh.prim_path}: native normal skinning failed at frame {frame}")
        return np.asarray(values)


class Skinning:
    """The skinners of meshes baked together, frame by frame: those a :class:`SkinGroup` can
    take, in one native call per group, the others each on its own."""

    def __init__(self, skinners: list[NativeSkinner]):
        self.skinners = skinners
        keyed: dict[tuple, list[int]] = {}
        self.groups: list[tuple[list[int], SkinGroup | None]] = []
        for k, skinner in enumerate(skinners):
            key = _group_key(skinner)
            if key is None:
                self.groups.append(([k], None))
            else:
                keyed.setdefault(key, []).append(k)
        self.groups += [(members, SkinGroup([skinners[k] for k in members])
                         if len(members) > 1 else None) for members in keyed.values()]

    def skin(self, frame: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per skinner, its :meth:`NativeSkinner.skin_with_reference` at ``frame``."""
        return self._each(frame, SkinGroup.skin, NativeSkinner.skin_with_reference)

    def blend_loss(self, frame: int) -> list[np.ndarray]:
        """Per skinner, its :meth:`NativeSkinner.blend_loss` at ``frame``."""
        return self._each(frame, SkinGroup.blend_loss, NativeSkinner.blend_loss)

    def placed(self, frame: int, points: list[np.ndarray]) -> list[tuple | None]:
        """Per skinner, its ``points`` (skeleton space, float32 or float64) in the mesh's
        own space, as :meth:`NativeSkinner.mesh_space_frame` gives them, and their extent,
        as :func:`compute_extent` does, worked out for a group's members at once (None for
        the others, and for a group whose points are not all finite)."""
        out: list = [None] * len(self.skinners)
        for members, group in self.groups:
            if group is not None:
                for k, value in zip(members, group.placed(frame, [points[k] for k in members])):
                    out[k] = value
        return out

    def _each(self, frame: int, together: Callable, alone: Callable) -> list:
        out: list = [None] * len(self.skinners)
        for members, group in self.groups:
            values = (together(group, frame) if group is not None
                      else [alone(self.skinners[members[0]], frame)])
            for k, value in zip(members, values, strict=True):
                out[k] = value
        return out


class SkinGroup:
    """Meshes that one skeleton's motion skins by one kernel, skinned in one native call a
    frame: a character of many parts paid the call, its twist and its blend loss per part.

    The kernel skins every point on its own from ``GfVec3f(geomBind.Transform(p))``, so points
    taken through their own mesh's bind once, rounded as Gf rounds them, then skinned with the
    identity get the same bits: the identity gives every finite coordinate back (``x·1 + y·0 +
    z·0 + 0``) but −0, which it turns into +0. :class:`Skinning` skins alone the meshes where
    that fails, and those that differ from the others in what the kernel takes once per call
    (:func:`_group_key`).
    """

    def __init__(self, skinners: list[NativeSkinner]):
        self.skinners = skinners
        first = skinners[0]
        self.rows = np.cumsum([0] + [s.mesh.num_points for s in skinners])
        # (as :func:`transform_points_f32` tells the identity: bit for bit)
        self._placed_by_identity = np.logical_and.reduce(
            [(s.mesh.skel_to_mesh.view(np.uint64) == IDENTITY.view(np.uint64)).all(axis=(1, 2))
             for s in skinners])
        self._skeleton, self._method = first.skeleton, first._method
        self._rest = np.concatenate([_bound_rest(s.mesh) for s in skinners])
        self._influences = tuple(np.concatenate([getattr(s.mesh, name) for s in skinners])
                                 for name in ("joint_indices", "joint_weights"))
        indices, weights = (np.ascontiguousarray(a.ravel()) for a in self._influences)
        self._vt = (Vt.Vec3fArray.FromNumpy(self._rest), Vt.IntArray.FromNumpy(indices),
                    Vt.FloatArray.FromNumpy(weights))
        self._pairs: JointPairs | None = None
        self._twist = self.pairs if first.method == HYBRID else None

    @property
    def pairs(self) -> JointPairs:
        """The members' influence pairs as one (built on first use)."""
        if self._pairs is None:
            first = self.skinners[0]
            self._pairs = JointPairs(first.mesh, self._skeleton, self._influences)
        return self._pairs

    def skin(self, frame: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per member, what its :meth:`NativeSkinner.skin_with_reference` gives at ``frame``."""
        if self._twist is None:
            points = reference = self._skin(self._method, frame=frame)
        else:
            points, reference = _hybrid(partial(self._skin, frame=frame),
                                        self._twist.twist(frame))
        rows = zip(self.rows[:-1], self.rows[1:])
        if points is reference:  # one view for both, as a mesh skinned alone gets one array
            return [(points[lo:hi],) * 2 for lo, hi in rows]
        return [(points[lo:hi], reference[lo:hi]) for lo, hi in rows]

    def blend_loss(self, frame: int) -> list[np.ndarray]:
        """Per member, what its :meth:`NativeSkinner.blend_loss` gives at ``frame``."""
        loss = self.pairs.blend_loss(frame, twist_kept=self._twist is not None)
        return [loss[lo:hi] for lo, hi in zip(self.rows[:-1], self.rows[1:])]

    def placed(self, frame: int, points: list[np.ndarray]) -> list[tuple | None]:
        """:meth:`Skinning.placed` of the members: one pass over all their points where every
        member's matrix is the identity (otherwise one per member, as each alone), one
        reduction for their extents."""
        moved = np.empty((self.rows[-1], 3), np.float32)
        if self._placed_by_identity[frame]:
            joined = np.concatenate(points)
            np.add(joined, joined.dtype.type(0.0), out=moved, casting="same_kind")
        else:
            for skinner, member, lo, hi in zip(self.skinners, points, self.rows[:-1],
                                               self.rows[1:]):
                transform_points_f32(member, skinner.mesh.skel_to_mesh[frame], moved[lo:hi])
        if not np.isfinite(moved).all():
            return [None] * len(self.skinners)
        return [(in_vtarray(moved[lo:hi]), extent) for lo, hi, extent in
                zip(self.rows[:-1], self.rows[1:], compute_extents(moved, self.rows))]

    def _skin(self, method, subset: np.ndarray | None = None, *, frame: int) -> np.ndarray:
        return _native_skin(method, _IDENTITY_BIND, self._skeleton.vt_xforms(frame), self._rest,
                            self._influences, self._vt, subset,
                            f"native skinning of {len(self.skinners)} meshes failed at frame "
                            f"{frame}")


_IDENTITY_BIND = Gf.Matrix4d(1)


def _group_key(skinner: NativeSkinner) -> tuple | None:
    """What the meshes one :class:`SkinGroup` skins share, or None where a mesh is skinned on
    its own (blend shapes, a moving or non-affine bind, or a bound point the identity would
    not give back)."""
    mesh = skinner.mesh
    if (not skinner.deforms or mesh.posed_rest_points is not None or not mesh.num_points
            or skinner._geom_bind is None
            or not np.array_equal(mesh.geom_bind[0][:, 3], [0.0, 0.0, 0.0, 1.0])):
        return None
    bound = _bound_rest(mesh)
    if np.any((bound == 0) & np.signbit(bound)):
        return None
    return (id(skinner.skeleton), skinner.method, mesh.influences_per_point,
            mesh.joint_bind_xforms.tobytes(), mesh.joint_parents.tobytes())


def _bound_rest(mesh: SkinnedMesh) -> np.ndarray:
    """(V, 3) float32 rest points through the mesh's (constant) bind, as the kernel does:
    Gf's whole sum, whatever the matrix (an identity with −0 entries may keep a −0)."""
    return transform_points(mesh.rest_points, mesh.geom_bind[0]).astype(np.float32)


def _native_skin(method, geom_bind: Gf.Matrix4d, xforms: Vt.Matrix4dArray, rest: np.ndarray,
                 influences: tuple[np.ndarray, np.ndarray], converted: tuple,
                 subset: np.ndarray | None, failure: str) -> np.ndarray:
    """(V, 3) float32 ``rest`` points skinned by ``method``, or only those at ``subset``'s
    indices. ``converted``: the points and influences as the kernel takes them (the points, a
    VtArray the kernel skins a copy of, or None to convert ``rest``). The kernel skins each
    point on its own, so a subset gets the same bits; copying its influences out pays while
    it is a minority."""
    points, indices, weights = converted
    if subset is not None:
        points = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(rest[subset]))
        indices = Vt.IntArray.FromNumpy(influences[0][subset].ravel())
        weights = Vt.FloatArray.FromNumpy(influences[1][subset].ravel())
    else:
        points = Vt.Vec3fArray.FromNumpy(rest) if points is None else Vt.Vec3fArray(points)
    if not UsdSkel.SkinPoints(method, geom_bind, xforms, indices, weights,
                              influences[0].shape[1], points, False):
        raise ValueError(failure)
    return np.asarray(points)  # a read-only view that keeps the VtArray alive: no copy


def _hybrid(skin: Callable, twist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hybrid kernel's points and the linear ones: linear blending moved towards dual
    quaternions' by ``twist`` where it is positive (``skin(method, subset)`` skins the points
    at ``subset``, or all of them)."""
    linear = skin(_METHOD_TOKENS[LINEAR])
    twisted = np.flatnonzero(twist > 0)
    if not len(twisted):
        return linear, linear
    if 2 * len(twisted) < len(twist):
        dual = skin(_METHOD_TOKENS[DUAL_QUATERNION], twisted)
    else:
        dual = skin(_METHOD_TOKENS[DUAL_QUATERNION])[twisted]
    blended = linear.copy()
    blended[twisted] = (linear[twisted] + twist[twisted, None]
                        * (dual.astype(np.float64) - linear[twisted]))
    return blended, linear


class JointPairs:
    """What each point's pairs of influences do at a frame: twist, and where a bend's inside is.

    A point's value averages its influence pairs ``(a, b)`` by ``w_a w_b``, so it is smooth in
    the weights as well as in the pose.

    ``twist``: how much of the skin twists rather than bends, from 0 (bend) to 1 (twist).
    Linear blending pinches a twisted limb to a line (the candy wrapper), which no volume
    correction along the normals can reopen; dual quaternions keep it round but fold an elbow
    into a thin crease. The hybrid kernel blends the two per point by this weight, so a bend is
    skinned linearly (its lost volume then comes back as an outward bulge) and a twist by dual
    quaternions. For rotations ``R_a``, ``R_b`` and the bone direction ``l`` between the two
    joints at bind time, the relative rotation's twist share about ``l`` is
    ``(q_v · l)² / |q_v|²`` for its quaternion's vector part ``q_v``; with ``c = cos φ`` that is
    ``((l R_a) · (l R_b) − c) / (1 − c)``, smooth in the pose and free of sign choices.

    :meth:`bends` gives, per joint, where the inside of its bend is (see there).
    """

    def __init__(self, mesh: SkinnedMesh, skeleton: SkeletonFrames | None = None,
                 influences: tuple[np.ndarray, np.ndarray] | None = None):
        """``influences``: the (V, K) joint indices and weights of other points bound to the
        mesh's joints (a :class:`SkinGroup`'s) instead of the mesh's own."""
        skeleton = skeleton or SkeletonFrames(mesh.skinning_xforms)
        self._rotations = skeleton.rotations
        self._last_motion: tuple = (None, None)
        positions = mesh.joint_bind_xforms[:, 3, :3]
        parents = mesh.joint_parents
        self._bends = skeleton.bends_of(
            parents, _unit(positions[np.maximum(parents, 0)] - positions),
            bone_axes(positions, parents))
        indices, weights = influences or (mesh.joint_indices, mesh.joint_weights)
        idx = indices.astype(np.int64)
        w = weights.astype(np.float64)
        total = w.sum(axis=1, keepdims=True)
        w = np.divide(w, total, out=np.zeros_like(w), where=total > 0)
        slots = [(k, m) for k in range(idx.shape[1]) for m in range(k + 1, idx.shape[1])]
        n_joints = len(mesh.joint_names)
        if not slots or n_joints < 2:
            self._pairs = np.zeros((0, 2), np.int64)
            self._entry_point = self._entry_pair = np.zeros(0, np.int64)
            self._entry_weight = np.zeros(0)
            self._norm = np.zeros(len(idx))
            return
        # Only the weighted (point, pair) entries, in point order: most slots are empty (a
        # point of one bone has none), and a frame's average then reads a few percent of them.
        # Gathered slot by slot: of the size of all slots, only the norm's weights are held.
        codes, keys, weights = [], [], []
        for slot, (k, m) in enumerate(slots):
            a, b, weight = idx[:, k], idx[:, m], w[:, k] * w[:, m]
            rows = np.flatnonzero((weight > 0) & (a != b) & (np.minimum(a, b) >= 0)
                                  & (np.maximum(a, b) < n_joints))
            a, b = a[rows], b[rows]
            codes.append(rows * len(slots) + slot)
            keys.append(np.minimum(a, b) * n_joints + np.maximum(a, b))
            weights.append(weight[rows])
        code, gathered = np.concatenate(codes), np.concatenate(weights)
        order = np.argsort(code)
        unique, self._entry_pair = np.unique(np.concatenate(keys)[order], return_inverse=True)
        self._pairs = np.stack([unique // n_joints, unique % n_joints], axis=1)
        self._entry_point = code[order] // len(slots)
        self._entry_weight = gathered[order]
        # Summed over the slots as one (V, slots) row each, as numpy sums a row (pairwise from
        # eight slots on), so the norm does not depend on how the entries were gathered.
        pair_weight = np.zeros((len(idx), len(slots)))
        pair_weight.flat[code] = gathered
        self._norm = pair_weight.sum(axis=1)
        first, second = self._pairs[:, 0], self._pairs[:, 1]
        self._bone = _unit(positions[second] - positions[first])

    def bends(self, frame: int) -> np.ndarray:
        """(J, 2, 3) float64: into which side, at bind time, each joint bends at ``frame``.

        For a joint ``c`` with parent ``q``: the sum of the two posed unit bone directions
        leaving ``c`` (back to ``q``, and on along ``c``'s own bone, or straight on for a leaf)
        is zero for a straight limb and points into the bend, with length ``2 cos(θ/2)`` for
        bones at angle θ. Row 0 brings it back to bind time by ``q``'s rotation (for points on
        the parent's side of the joint), row 1 by ``c``'s (the child's side). Its dot product
        with the unit direction from ``c`` to a point at bind time says how far the point sits
        on the inside of that bend (up to 2 at a sharp inner crease, negative outside).
        The array is read-only: the meshes of one skeleton's motion share it.
        """
        return self._bends(frame)

    def _average(self, per_pair: np.ndarray) -> np.ndarray:
        mixed = np.bincount(self._entry_point, weights=self._entry_weight
                            * per_pair[self._entry_pair], minlength=len(self._norm))
        # (np.bincount of no entries gives integers: a mesh whose pairs all have zero weight)
        return np.divide(mixed, self._norm, out=np.zeros(len(self._norm)), where=self._norm > 0)

    def twist(self, frame: int) -> np.ndarray:
        """(V,) float64 twist weight of every point at ``frame``."""
        if len(self._pairs) == 0:
            return np.zeros(len(self._norm))
        cos, twist = self._pair_motion(frame)
        return self._average(twist)

    def blend_loss(self, frame: int, twist_kept: bool) -> np.ndarray:
        """(V,) float64 how much volume linear blending takes from each point at ``frame``:
        ``Σ_pairs 2 w_a w_b (1 − cos φ_ab)``, which is ``1 − det`` of the blend of two
        rotations by φ (``det((1 − t) I + t R) = 1 − 2 t (1 − t)(1 − cos φ)``), 0 at rest and
        under rigid motion. With ``twist_kept`` (the hybrid kernel) a pair's twist share is
        skinned by dual quaternions, which lose nothing, and only its bend share counts."""
        if len(self._pairs) == 0:
            return np.zeros(len(self._norm))
        cos, twist = self._pair_motion(frame)
        loss = 2.0 * (1.0 - cos) * ((1.0 - twist) if twist_kept else 1.0)
        return np.bincount(self._entry_point, weights=self._entry_weight * loss[self._entry_pair],
                           minlength=len(self._norm))

    def _pair_motion(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Per pair, ``cos φ`` of the relative rotation and its twist share about the bone
        (the last frame's kept: the twist and the blend loss both ask for it)."""
        kept_frame, kept = self._last_motion
        if kept_frame == frame:
            return kept
        motion = self._motion(frame)
        self._last_motion = (frame, motion)
        return motion

    def _motion(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        rotations = self._rotations(frame)
        ra, rb = rotations[self._pairs[:, 0]], rotations[self._pairs[:, 1]]
        cos = (np.einsum("pij,pij->p", ra, rb) - 1.0) / 2.0
        along = np.einsum("pj,pj->p", np.einsum("pi,pij->pj", self._bone, ra),
                          np.einsum("pi,pij->pj", self._bone, rb))
        twist = np.clip((along - cos) / (1.0 - cos + _TWIST_SOFTENING), 0.0, 1.0)
        twist[twist < _NO_TWIST] = 0.0  # rounding of a pure bend: keep it linear, bit for bit
        return cos, np.where(np.linalg.norm(self._bone, axis=1) > 0, twist, 0.0)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal float64 arrays bit for bit (``==`` takes −0 for +0, whose bits the kernel keeps)."""
    return np.array_equal(np.ascontiguousarray(a, np.float64).view(np.uint64),
                          np.ascontiguousarray(b, np.float64).view(np.uint64))


def _joint_bends(rotations: Callable[[int], np.ndarray], parents: np.ndarray,
                 back: np.ndarray, on: np.ndarray, frame: int) -> np.ndarray:
    """:meth:`JointPairs.bends` at ``frame``, read-only (one array for every mesh)."""
    out = np.zeros((len(parents), 2, 3))
    has = np.flatnonzero(parents >= 0)
    if len(has):
        turned = rotations(frame)
        parent, own = turned[parents[has]], turned[has]
        bend = (np.einsum("pi,pij->pj", back[has], parent)
                + np.einsum("pi,pij->pj", on[has], own))
        out[has, 0] = np.einsum("pj,pij->pi", bend, parent)  # s @ R_q^T
        out[has, 1] = np.einsum("pj,pij->pi", bend, own)
    out.flags.writeable = False
    return out


def _unit(vectors: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.divide(vectors, length, out=np.zeros_like(vectors), where=length > 0)


def _inverse_transpose(matrix: np.ndarray) -> Gf.Matrix3d:
    """Gf's own inverse transpose of the rotation part, as the bake computes it."""
    return Gf.Matrix4d(*matrix.ravel()).ExtractRotationMatrix().GetInverse().GetTranspose()


def _normal_matrix(matrix: np.ndarray) -> np.ndarray:
    """(3, 3) float64 :func:`_inverse_transpose`, as :func:`transform_directions` takes it."""
    matrix3 = np.array(_inverse_transpose(matrix), np.float64).reshape(3, 3)
    matrix3.flags.writeable = False  # one array for every frame
    return matrix3

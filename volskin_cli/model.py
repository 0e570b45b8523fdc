"""The format-neutral data model: readers produce it, writers consume it, the solver sees only it.

Conventions (shared by every format):

- Matrices are ``(4, 4) float64`` in the **row-vector** convention of OpenUSD's Gf: a point
  ``p`` maps to ``p @ M[:3, :3] + M[3, :3]`` and ``A @ B`` means "apply A, then B".
  glTF's column-major arrays read row-major are already in this form (gltf.md §4).
- Skinning happens in **skeleton space**: ``bind = rest_points · geom_bind`` is the bind-pose
  shape, ``skel_p = Σ_k w_k · (bind · skinning_xforms[idx_k])``. ``skel_to_mesh`` then takes
  skeleton space to the mesh's own (output) space, where point caches are written.
- Volume correction happens in skeleton space, against the bind-pose shape (method.md §4), so a
  moving or scaled mesh transform never changes the target volume.
- Arrays are read-only once a model object is built; per-frame arrays have a leading ``T`` axis
  matching ``times``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

LINEAR = "classicLinear"
DUAL_QUATERNION = "dualQuaternion"
SKINNING_METHODS = (LINEAR, DUAL_QUATERNION)
HYBRID = "hybrid"  # volskin's twist-aware blend of the two (skinning.JointPairs)
# Joints a skin (a skeleton, a glTF skin, a prim's own joint order) may have. Rigs of film
# and games have hundreds to a few thousand; more is a corrupt or hostile file, refused
# before its per-joint data is read. (The precompute's segmentation still holds arrays of
# joints × joints, regions.py, issue 26: 1.8 GB at this cap.)
MAX_JOINTS = 10_000


def joint_cap_problem(count: int) -> str | None:
    """Why a skin of ``count`` joints is refused, or None when it fits under the cap."""
    if count <= MAX_JOINTS:
        return None
    return f"{count:,} joints exceed the limit of {MAX_JOINTS:,} joints per skin"


# Prims one bake may bake (skinned meshes, one per glTF primitive, and rigid prims, after
# --prims): each costs its frames' fixed overhead (some 0.13 ms a frame plain, 1 ms
# corrected), so a small file of thousands of meshes would run for minutes. Raised with
# --max-prims (a crowd shot), as --max-frames raises the frame cap.
MAX_PRIMS = 1_000


def prim_cap_problem(count: int, max_prims: int = MAX_PRIMS) -> str | None:
    """Why baking ``count`` prims is refused, or None when they fit under the cap."""
    if count <= max_prims:
        return None
    return (f"{count:,} skinned and rigid prims to bake exceed the limit of {max_prims:,} "
            "(select fewer with --prims, or raise it with --max-prims)")


def bone_axes(positions: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(J, 3) unit direction of each joint's bone: to its children's mean, or for a leaf on
    from its parent (zero where neither exists)."""
    positions = np.asarray(positions, np.float64)
    parents = np.asarray(parents, np.int64)
    count = len(parents)
    child = np.flatnonzero(parents >= 0)  # one pass over the joints, not one per joint
    kids = np.bincount(parents[child], minlength=count)[:count]
    sums = np.zeros((count, 3))
    for axis in range(3):
        sums[:, axis] = np.bincount(parents[child], weights=positions[child, axis],
                                    minlength=count)[:count]
    axes = np.zeros_like(positions)
    inner = kids > 0
    axes[inner] = sums[inner] / kids[inner, None] - positions[inner]
    leaf = ~inner & (parents >= 0)
    axes[leaf] = positions[leaf] - positions[parents[leaf]]
    length = np.linalg.norm(axes, axis=1, keepdims=True)
    return np.divide(axes, length, out=np.zeros_like(axes), where=length > 0)


MESH = "mesh"
CURVES = "curves"
POINTS = "points"


def _frozen(array: np.ndarray | None, dtype, shape: tuple, name: str) -> np.ndarray | None:
    """``array`` read-only, after checking its shape (``-1`` matches any length): a copy,
    except of an array that is already read-only, C-ordered, of ``dtype`` and owns its memory,
    which is kept as it is. A reader passes such arrays to share one skeleton's per-frame
    transforms between the meshes it drives (1.5 MB per mesh of a 200-part character); it
    must take no writable view of them first, and never make them writable again."""
    if array is None:
        return None
    if not (isinstance(array, np.ndarray) and not array.flags.writeable
            and array.flags.owndata and array.flags.c_contiguous and array.dtype == dtype):
        array = np.array(array, dtype=dtype, order="C")
    if array.ndim != len(shape) or any(s not in (-1, n) for s, n in zip(shape, array.shape)):
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class Placement:
    """Where a prim sits in its scene, for writers that rebuild the hierarchy.

    ``paths``: the prim's outermost placed ancestor down to the prim itself (the chain starts
    below any prim that resets the transform stack); ``local_xforms`` (N, T, 4, 4): each one's
    transform relative to the one before it at the prim's times, so that their product, innermost
    first, is the prim's local-to-world transform.

    ``resets_xform_stack``: the prim ignores its ancestors' transforms (a skinned glTF mesh
    ignores its node's), so its own transform alone is its local-to-world; the ancestors are
    listed to keep the hierarchy (and place what else hangs from them). ``animated``: per path,
    whether the source animates that transform (a writer keys it even over frames where it
    holds still, so every chunk of a bake authors the same attributes); empty: unknown.
    """

    paths: tuple[str, ...]
    local_xforms: np.ndarray
    resets_xform_stack: bool = False
    animated: tuple[bool, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "local_xforms", _frozen(
            self.local_xforms, np.float64, (len(self.paths), -1, 4, 4), "local_xforms"))


TEXCOORD = "texCoord"
COLOR = "color"
OPACITY = "opacity"
PRIMVAR_ROLES = (TEXCOORD, COLOR, OPACITY)


@dataclass(frozen=True, eq=False)
class CornerPrimvar:
    """A primvar a writer may carry (UVs, display colour or opacity), resolved to one value per
    face corner (``face_vertex_indices`` order) whatever its interpolation and indexing, so a
    writer whose attributes live per vertex can split points where corners disagree.

    ``values`` (corners, C) float32; ``role``: one of ``PRIMVAR_ROLES``; ``name``: as authored.
    """

    name: str
    role: str
    values: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "values",
                           _frozen(self.values, np.float32, (-1, -1), "values"))
        if self.role not in PRIMVAR_ROLES:
            raise ValueError(f"unknown primvar role {self.role!r}")


@dataclass(frozen=True, eq=False)
class TextureImage:
    """An image file's bytes as read (never decoded), for a writer that embeds or copies it."""

    name: str
    mime_type: str
    data: bytes


@dataclass(frozen=True)
class TextureRef:
    """A texture lookup feeding one surface input: ``channels`` read from the image (``rgb``,
    ``r``, ``g``, ``b``, ``a``, ``rgba``), times ``scale`` plus ``bias`` (RGBA), at the texture
    coordinates of primvar ``texcoord`` (None: the first), wrapped per axis (``repeat``,
    ``mirror``, ``clamp``, ``black``, ``useMetadata``)."""

    image: TextureImage
    channels: str = "rgb"
    texcoord: str | None = None
    wrap_s: str = "useMetadata"
    wrap_t: str = "useMetadata"
    scale: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    bias: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False)
class Surface:
    """A bound physically based surface in UsdPreviewSurface's terms (the neutral vocabulary):
    ``values`` input name → authored value (a tuple of floats), ``textures`` input name → the
    texture that drives it; ``problems``: what a reader found it cannot describe (a shader that
    is no UsdPreviewSurface, a node between input and texture, a missing file), one phrase each.
    """

    name: str
    values: dict = field(default_factory=dict)
    textures: dict = field(default_factory=dict)
    problems: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class SkinnedMesh:
    """One skinned point-based prim (mesh, curves or points) and its animation over ``times``.

    Arrays (V points, K influences per point, J joints in this prim's joint order, T frames):

    - ``rest_points`` (V, 3) float32: as authored, before ``geom_bind``.
    - ``face_vertex_counts`` (F,) int32 / ``face_vertex_indices`` (sum counts,) int32: polygons
      (for curves: curve vertex counts and no indices).
    - ``joint_indices`` (V, K) int32 / ``joint_weights`` (V, K) float32: as stored, unused
      slots have weight 0; not renormalised here.
    - ``joint_names`` (J,): this prim's joint order (the indices refer to it).
    - ``joint_parents`` (J,) int32: parent's index in this order, -1 for roots or parents the
      prim does not list.
    - ``joint_bind_xforms`` (J, 4, 4): joint bind transforms in skeleton space.
    - ``skinning_xforms`` (T, J, 4, 4): ``inverse(bind_j) · joint_skel_j(t)``.
    - ``geom_bind`` (T, 4, 4): mesh-to-skeleton transform at bind time.
    - ``skel_to_mesh`` (T, 4, 4): skeleton space to the mesh's own space.
    - ``root_motion`` (T, 4, 4): skinning transform of the skeleton's first root joint; a frame
      that moves with the character (method.md §6, ``axes``).
    - ``posed_rest_points`` (T, V, 3) float32 or None: pre-skinning points per frame when blend
      shapes or time-sampled points change them (None: ``rest_points`` at every frame).
    - ``normals`` (N, 3) float32 or None, with ``normals_interpolation`` (vertex, varying,
      faceVarying); skinned by the inverse transpose of each transform's rotation part.
    - ``posed_rest_normals`` (T, N, 3) float32 or None: pre-skinning normals per frame when
      blend-shape normal offsets change them.
    - ``source_ref``: a format-specific locator in the source file (glTF: node, mesh and
      primitive indices and the baked animation's, or None), for a writer that rewrites its
      own format's input.
    - ``bind_shape`` (V, 3) float64 or None: the bind-pose shape in skeleton space when it is not
      ``rest_points · geom_bind`` (glTF with dequantization or scale folded into the IBMs).
    - ``placement``: the prim's ancestors and transforms, or None.
    - ``primvars``: the UVs and display colour/opacity per face corner (meshes), texture
      coordinates in their reading order (``st`` first).
    - ``surface``: the bound material's surface, or None.
    - ``weight_sums`` (V,) float64 or None: what each point's skin weights summed to in the
      file, where the reader renormalised them (None: ``joint_weights`` as stored); the
      precompute leaves pieces whose weights needed a large rescale alone.
    """

    prim_path: str
    kind: str
    rest_points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    joint_names: tuple[str, ...]
    joint_parents: np.ndarray
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    joint_bind_xforms: np.ndarray
    skinning_method: str
    times: np.ndarray
    skinning_xforms: np.ndarray
    geom_bind: np.ndarray
    skel_to_mesh: np.ndarray
    root_motion: np.ndarray
    posed_rest_points: np.ndarray | None = None
    normals: np.ndarray | None = None
    normals_interpolation: str | None = None
    posed_rest_normals: np.ndarray | None = None
    source_ref: tuple = ()
    bind_shape: np.ndarray | None = None
    placement: Placement | None = None
    primvars: tuple[CornerPrimvar, ...] = ()
    surface: Surface | None = None
    weight_sums: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = len(self.rest_points)
        j = len(self.joint_names)
        t = len(self.times)
        fix = object.__setattr__
        fix(self, "rest_points", _frozen(self.rest_points, np.float32, (v, 3), "rest_points"))
        fix(self, "face_vertex_counts",
            _frozen(self.face_vertex_counts, np.int32, (-1,), "face_vertex_counts"))
        fix(self, "face_vertex_indices",
            _frozen(self.face_vertex_indices, np.int32, (-1,), "face_vertex_indices"))
        fix(self, "joint_parents", _frozen(self.joint_parents, np.int32, (j,), "joint_parents"))
        fix(self, "joint_indices",
            _frozen(self.joint_indices, np.int32, (v, -1), "joint_indices"))
        fix(self, "joint_weights",
            _frozen(self.joint_weights, np.float32, self.joint_indices.shape, "joint_weights"))
        fix(self, "joint_bind_xforms",
            _frozen(self.joint_bind_xforms, np.float64, (j, 4, 4), "joint_bind_xforms"))
        fix(self, "times", _frozen(self.times, np.float64, (t,), "times"))
        fix(self, "skinning_xforms",
            _frozen(self.skinning_xforms, np.float64, (t, j, 4, 4), "skinning_xforms"))
        fix(self, "geom_bind", _frozen(self.geom_bind, np.float64, (t, 4, 4), "geom_bind"))
        fix(self, "skel_to_mesh",
            _frozen(self.skel_to_mesh, np.float64, (t, 4, 4), "skel_to_mesh"))
        fix(self, "root_motion", _frozen(self.root_motion, np.float64, (t, 4, 4), "root_motion"))
        fix(self, "posed_rest_points",
            _frozen(self.posed_rest_points, np.float32, (t, v, 3), "posed_rest_points"))
        fix(self, "normals", _frozen(self.normals, np.float32, (-1, 3), "normals"))
        fix(self, "bind_shape", _frozen(self.bind_shape, np.float64, (v, 3), "bind_shape"))
        fix(self, "weight_sums", _frozen(self.weight_sums, np.float64, (v,), "weight_sums"))
        n = -1 if self.normals is None else len(self.normals)
        fix(self, "posed_rest_normals",
            _frozen(self.posed_rest_normals, np.float32, (t, n, 3), "posed_rest_normals"))
        if self.skinning_method not in SKINNING_METHODS:
            raise ValueError(f"unknown skinning method {self.skinning_method!r}")
        if self.kind not in (MESH, CURVES, POINTS):
            raise ValueError(f"unknown prim kind {self.kind!r}")

    @property
    def num_points(self) -> int:
        return len(self.rest_points)

    @property
    def influences_per_point(self) -> int:
        return self.joint_indices.shape[1]

    def bind_points(self) -> np.ndarray:
        """(V, 3) float64: the bind-pose shape in skeleton space, the volume reference (the
        geomBindTransform of the first frame: a time-varying one is not a rest shape)."""
        if self.bind_shape is not None:
            return self.bind_shape.copy()
        points = self.rest_points.astype(np.float64)
        return points @ self.geom_bind[0, :3, :3] + self.geom_bind[0, 3, :3]


# ``times`` is not among them: a static USD input is sampled once at the default time (NaN).
_FINITE_FIELDS = ("rest_points", "joint_weights", "joint_bind_xforms", "skinning_xforms",
                  "geom_bind", "skel_to_mesh", "root_motion", "posed_rest_points", "normals",
                  "posed_rest_normals", "bind_shape")


def mesh_problem(mesh: SkinnedMesh) -> str | None:
    """The first reason ``mesh`` is not valid input for skinning, or None: the one list of what
    valid means, checked for every format after its reader (readers check earlier with their
    own field names where they can).

    Valid: every float array finite (``times`` may hold USD's default time); weights
    non-negative; every weighted influence names one of the prim's joints; polygon counts
    non-negative and adding up to the index list; every polygon index names a point; curve
    counts adding up to the points.
    """
    for name in _FINITE_FIELDS:
        array = getattr(mesh, name)
        if array is not None and not np.isfinite(array).all():
            return f"{name}: {int((~np.isfinite(array)).sum())} values are not finite"
    if (mesh.joint_weights < 0).any():
        return f"joint_weights: {int((mesh.joint_weights < 0).sum())} weights are negative"
    used = mesh.joint_weights != 0
    outside = used & ((mesh.joint_indices < 0) | (mesh.joint_indices >= len(mesh.joint_names)))
    if outside.any():
        return (f"joint_indices: {int(outside.sum())} weighted influences refer to a joint "
                f"outside 0..{len(mesh.joint_names) - 1}")
    counts, indices = mesh.face_vertex_counts, mesh.face_vertex_indices
    if (counts < 0).any():
        return "face_vertex_counts: negative counts"
    if mesh.kind == MESH:
        if int(counts.sum(dtype=np.int64)) != len(indices):
            return (f"face_vertex_counts add up to {int(counts.sum(dtype=np.int64))}, "
                    f"face_vertex_indices has {len(indices)}")
        bad = (indices < 0) | (indices >= mesh.num_points)
        if bad.any():
            return (f"face_vertex_indices: {int(bad.sum())} indices outside "
                    f"0..{mesh.num_points - 1} (e.g. {int(indices[bad][0])})")
        for primvar in mesh.primvars:
            if len(primvar.values) != len(indices):
                return (f"primvars:{primvar.name}: {len(primvar.values)} corner values for "
                        f"{len(indices)} corners")
            if not np.isfinite(primvar.values).all():
                return f"primvars:{primvar.name}: values are not finite"
    elif mesh.kind == CURVES and int(counts.sum(dtype=np.int64)) != mesh.num_points:
        return (f"curve vertex counts add up to {int(counts.sum(dtype=np.int64))} for "
                f"{mesh.num_points} points")
    return None


@dataclass(frozen=True, eq=False)
class StaticGeometry:
    """A mesh's shape as authored, for a prim that only moves as a whole (rigidly bound or not
    skinned at all): ``points`` (V, 3) float32, polygons, vertex normals or None, and the looks
    (``SkinnedMesh.primvars``, ``SkinnedMesh.surface``)."""

    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    normals: np.ndarray | None = None
    primvars: tuple[CornerPrimvar, ...] = ()
    surface: Surface | None = None

    def __post_init__(self) -> None:
        fix = object.__setattr__
        fix(self, "points", _frozen(self.points, np.float32, (-1, 3), "points"))
        fix(self, "face_vertex_counts",
            _frozen(self.face_vertex_counts, np.int32, (-1,), "face_vertex_counts"))
        fix(self, "face_vertex_indices",
            _frozen(self.face_vertex_indices, np.int32, (-1,), "face_vertex_indices"))
        fix(self, "normals", _frozen(self.normals, np.float32, (len(self.points), 3), "normals"))

    @property
    def num_points(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class Camera:
    """A camera looking down its −Z, +Y up: ``projection`` ``perspective`` (``vertical_fov``
    in radians) or ``orthographic`` (``half_height``, scene units); ``aspect`` width over
    height; clipping planes in scene units."""

    projection: str
    aspect: float
    near: float
    far: float
    vertical_fov: float = 0.0
    half_height: float = 0.0


@dataclass(frozen=True)
class Light:
    """A light in its prim's space, shining down −Z where it has a direction: ``kind`` the
    source's type (``DistantLight``, ``SphereLight``, ...); ``intensity`` with exposure applied;
    ``cone`` (outer, inner) half-angles in radians for a shaped (spot) light, else None."""

    kind: str
    color: tuple[float, float, float]
    intensity: float
    cone: tuple[float, float] | None = None


@dataclass(frozen=True, eq=False)
class RigidPrim:
    """A prim that moves, never deforms: rigidly skinned (one influence set for the whole
    prim), or, in ``Scene.static_prims``, not skinned at all.

    ``local_xforms`` (T, 4, 4): the prim's transform relative to its parent at each time,
    the value a point cache authors on it (usdskel.md §4, "Rigid prims"). ``placement``: its
    ancestors and itself, the last with ``local_xforms`` (None: unknown); ``geometry``,
    ``camera``, ``light``: what it is, when it is a mesh, a camera or a light.
    """

    prim_path: str
    times: np.ndarray
    local_xforms: np.ndarray
    placement: Placement | None = None
    geometry: StaticGeometry | None = None
    camera: Camera | None = None
    light: Light | None = None

    def __post_init__(self) -> None:
        t = len(self.times)
        object.__setattr__(self, "times", _frozen(self.times, np.float64, (t,), "times"))
        object.__setattr__(
            self, "local_xforms", _frozen(self.local_xforms, np.float64, (t, 4, 4), "local_xforms"))


@dataclass(frozen=True)
class StageInfo:
    """Timing and unit conventions carried from input to output."""

    time_codes_per_second: float = 24.0
    frames_per_second: float = 24.0
    start_time_code: float | None = None
    end_time_code: float | None = None
    up_axis: str = "Y"
    meters_per_unit: float = 1.0


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything a reader found to bake in one input file."""

    source: Path
    format: str
    meshes: tuple[SkinnedMesh, ...]
    rigid_prims: tuple[RigidPrim, ...] = ()
    stage: StageInfo = StageInfo()
    warnings: tuple[str, ...] = ()
    files: tuple[Path, ...] = ()  # every file the reader read (layers, buffers), never to write
    # The reader's parsed, validated input (format-specific), for a writer that rewrites its
    # own format's input without reading the files a second time.
    source_data: object = None
    # Unskinned meshes, cameras and lights, for writers that rebuild the scene.
    static_prims: tuple[RigidPrim, ...] = ()


@dataclass(frozen=True, eq=False)
class MeshCache:
    """Baked result for one ``SkinnedMesh``: what a writer stores as a point cache.

    ``points``: T frames of (V, 3) float32 points in the mesh's own space, and ``normals``: T
    frames of (N, 3) float32 normals or None, each an array or a list of frames (a bake's
    frames are read-only views of VtArrays, which the USD writer authors as they are, so a USD
    output never holds a frame twice; the glTF writer stacks them where it needs an array);
    ``extents`` (T, 2, 3) float32. ``face_regions`` (F,) int32, ``face_zones`` (F,) int32 and
    ``point_gamma`` (V,) float32 are the correction's segmentation, the volume constraints
    (joint zones) whose losses it restores, and its γ map, when a correction ran.
    ``point_colors`` (V, 3) float32: optional display colours for viewers.
    """

    mesh: SkinnedMesh
    points: Sequence[np.ndarray]
    extents: np.ndarray
    normals: Sequence[np.ndarray] | None = None
    face_regions: np.ndarray | None = None
    face_zones: np.ndarray | None = None
    point_gamma: np.ndarray | None = None
    point_colors: np.ndarray | None = None

    @property
    def times(self) -> np.ndarray:
        return self.mesh.times


@dataclass(frozen=True, eq=False)
class BakedScene:
    """The writer's input: the scene it came from plus a cache per mesh, and the provenance
    every output records (volskin version, settings, input and its hash, frames)."""

    scene: Scene
    meshes: tuple[MeshCache, ...]
    settings: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)


@dataclass
class PrimCache:
    """One prim of a baked point cache as ``volskin diff`` compares it (any format's reader
    gives it). Per-frame arrays have a leading axis matching ``times``; ``topology`` is
    ``(kind, ints)``: fan-triangulated ``"triangles"`` for polygon meshes, else the format's
    own (curve vertex counts, a glTF strip's indices)."""

    prim_path: str
    times: np.ndarray
    points: np.ndarray | None = None
    normals: np.ndarray | None = None
    extents: np.ndarray | None = None
    transforms: np.ndarray | None = None
    topology: tuple[str, np.ndarray] | None = None
    primvars: dict[str, np.ndarray] = field(default_factory=dict)
    # (T, 4, 4) row-vector transforms from the prim's own space to one scene space for every
    # format, glTF's (metres, +Y up): caches of one bake in two formats meet there
    placement: np.ndarray | None = None


@dataclass
class CacheFile:
    path: Path
    format: str
    prims: dict[str, PrimCache]

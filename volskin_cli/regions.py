"""Once-per-mesh precompute for the volume correction (method.md §4, §5): pure numpy/scipy.

:func:`prepare_mesh` turns rest data into a :class:`Precomputed` that every frame reuses and that
farm tasks can save and load (:meth:`Precomputed.to_bytes` / :meth:`Precomputed.from_bytes`).
The rules below are part of the contract (reports and tests rely on them):

Welding
    Rest points closer than ``weld_tolerance × bbox diagonal`` are one vertex (transitively).
    All geometry runs on welded vertices; a welded vertex's skinned position is the mean of its
    duplicates' and every duplicate receives its corrected position, so seams never open.
Segmentation
    A vertex's joint is the one with its largest normalised weight (ties: lowest joint index); a
    polygon's joint is the one most of its corners share. A polygon tie goes to the joint whose
    corners hold more weight (sum of their dominant weights), so a quad straddling a joint
    lands on the side the weights favour and region borders do not drift with resolution; an
    exact tie goes to the **lowest joint index**. The rules depend only on the rig, never on
    vertex or face order.
Merging
    While some region has fewer than ``min_region_faces`` faces, the smallest (ties: lowest joint
    index) merges into the neighbour it shares the most edges with (ties: lowest joint index).
    A small region with no neighbour (a separate shell) is kept.
Joint zones (the volume constraints, ``constraints = "zones"``)
    A vertex of bone ``d`` belongs to the zone of ``d`` or of the child it projects farthest
    towards, whichever is nearer along the bone (:func:`_joint_zones`); faces take the zone
    most of their corners have, and small zones merge like regions. Zones are centred on joints
    and bounded half-way along the bones, where skin moves rigidly. ``constraints = "regions"``
    uses the regions instead.
Overrides (keyed by exact joint name)
    ``merge_into`` relabels the joint's vertices before segmentation (chains are followed);
    ``exclude`` takes the joint's faces out of every region: no constraint, and its vertices get
    γ = 0; ``pin`` sets γ = 0 on the joint's vertices, and a region whose own joint is pinned is
    reported, not solved; ``mix`` changes the µ weights for the joint's vertices.
γ (method.md §5)
    ``γ = µ_uniform·uniform + µ_joint·joint + µ_bulge·bulge`` with µ normalised to sum 1. With
    zones, ``s`` is a vertex's place in its zone (0 at the joint, 1 on the border):
    ``uniform = (1 − s²)²``, ``joint = (1 − Σ w²)² · uniform`` rescaled to peak at 1 over each
    zone's faces, and ``bulge = (4s(1−s))²``; all vanish, flat, on zone borders, and the joint
    field has no kink on the 50/50 line. With regions, ``uniform = 1``, the joint field is
    ``(1 − Σ w²)²`` per region and ``bulge = (4t(1−t))²`` with ``t`` the position along the
    region's bone (joint → mean of its children; for a leaf, the extent of the region's faces
    along parent → joint). Peaks and extents are taken over all vertices of a constraint's faces,
    border included, so they converge with mesh resolution.
Hard-skinned rigs
    With one influence per point the joint field is zero everywhere. The default mix keeps a
    bulge and a uniform share, so γ > 0 in every constraint; and whatever the mix, a constraint
    whose γ comes out all zero falls back to its bulge field (or uniform where that is zero too),
    so it never stays uncorrected merely because its weights are rigid (``constraint_fallback``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from volskin_cli.model import bone_axes
from volskin_cli.normals import fan_triangles
from volskin_cli.options import RegionOptions
from volskin_cli.proximity import CELL_EDGES
from volskin_cli.vectors import cross_rows, row_lengths
from volskin_cli.volume import CappedVolumes, blend_with_neighbours

FORMAT_VERSION = 3
# Neighbour-averaging passes over each vertex's zone thickness (Precomputed.even_thickness).
EVEN_PASSES = 4
# Shells and zones whose rest volume is below FLAT_VOLUME × area^1.5 are flat (a sphere has
# 0.094, a 30:1 plate 0.01); shells whose skin weights were rescaled by more than a factor of
# exp(RESCALED_WEIGHTS) on average (area-weighted |ln(sum)|; 1.25 here) are left alone too.
FLAT_VOLUME = 0.01
# A shell holding less than this share of its mesh's volume and no joint zone of its own is a
# small separate piece (a strap, a button) the correction leaves alone.
SMALL_SHELL = 0.002
# Triangles whose longest edge is more than this many times their height are slivers, whose
# corners the correction moves together (Precomputed.sliver_average).
SLIVER_ASPECT = 4.0
RESCALED_WEIGHTS = float(np.log(1.25))
MAX_STORED_BYTES = 512 * 2**20  # decoded arrays of one saved precompute (~4M-point meshes)
_FIRST_FACES = 1024  # faces the degenerate check looks at before it looks at all
_PAIRS_AT_ONCE = 1 << 20  # (vertex, child) pairs a joint zone's projection holds at once


def _readonly(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array)
    array.flags.writeable = False
    return array


_STORED = ("weld_map", "welded_points", "triangles", "triangle_face", "face_regions",
           "region_pinned", "face_constraints", "constraint_pinned", "constraint_fallback",
           "constraint_joint_index", "constraint_centres", "constraint_axes",
           "welded_constraint",
           "welded_gamma", "vertex_area", "edge_length", "welded_weight_sum")


@dataclass(frozen=True, eq=False)
class Shells:
    """The connected pieces of a mesh, each a closed volume the default correction holds.

    ``vertex_shell`` (W,) int64 and ``constraint_shell`` (C,) int64 (the shell most of a
    constraint's triangles lie in) are -1 where there is none.
    """

    volumes: CappedVolumes
    rest_volumes: np.ndarray
    vertex_shell: np.ndarray
    constraint_shell: np.ndarray
    # The shell of each input unit of the constraints' (the local scope's) volumes, with the
    # units of no shell in an extra last group: when no shell has a hole, one pass over the
    # constraints gives every shell's volume too.
    unit_shell: np.ndarray

    @property
    def closed(self) -> bool:
        return self.volumes.cap_centres.shape[0] == 0

    @property
    def count(self) -> int:
        return self.volumes.num_regions


@dataclass(frozen=True, eq=False)
class Precomputed:
    """Everything the per-frame correction needs about one mesh, computed once from rest data.

    Stored fields (saved by :meth:`to_bytes`); V input points, W welded vertices, F polygons,
    T triangles, R regions, C constraints:

    - ``weld_map`` (V,) int64: welded vertex of each input point; ``welded_points`` (W, 3)
      float64 their rest positions.
    - ``triangles`` (T,) × 3 int64 welded indices; ``triangle_face`` (T,) int64 its polygon.
    - ``face_regions`` (F,) int32: region of each input polygon, -1 for none.
    - ``region_joints``: joint name of each region; ``region_pinned`` (R,) bool.
    - ``face_constraints`` (F,) int32: the volume constraint each polygon belongs to (a joint
      zone, or its region with ``constraints = "regions"``), -1 for none;
      ``constraint_joints``: each constraint's joint; ``constraint_pinned`` (C,) bool;
      ``constraint_fallback`` (C,) bool: γ came from the hard-skinning fallback;
      ``constraint_joint_index`` (C,) int64 each constraint's joint in the mesh's joint order,
      ``constraint_centres`` (C, 3) float64 its bind position and ``constraint_axes`` (C, 3)
      the unit direction of its own bone (on to its children, or on from its parent for a
      leaf), which tells a joint's two sides apart; ``welded_constraint`` (W,)
      int64 the constraint of each welded vertex, -1 for none.
    - ``scale``: bind bounding-box diagonal.
    - ``welded_gamma`` (W,), ``vertex_area`` (W,) lumped rest area, ``edge_length`` (W,) mean
      incident rest edge length, ``welded_weight_sum`` (W,) what the vertex's skin weights
      summed to as the file stored them, all float64.

    Derived on construction (not saved): ``gamma`` (V,); ``rest_volumes`` (C,) float64, the
    capped constraint volumes; the local scope's sparse operators. On first use:
    ``total_rest_volume``, the whole mesh's (holes capped), the global scope's operators
    (``global_volumes``) and ``neighbour_average``.
    """

    num_points: int
    weld_map: np.ndarray
    welded_points: np.ndarray
    triangles: np.ndarray
    triangle_face: np.ndarray
    face_regions: np.ndarray
    region_joints: tuple[str, ...]
    region_pinned: np.ndarray
    face_constraints: np.ndarray
    constraint_joints: tuple[str, ...]
    constraint_pinned: np.ndarray
    constraint_fallback: np.ndarray
    constraint_joint_index: np.ndarray
    constraint_centres: np.ndarray
    constraint_axes: np.ndarray
    welded_constraint: np.ndarray
    scale: float
    welded_gamma: np.ndarray
    vertex_area: np.ndarray
    edge_length: np.ndarray
    welded_weight_sum: np.ndarray
    fingerprint: str
    gamma: np.ndarray = field(init=False, repr=False)
    rest_volumes: np.ndarray = field(init=False, repr=False)
    weld_average: sp.csr_matrix = field(init=False, repr=False)
    weld_is_identity: bool = field(init=False, repr=False)
    local_volumes: CappedVolumes = field(init=False, repr=False)

    def __post_init__(self) -> None:
        fix = object.__setattr__
        for name in _STORED:
            fix(self, name, _readonly(getattr(self, name)))
        welded = len(self.welded_gamma)
        counts = np.bincount(self.weld_map, minlength=welded).astype(np.float64)
        fix(self, "gamma", _readonly(self.welded_gamma[self.weld_map]))
        fix(self, "weld_average", sp.csr_matrix(
            (1.0 / counts[self.weld_map], (self.weld_map, np.arange(self.num_points))),
            shape=(welded, self.num_points)))
        fix(self, "weld_is_identity", bool(np.array_equal(self.weld_map, np.arange(welded))))
        tri_constraint = self.face_constraints[self.triangle_face].astype(np.int64)
        fix(self, "local_volumes", CappedVolumes.build(
            self.triangles, tri_constraint, len(self.constraint_joints), welded))
        fix(self, "rest_volumes", _readonly(self.local_volumes.volumes(self.welded_points)))

    @cached_property
    def global_volumes(self) -> CappedVolumes:
        """The whole mesh as one capped region (``global`` scope), built on first use."""
        return CappedVolumes.build(self.triangles, np.zeros(len(self.triangles), np.int64), 1,
                                   self.num_welded)

    @cached_property
    def shells(self) -> Shells:
        """The mesh's connected shells (welded, triangles sharing a vertex), built on first use."""
        n = self.num_welded
        tris = self.triangles
        graph = sp.csr_matrix((np.ones(2 * len(tris)), (np.r_[tris[:, 0], tris[:, 1]],
                                                        np.r_[tris[:, 1], tris[:, 2]])),
                              shape=(n, n))
        count, vertex_shell = connected_components(graph, directed=False)
        used = np.bincount(tris.ravel(), minlength=n) > 0
        # Compact to the shells that have triangles, numbered by their lowest vertex.
        present = np.unique(vertex_shell[used])
        compact = np.full(count, -1, np.int64)
        compact[present] = np.arange(len(present))
        vertex_shell = np.where(used, compact[vertex_shell], -1)
        tri_shell = vertex_shell[tris[:, 0]]
        caps = CappedVolumes.build(tris, tri_shell, len(present), n)
        tri_constraint = self.face_constraints[self.triangle_face].astype(np.int64)
        held = tri_constraint >= 0
        constraint_shell = _majority(tri_constraint[held], tri_shell[held],
                                     self.num_constraints)
        first = self.local_volumes.unit_triangles[0]
        unit_shell = np.where(first >= 0, tri_shell[np.maximum(first, 0)], -1)
        unit_shell = np.where(unit_shell >= 0, unit_shell, len(present))
        return Shells(caps, _readonly(caps.volumes(self.welded_points)),
                      _readonly(vertex_shell), _readonly(constraint_shell),
                      _readonly(unit_shell.astype(np.int64)))


    @cached_property
    def zone_sides(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Welded vertices in a zone (indices); their unit bind direction from the zone's joint;
        which side of which joint they lie on, ``2 × joint + side`` (side 0 on the parent's,
        1 on the joint's own bone's), a row of the joints' (J, 2, 3) bends seen as (2J, 3)."""
        zone = self.welded_constraint
        has = np.flatnonzero(zone >= 0)
        towards = self.welded_points[has] - self.constraint_centres[zone[has]]
        length = np.linalg.norm(towards, axis=1, keepdims=True)
        towards = np.divide(towards, length, out=np.zeros_like(towards), where=length > 0)
        side = np.einsum("ij,ij->i", towards, self.constraint_axes[zone[has]]) >= 0
        row = 2 * self.constraint_joint_index[zone[has]] + side
        return _readonly(has), _readonly(towards), _readonly(row.astype(np.intp))

    @cached_property
    def zoned_vertices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The welded vertices of a joint zone, their zones, and each zone's (C,) rest area
        (the sum of its vertices' areas): what per-zone means of a frame weigh by."""
        zone = self.welded_constraint
        inside = np.flatnonzero(zone >= 0)
        area = np.bincount(zone[inside], weights=self.vertex_area[inside],
                           minlength=self.num_constraints)
        return _readonly(inside), _readonly(zone[inside]), _readonly(area)

    @cached_property
    def even_thickness(self) -> np.ndarray:
        """(W,) each vertex's zone's rest volume over its area, averaged EVEN_PASSES times with
        the neighbours: moving every vertex by a fixed share of it along its normal gives
        every zone the same share of its own volume (0 outside every zone)."""
        zone = self.welded_constraint
        inside = zone >= 0
        n = self.num_constraints
        area = self.zoned_vertices[2]
        thickness = np.divide(np.abs(self.rest_volumes), area, out=np.zeros(n), where=area > 0)
        per_vertex = np.where(inside, np.r_[thickness, 0.0][zone], 0.0)
        return _readonly(blend_with_neighbours(self.close_average, per_vertex, EVEN_PASSES))

    @cached_property
    def shell_left_alone(self) -> tuple[str | None, ...]:
        """Per shell, why it cannot be held sensibly and is left as skinned, or None
        (method.md §4.7): a rest volume tiny for its area (a flat or near-flat piece, an
        open sheet), skin weights the reader had to rescale by a large factor on most of
        it, or a small separate piece (under SMALL_SHELL of the mesh's volume) with no joint
        zone of its own."""
        shells = self.shells
        n = shells.count
        inside = shells.vertex_shell >= 0
        area = np.bincount(shells.vertex_shell[inside], weights=self.vertex_area[inside],
                           minlength=n)
        sums = self.welded_weight_sum
        off = np.abs(np.log(np.where(sums > 0, sums, 1.0)))
        rescaled = np.bincount(shells.vertex_shell[inside],
                               weights=(self.vertex_area * off)[inside], minlength=n)
        owned = np.bincount(shells.constraint_shell[shells.constraint_shell >= 0],
                            minlength=n) > 0
        total = np.abs(shells.rest_volumes).sum()
        small = np.abs(shells.rest_volumes) < SMALL_SHELL * total
        out: list[str | None] = []
        for c in range(n):
            if not np.abs(shells.rest_volumes[c]) >= FLAT_VOLUME * area[c] ** 1.5:
                out.append("ill-posed: flat (its rest volume is tiny for its area)")
            elif rescaled[c] > RESCALED_WEIGHTS * area[c]:
                out.append("ill-posed: its skin weights were rescaled by a large factor")
            elif not owned[c] and small[c]:
                out.append("ill-posed: a small piece no joint zone of its own spans")
            else:
                out.append(None)
        return tuple(out)

    @cached_property
    def zone_flat(self) -> np.ndarray:
        """(C,) bool: zones whose rest volume is tiny for their area (a thin slab between two
        caps, or a flat piece), whose capped volume a small move changes by a large share;
        the correction gives them none (method.md §4.7)."""
        area = self.zoned_vertices[2]
        return _readonly(~(np.abs(self.rest_volumes) >= FLAT_VOLUME * area ** 1.5))

    @cached_property
    def sliver_vertices(self) -> tuple[np.ndarray, sp.csr_matrix]:
        """The vertices :attr:`sliver_average` couples, and its square block over them (every
        other row of it is the identity, so a blend touches only these)."""
        matrix = self.sliver_average
        coupled = np.flatnonzero(np.diff(matrix.indptr) > 1)
        return _readonly(coupled), matrix[coupled][:, coupled].tocsr()

    @cached_property
    def sliver_average(self) -> sp.csr_matrix:
        """(W, W) sparse: each vertex's mean with the other corners of its slivers, by how thin
        they are (triangles whose longest edge is more than SLIVER_ASPECT of their height:
        weight (edge / height)² − SLIVER_ASPECT², 0 for well-shaped ones), itself weighted 1.
        A sliver's corners then move together: moved apart, a thin triangle turns over."""
        tris, points = self.triangles, self.welded_points
        a, b, c = (points[tris[:, k]] for k in range(3))
        doubled = row_lengths(cross_rows(b - a, c - a))
        longest = np.max([row_lengths(b - a), row_lengths(c - b), row_lengths(a - c)], axis=0)
        height = np.divide(doubled, longest, out=np.zeros_like(doubled), where=longest > 0)
        ratio = np.divide(longest, height, out=np.zeros_like(height), where=height > 0)
        weight = np.maximum(ratio**2 - SLIVER_ASPECT**2, 0.0)
        thin = weight > 0
        rows = np.concatenate([tris[thin][:, [i, j]] for i in range(3) for j in range(3)
                               if i != j]) if thin.any() else np.zeros((0, 2), np.int64)
        values = np.tile(weight[thin], 6)
        n = self.num_welded
        pairs = sp.csr_matrix((values, (rows[:, 0], rows[:, 1])), shape=(n, n))
        total = 1.0 + np.asarray(pairs.sum(axis=1)).ravel()
        return (sp.diags(1.0 / total) @ (pairs + sp.identity(n, format="csr"))).tocsr()

    @cached_property
    def zones_by_vertex(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The distinct zones of each welded vertex's triangles (``num_constraints`` for a
        triangle of none), grouped by vertex: ``(zones, starts, vertices)``, so that
        ``np.minimum.reduceat(values[zones], starts)`` is each listed vertex's minimum in one
        pass; most vertices have one."""
        n = self.num_constraints
        tri_zone = self.face_constraints[self.triangle_face].astype(np.int64)
        tri_zone = np.where(tri_zone >= 0, tri_zone, n)
        key = _sorted_unique(self.triangles.ravel() * (n + 1) + np.repeat(tri_zone, 3))
        vertex, zone = key // (n + 1), key % (n + 1)
        starts = np.flatnonzero(np.r_[True, vertex[1:] != vertex[:-1]]) if len(vertex) \
            else np.zeros(0, np.int64)
        return _readonly(zone), _readonly(starts), _readonly(vertex[starts])

    def zone_minimum(self, per_zone: np.ndarray, none: float, initial: float) -> np.ndarray:
        """(W,) each welded vertex's smallest ``per_zone`` value over the zones of its
        triangles (``none`` for a triangle of no zone), ``initial`` on no triangle."""
        zones, starts, vertices = self.zones_by_vertex
        out = np.full(self.num_welded, initial)
        if len(starts):
            out[vertices] = np.minimum.reduceat(np.r_[per_zone, none][zones], starts)
        return out

    @cached_property
    def zone_interior(self) -> np.ndarray:
        """(W,) 0 on the vertices where zones meet (their caps' rings), ½ one edge inside,
        1 further in: a zone's own steering leaves its caps where they are, so its volume
        changes only through its own skin, whatever the caps are."""
        zone = self.welded_constraint
        tri_zone = self.face_constraints[self.triangle_face]
        low = np.full(self.num_welded, np.iinfo(np.int64).max)
        high = np.full(self.num_welded, np.iinfo(np.int64).min)
        for corner in range(3):
            np.minimum.at(low, self.triangles[:, corner], tri_zone)
            np.maximum.at(high, self.triangles[:, corner], tri_zone)
        border = (low != high) | (zone < 0)
        near = (self.neighbour_average @ border.astype(np.float64)) > 0
        return _readonly(np.where(border, 0.0, np.where(near, 0.5, 1.0)))

    @cached_property
    def crowding_reference(self) -> tuple[np.ndarray, float]:
        """The rest points as (3, W), centred, and the crowding grid's cube width
        (:mod:`volskin_cli.proximity`): ``CELL_EDGES`` times the median rest edge length."""
        rest = self.welded_points - self.welded_points.mean(axis=0) if self.num_welded \
            else self.welded_points
        _, length = self.has_edge
        cell = CELL_EDGES * float(np.median(length)) if len(length) else 0.0
        return _readonly(np.ascontiguousarray(rest.T)), cell

    @cached_property
    def crowding_references(self) -> tuple[np.ndarray, np.ndarray]:
        """Every member's :attr:`crowding_reference` joined: the (3, W) rest points, each
        member centred on its own mean, and the (M,) cube widths."""
        references = [member.crowding_reference for member in self.members]
        return (_readonly(np.ascontiguousarray(np.concatenate([r for r, _ in references],
                                                              axis=1))),
                _readonly(np.array([cell for _, cell in references], np.float64)))

    @cached_property
    def area_weight(self) -> np.ndarray:
        """(W,) ``γ / m`` with the lumped rest area ``m`` (0 where a vertex has no area)."""
        inverse = np.divide(1.0, self.vertex_area, out=np.zeros(self.num_welded),
                            where=self.vertex_area > 0)
        return _readonly(self.welded_gamma * inverse)

    @cached_property
    def has_edge(self) -> tuple[np.ndarray, np.ndarray]:
        """Welded vertices with an incident edge, and their mean edge lengths."""
        has = self.edge_length > 0
        return _readonly(has), _readonly(self.edge_length[has])

    @cached_property
    def total_rest_volume(self) -> float:
        """The whole mesh's rest volume, holes capped."""
        return float(self.global_volumes.volumes(self.welded_points)[0])

    @cached_property
    def neighbour_average(self) -> sp.csr_matrix:
        """(W, W) sparse: the mean over each welded vertex's edge neighbours (for smoothing)."""
        welded = self.num_welded
        edges = self.triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        adjacency = sp.csr_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])),
                                  shape=(welded, welded))
        adjacency = ((adjacency + adjacency.T) > 0).astype(np.float64)
        degree = np.asarray(adjacency.sum(axis=1)).ravel()
        return (sp.diags(np.divide(1.0, degree, out=np.zeros(welded), where=degree > 0))
                @ adjacency).tocsr()

    @cached_property
    def close_average(self) -> sp.csr_matrix:
        """(W, W) sparse: the mean over each welded vertex's edge neighbours, each weighted by
        the inverse of its rest edge length, so vertices close together move together."""
        welded = self.num_welded
        edges = self.triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        first, second = edges[:, 0], edges[:, 1]
        key = _sorted_unique(np.minimum(first, second) * np.int64(max(welded, 1))
                             + np.maximum(first, second))
        edges = np.stack([key // max(welded, 1), key % max(welded, 1)], axis=1)
        length = row_lengths(self.welded_points[edges[:, 0]] - self.welded_points[edges[:, 1]])
        weight = np.divide(1.0, length, out=np.zeros_like(length), where=length > 0)
        adjacency = sp.csr_matrix((np.r_[weight, weight], (np.r_[edges[:, 0], edges[:, 1]],
                                                            np.r_[edges[:, 1], edges[:, 0]])),
                                  shape=(welded, welded))
        total = np.asarray(adjacency.sum(axis=1)).ravel()
        return (sp.diags(np.divide(1.0, total, out=np.zeros(welded), where=total > 0))
                @ adjacency).tocsr()

    @property
    def members(self) -> tuple[Precomputed, ...]:
        """The meshes this precompute holds, in order: itself (a :class:`Batch`: several)."""
        return (self,)

    @cached_property
    def blocks(self) -> Blocks:
        """Where each member lies in this precompute's arrays."""
        return Blocks.of(self.members)

    @property
    def joints_used(self) -> int:
        """Rows of the mesh's joint bends its zones read (its highest zone joint + 1)."""
        index = self.constraint_joint_index
        return int(index.max()) + 1 if len(index) else 0

    @property
    def num_regions(self) -> int:
        return len(self.region_joints)

    @property
    def num_constraints(self) -> int:
        return len(self.constraint_joints)

    @property
    def num_welded(self) -> int:
        return len(self.welded_gamma)

    def to_bytes(self) -> bytes:
        """An ``.npz`` image (no pickles) with a format version; see :meth:`from_bytes`."""
        meta = {"format_version": FORMAT_VERSION, "num_points": self.num_points,
                "region_joints": list(self.region_joints),
                "constraint_joints": list(self.constraint_joints), "scale": self.scale,
                "fingerprint": self.fingerprint}
        buffer = io.BytesIO()
        np.savez_compressed(buffer, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8),
                            **{name: getattr(self, name) for name in _STORED})
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes, *, max_bytes: int = MAX_STORED_BYTES) -> Precomputed:
        """Load :meth:`to_bytes` output. A different format version, arrays decoding to more
        than ``max_bytes``, or stored data that :func:`stored_problem` refuses raise
        ``ValueError``: a rig file is checked, not trusted."""
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            decoded = sum(info.file_size for info in npz.zip.infolist())
            if decoded > max_bytes:
                raise ValueError(f"stored arrays decode to {decoded:,} bytes "
                                 f"(at most {max_bytes:,})")
            meta = json.loads(npz["meta"].tobytes().decode())
            if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
                version = meta.get("format_version") if isinstance(meta, dict) else None
                raise ValueError(f"precompute format version {version!r}, "
                                 f"expected {FORMAT_VERSION}")
            arrays = {name: npz[name] for name in _STORED}
        problem = stored_problem(meta, arrays)
        if problem:
            raise ValueError(problem)
        pre = cls(num_points=int(meta["num_points"]),
                  region_joints=tuple(meta["region_joints"]),
                  constraint_joints=tuple(meta["constraint_joints"]),
                  scale=float(meta["scale"]), fingerprint=meta["fingerprint"], **arrays)
        if not np.isfinite(pre.rest_volumes).all():
            raise ValueError("stored geometry gives non-finite rest volumes")
        return pre


@dataclass(frozen=True)
class Blocks:
    """Where each member mesh of a precompute lies in its arrays: (P + 1,) int64 offsets per
    kind of element, member p owning ``[offsets[p], offsets[p + 1])``. ``joints`` are the
    rows of the members' joint bends, each member's first ``joints[p + 1] − joints[p]``."""

    points: np.ndarray
    welded: np.ndarray
    faces: np.ndarray
    constraints: np.ndarray
    shells: np.ndarray
    joints: np.ndarray

    @classmethod
    def of(cls, members: Sequence[Precomputed]) -> Blocks:
        def offsets(sizes):
            return _readonly(np.concatenate(([0], np.cumsum(sizes, dtype=np.int64))))

        return cls(offsets([m.num_points for m in members]),
                   offsets([m.num_welded for m in members]),
                   offsets([len(m.face_constraints) for m in members]),
                   offsets([m.num_constraints for m in members]),
                   offsets([m.shells.count for m in members]),
                   offsets([m.joints_used for m in members]))

    @property
    def count(self) -> int:
        return len(self.points) - 1

    def member_of(self, kind: str) -> np.ndarray:
        """(elements,) the member each element of ``kind`` (a field name) belongs to."""
        offsets = getattr(self, kind)
        return np.repeat(np.arange(self.count), np.diff(offsets))

    @cached_property
    def point_member(self) -> np.ndarray:
        """(V,) the member of each input point."""
        return _readonly(self.member_of("points"))


@dataclass(frozen=True, eq=False)
class Batch(Precomputed):
    """Several meshes' precomputes as one, block by block, so one frame's correction is one
    pass over all of them instead of one per mesh (a character of many small parts cost its
    set-up per part and frame). Each member's block holds its own tables, offset; what a
    member's own precompute measures on the whole mesh (rest volumes, which shells are left
    alone, the crowding grid, the scale) is taken from it, so every member is corrected as
    it would be on its own, bit for bit (``tests/test_batch.py``)."""

    members: tuple[Precomputed, ...] = ()

    @classmethod
    def of(cls, members: Sequence[Precomputed]) -> Batch:
        """The members joined, in order; all closed or all with holes (the two kinds take
        different passes, method.md §6.10)."""
        members = tuple(members)
        if len({m.shells.closed for m in members}) > 1:
            raise ValueError("a batch holds meshes whose shells are all closed or all have "
                             "holes, not both")
        blocks = Blocks.of(members)
        welded, faces, zones, joints = blocks.welded, blocks.faces, blocks.constraints, \
            blocks.joints
        regions = np.concatenate(([0], np.cumsum([m.num_regions for m in members])))

        def joined(name, offsets=None):
            parts = [getattr(m, name) for m in members]
            if offsets is not None:
                parts = [np.where(part >= 0, part + offsets[k], part).astype(part.dtype)
                         for k, part in enumerate(parts)]
            return np.concatenate(parts)

        return cls(
            num_points=sum(m.num_points for m in members),
            weld_map=joined("weld_map", welded), welded_points=joined("welded_points"),
            triangles=joined("triangles", welded), triangle_face=joined("triangle_face", faces),
            face_regions=joined("face_regions", regions),
            region_joints=tuple(j for m in members for j in m.region_joints),
            region_pinned=joined("region_pinned"),
            face_constraints=joined("face_constraints", zones),
            constraint_joints=tuple(j for m in members for j in m.constraint_joints),
            constraint_pinned=joined("constraint_pinned"),
            constraint_fallback=joined("constraint_fallback"),
            constraint_joint_index=joined("constraint_joint_index", joints),
            constraint_centres=joined("constraint_centres"),
            constraint_axes=joined("constraint_axes"),
            welded_constraint=joined("welded_constraint", zones),
            scale=max((m.scale for m in members), default=0.0),
            welded_gamma=joined("welded_gamma"), vertex_area=joined("vertex_area"),
            edge_length=joined("edge_length"), welded_weight_sum=joined("welded_weight_sum"),
            fingerprint=hashlib.sha256("".join(m.fingerprint for m in members).encode())
            .hexdigest(), members=members)

    def __post_init__(self) -> None:
        super().__post_init__()
        # Capped volumes are taken about the points' mean: a member's own.
        object.__setattr__(self, "rest_volumes", _readonly(np.concatenate(
            [m.rest_volumes for m in self.members])))

    @cached_property
    def shells(self) -> Shells:
        """The members' shells, numbered member after member (connected pieces never span
        two members), with each member's own rest volumes."""
        shells = super().shells
        return dataclasses.replace(shells, rest_volumes=_readonly(np.concatenate(
            [m.shells.rest_volumes for m in self.members])))

    @cached_property
    def shell_left_alone(self) -> tuple[str | None, ...]:
        return tuple(r for m in self.members for r in m.shell_left_alone)

    @cached_property
    def unwelded_points(self) -> tuple[np.ndarray, np.ndarray]:
        """The input points of members whose welding is the identity, as indices, and the
        welded vertex each one is."""
        rows = np.flatnonzero(np.array([m.weld_is_identity for m in self.members],
                                       dtype=bool)[self.blocks.point_member])
        return _readonly(rows), _readonly(self.weld_map[rows])


def stored_problem(meta: dict, arrays: dict[str, np.ndarray]) -> str | None:
    """Why saved precompute data is not what :func:`prepare_mesh` can produce, or None:
    kinds, shapes, index ranges, finiteness, γ in [0, 1] (the shapes :class:`Precomputed`
    documents). A tampered or corrupt rig then fails here, never inside the solver."""
    if not (isinstance(meta.get("num_points"), int) and meta["num_points"] >= 0):
        return "num_points is not a non-negative integer"
    joints = meta.get("region_joints")
    if not (isinstance(joints, list) and all(isinstance(j, str) for j in joints)):
        return "region_joints is not a list of joint names"
    zones = meta.get("constraint_joints")
    if not (isinstance(zones, list) and all(isinstance(j, str) for j in zones)):
        return "constraint_joints is not a list of joint names"
    if not isinstance(meta.get("fingerprint"), str):
        return "fingerprint is not a string"
    scale = meta.get("scale")
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) \
            or not (np.isfinite(scale) and scale >= 0):
        return "scale is not a finite non-negative number"
    kinds = {"weld_map": "iu", "triangles": "iu", "triangle_face": "iu", "face_regions": "iu",
             "region_pinned": "b", "face_constraints": "iu", "constraint_pinned": "b",
             "constraint_fallback": "b", "constraint_joint_index": "iu",
             "constraint_centres": "f", "constraint_axes": "f", "welded_constraint": "iu",
             "welded_points": "f", "welded_gamma": "f", "vertex_area": "f", "edge_length": "f",
             "welded_weight_sum": "f"}
    for name, kind in kinds.items():
        if arrays[name].dtype.kind not in kind:
            return f"{name} has dtype {arrays[name].dtype}"
    welded, regions, constraints = len(arrays["welded_gamma"]), len(joints), len(zones)
    faces = len(arrays["face_regions"])
    shapes = {"weld_map": (meta["num_points"],), "welded_points": (welded, 3),
              "triangles": (-1, 3), "triangle_face": (len(arrays["triangles"]),),
              "face_regions": (-1,), "region_pinned": (regions,),
              "face_constraints": (faces,), "constraint_pinned": (constraints,),
              "constraint_fallback": (constraints,), "constraint_joint_index": (constraints,),
              "constraint_centres": (constraints, 3), "constraint_axes": (constraints, 3),
              "welded_constraint": (welded,),
              "welded_gamma": (welded,), "vertex_area": (welded,), "edge_length": (welded,),
              "welded_weight_sum": (welded,)}
    for name, shape in shapes.items():
        got = arrays[name].shape
        if len(got) != len(shape) or any(s not in (-1, n) for s, n in zip(shape, got)):
            return f"{name} has shape {got}, expected {shape}"
    ranges = {"weld_map": (0, welded), "triangles": (0, welded),
              "triangle_face": (0, faces), "face_regions": (-1, regions),
              "face_constraints": (-1, constraints), "welded_constraint": (-1, constraints),
              "constraint_joint_index": (0, 2**31)}
    for name, (low, high) in ranges.items():
        values = arrays[name]
        if values.size and (values.min() < low or values.max() >= high):
            return f"{name} holds values outside {low}..{high - 1}"
    for name in ("welded_points", "welded_gamma", "vertex_area", "edge_length",
                 "welded_weight_sum", "constraint_centres", "constraint_axes"):
        if not np.isfinite(arrays[name]).all():
            return f"{name} holds non-finite values"
    gamma = arrays["welded_gamma"]
    if gamma.size and (gamma.min() < 0 or gamma.max() > 1):
        return "welded_gamma holds values outside [0, 1]"
    for name in ("vertex_area", "edge_length", "welded_weight_sum"):
        if arrays[name].size and arrays[name].min() < 0:
            return f"{name} holds negative values"
    return None


def compute_fingerprint(bind_points, face_vertex_counts, face_vertex_indices, joint_indices,
                        joint_weights, *, joint_names: Sequence[str], joint_bind_xforms,
                        joint_parents, options: RegionOptions = RegionOptions(),
                        weight_sums=None) -> str:
    """SHA-256 of everything :func:`prepare_mesh` depends on (dtype-normalised), plus the format.

    Equal inputs give equal fingerprints, so a saved precompute can be checked against a rig
    without recomputing it.
    """
    digest = hashlib.sha256(f"volskin-regions/{FORMAT_VERSION}".encode())
    for array, dtype in ((bind_points, np.float64), (face_vertex_counts, np.int64),
                         (face_vertex_indices, np.int64), (joint_indices, np.int64),
                         (joint_weights, np.float64), (joint_bind_xforms, np.float64),
                         (joint_parents, np.int64)):
        a = np.ascontiguousarray(array, dtype=dtype)
        digest.update(repr(a.shape).encode())
        digest.update(a.tobytes())
    if weight_sums is not None:
        sums = np.ascontiguousarray(weight_sums, dtype=np.float64)
        digest.update(b"weight_sums" + repr(sums.shape).encode() + sums.tobytes())
    digest.update(json.dumps([list(joint_names), options.describe()]).encode())
    return digest.hexdigest()


def _sorted_unique(values: np.ndarray) -> np.ndarray:
    """``np.unique`` of a 1-D integer array by one sort (faster than its hash path here)."""
    values = np.sort(values)
    if len(values) < 2:
        return values
    keep = np.empty(len(values), bool)
    keep[0] = True
    np.not_equal(values[1:], values[:-1], out=keep[1:])
    return values[keep]


def _close_pairs(points: np.ndarray, tolerance: float) -> np.ndarray:
    """(P, 2) int64: every pair of points at most ``tolerance`` apart.

    Close points are close along any direction, so the candidates are the pairs whose
    projections on one fixed, generic direction are within ``tolerance``: one sort, and each
    candidate's distance is checked exactly. Where that sweep would test too many candidates
    (points stacked along the direction), a k-d tree finds the same pairs.
    """
    n = len(points)
    if n < 2:
        return np.zeros((0, 2), np.int64)
    direction = np.array([1.0, 0.7548776662466927, 0.5698402909980532])
    projection = points @ (direction / np.sqrt(direction @ direction))
    order = np.argsort(projection, kind="stable")
    sorted_projection = projection[order]
    slack = tolerance * (1 + 1e-6) + 1e-12 * float(np.abs(sorted_projection).max())
    reach = np.searchsorted(sorted_projection, sorted_projection + slack, side="right")
    following = reach - np.arange(n) - 1
    if following.sum() > 8 * n + 1024:
        from scipy.spatial import cKDTree  # only for degenerate layouts: its import is slow

        # An unbalanced tree builds faster; the pairs (and so the components) are the same.
        return cKDTree(points, balanced_tree=False).query_pairs(tolerance,
                                                                output_type="ndarray")
    first = np.repeat(np.arange(n), following)
    second = first + 1 + (np.arange(len(first)) - np.repeat(np.cumsum(following) - following,
                                                             following))
    a, b = order[first], order[second]
    gap = points[a] - points[b]
    close = np.einsum("ij,ij->i", gap, gap) <= tolerance * tolerance
    a, b = a[close], b[close]
    return np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1).astype(np.int64)


def _weld(points: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Welded index of each point (transitive closure of close pairs) and the welded means."""
    n = len(points)
    pairs = _close_pairs(points, tolerance)
    graph = sp.csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    members = np.bincount(labels, minlength=count).astype(np.float64)
    welded = np.stack([np.bincount(labels, weights=points[:, k], minlength=count)
                       for k in range(3)], axis=1) / members[:, None]
    return labels.astype(np.int64), welded


def _triangulate(counts: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan triangles ``(first, i, i + 1)`` of every polygon, and each triangle's polygon."""
    face = np.repeat(np.arange(len(counts)), np.maximum(counts - 2, 0))
    return fan_triangles(counts, indices), face


def _majority(group: np.ndarray, label: np.ndarray, num_groups: int,
              score: np.ndarray | None = None) -> np.ndarray:
    """Most frequent non-negative label per group, -1 if none.

    Ties go to the label with the larger summed ``score``, then to the lowest label.
    """
    keep = label >= 0
    group, label = group[keep].astype(np.int64), label[keep].astype(np.int64)
    out = np.full(num_groups, -1, np.int64)
    if len(label) == 0:
        return out
    base = int(label.max()) + 1
    if score is None:  # counts only: one plain sort, no inverse (several times faster)
        keys = np.sort(group * base + label)
        starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        pairs, count = keys[starts], np.diff(np.r_[starts, len(keys)])
        total = np.zeros(len(pairs))
    else:
        pairs, inverse, count = np.unique(group * base + label, return_inverse=True,
                                          return_counts=True)
        total = np.bincount(inverse, weights=np.asarray(score, np.float64)[keep],
                            minlength=len(pairs))
    g, lab = pairs // base, pairs % base
    order = np.lexsort((lab, -total, -count, g))
    g, lab = g[order], lab[order]
    first = np.r_[True, g[1:] != g[:-1]]
    out[g[first]] = lab[first]
    return out


def _dominant_joints(joint_indices, joint_weights, weld_map, num_welded, num_joints):
    """Dominant joint (-1 if unweighted), its normalised weight and ``Σ w²`` per welded vertex."""
    idx = np.asarray(joint_indices, dtype=np.int64)
    w = np.asarray(joint_weights, dtype=np.float64)
    total = w.sum(axis=1, keepdims=True)
    w = np.divide(w, total, out=np.zeros_like(w), where=total > 0)
    used = w > 0
    if np.any(used & ((idx < 0) | (idx >= num_joints))):
        raise ValueError("joint_indices: a weighted influence refers to a missing joint")
    members = np.bincount(weld_map, minlength=num_welded).astype(np.float64)
    rows = np.repeat(weld_map, idx.shape[1])[used.ravel()]
    matrix = sp.csr_matrix((w.ravel()[used.ravel()] / members[rows], (rows, idx.ravel()[
        used.ravel()])), shape=(num_welded, num_joints))
    matrix.sum_duplicates()
    matrix.sort_indices()
    # Row maxima and their lowest column, vectorised over the CSR rows (weights are > 0).
    best = np.zeros(num_welded)
    dominant = np.full(num_welded, -1, np.int64)
    filled = np.flatnonzero(np.diff(matrix.indptr) > 0)
    if len(filled):
        starts = matrix.indptr[filled]
        best[filled] = np.maximum.reduceat(matrix.data, starts)
        row = np.repeat(np.arange(num_welded), np.diff(matrix.indptr))
        column = np.where(matrix.data == best[row], matrix.indices, num_joints)
        dominant[filled] = np.minimum.reduceat(column, starts)
    squares = np.bincount(np.repeat(np.arange(num_welded), np.diff(matrix.indptr)),
                          weights=matrix.data**2, minlength=num_welded)
    return np.where(best > 0, dominant, -1).astype(np.int64), best, squares


def _joint_table(names: Sequence[str], options: RegionOptions):
    """Per-joint arrays from the overrides: merge target, exclude, pin, µ mix (J, 3)."""
    position = {name: j for j, name in enumerate(names)}
    n = len(names)
    target = np.arange(n)
    exclude = np.zeros(n, bool)
    pin = np.zeros(n, bool)
    mix = np.tile(options.mix.normalised(), (n + 1, 1))  # row n: unweighted vertices
    for name, override in options.overrides.items():
        if name not in position:
            raise ValueError(f"override for unknown joint {name!r}")
        j = position[name]
        if override.merge_into is not None:
            if override.merge_into not in position:
                raise ValueError(f"{name!r} merges into unknown joint {override.merge_into!r}")
            target[j] = position[override.merge_into]
        exclude[j], pin[j] = override.exclude, override.pin
        if override.mix is not None:
            mix[j] = override.mix.normalised()
    root = target.copy()
    for _ in range(n):
        root = target[root]
    if np.any(target[root] != root):
        raise ValueError("merge_into overrides form a cycle")
    return root, exclude, pin, mix


def _region_adjacency(triangles, triangle_label, num_labels, num_welded) -> dict:
    """label -> {neighbour label: how many mesh edges the two share}, for the labels that
    share any (sparse: a skin of many joints holds no joints × joints table)."""
    label = np.repeat(np.asarray(triangle_label, np.int64), 3)
    keep = label >= 0
    start = triangles.ravel()[keep].astype(np.int64)
    end = triangles[:, [1, 2, 0]].ravel()[keep].astype(np.int64)
    label = label[keep]
    key = np.minimum(start, end) * num_welded + np.maximum(start, end)
    labels = max(int(num_labels), 1)
    if float(num_welded) ** 2 * labels < 2.0**62:  # one sort of (edge, label) keys
        combined = np.sort(key * labels + label)
        key, label = combined // labels, combined % labels
    else:
        order = np.lexsort((label, key))
        key, label = key[order], label[order]
    same_edge = key[1:] == key[:-1]
    a, b = label[:-1][same_edge], label[1:][same_edge]
    different = a != b
    pairs = np.concatenate([np.stack([a[different], b[different]], axis=1),
                            np.stack([b[different], a[different]], axis=1)])
    adjacency: dict[int, dict[int, int]] = {}
    if len(pairs):
        unique, counts = np.unique(pairs, axis=0, return_counts=True)
        for (first, second), count in zip(unique.tolist(), counts.tolist()):
            adjacency.setdefault(first, {})[second] = count
    return adjacency


def _merge_small(face_joint, adjacency: dict, min_faces: int, num_labels: int) -> np.ndarray:
    """Joint → surviving joint after merging small regions (module docstring, Merging).

    ``adjacency`` (:func:`_region_adjacency`) is updated in place as regions merge.
    """
    n = num_labels
    size = np.bincount(face_joint[face_joint >= 0], minlength=n)
    alive = size > 0
    survivor = np.arange(n)
    shared = np.zeros(n, np.int64)  # edges each label shares with any other
    for label, row in adjacency.items():
        shared[label] = sum(row.values())
    while True:
        candidates = np.flatnonzero(alive & (size < min_faces) & (shared > 0))
        if len(candidates) == 0:
            return survivor
        small = int(candidates[np.argmin(size[candidates])])  # lowest index among ties
        row = adjacency.pop(small)
        most = max(row.values())
        into = min(k for k, count in row.items() if count == most)  # lowest index of ties
        size[into] += size[small]
        target = adjacency[into]
        target.pop(small)
        for other, count in row.items():
            if other == into:
                continue
            target[other] = target.get(other, 0) + count
            neighbour = adjacency[other]
            neighbour.pop(small)
            neighbour[into] = neighbour.get(into, 0) + count
        shared[into] = sum(target.values())
        shared[small] = 0
        alive[small] = False
        survivor[survivor == small] = into


def _bulge(points, members, closure, joint, positions, parents, scale) -> np.ndarray:
    """``(4t(1−t))²`` at ``members`` along the region's bone (module docstring), 0 outside it.

    A leaf's extent comes from ``closure``, every vertex of the region's faces, which converges
    with resolution (the region's own vertices stop one ring short of its border).
    """
    p = points[members]
    children = np.flatnonzero(parents == joint)
    start = positions[joint]
    if len(children):
        end = positions[children].mean(axis=0)
        axis = end - start
        if np.linalg.norm(axis) > 1e-9 * scale:
            t = (p - start) @ axis / (axis @ axis)
            return np.where((t > 0) & (t < 1), (4 * t * (1 - t)) ** 2, 0.0)
    parent = parents[joint]
    axis = start - positions[parent] if parent >= 0 else np.zeros(3)
    extent = points[closure]
    if len(extent) == 0:  # every face of the region is degenerate: no extent, no bulge
        return np.zeros(len(p))
    if np.linalg.norm(axis) <= 1e-9 * scale:
        centred = extent - extent.mean(axis=0)
        axis = np.linalg.svd(centred, full_matrices=False)[2][0] if len(extent) > 1 else axis
    lo, hi = (extent @ axis).min(), (extent @ axis).max()
    if hi - lo <= 0:
        return np.zeros(len(p))
    t = (p @ axis - lo) / (hi - lo)
    return np.where((t > 0) & (t < 1), (4 * t * (1 - t)) ** 2, 0.0)


@dataclass(frozen=True)
class _Segmentation:
    """Faces and vertices labelled by a compact id; ``joints`` holds each id's joint."""

    faces: np.ndarray   # (F,) int32, -1 for none
    vertex: np.ndarray  # (W,) int64, -1 for none
    joints: np.ndarray  # (R,) int64


def _segments(face_joint, vertex_joint, tris, tri_face, num_joints, num_welded, excluded,
              min_faces) -> _Segmentation:
    """Merge small groups of a per-face joint labelling (module docstring) and compact it.

    A vertex keeps its own label's group when that survives, else takes the majority of its
    triangles'; excluded and unused vertices get none.
    """
    adjacency = _region_adjacency(tris, face_joint[tri_face], num_joints, num_welded)
    survivor = _merge_small(face_joint, adjacency, min_faces, num_joints)
    face_joint = np.where(face_joint >= 0, survivor[np.maximum(face_joint, 0)], -1)
    joints = np.unique(face_joint[face_joint >= 0])
    compact = np.full(num_joints + 1, -1, np.int64)  # slot num_joints: no joint
    compact[joints] = np.arange(len(joints))
    faces = compact[face_joint].astype(np.int32)
    tri_group = faces[tri_face].astype(np.int64)
    vertex = compact[np.where(vertex_joint >= 0, survivor[np.maximum(vertex_joint, 0)], -1)]
    incident = _majority(tris.ravel(), np.repeat(tri_group, 3), num_welded)
    vertex = np.where(vertex >= 0, vertex, incident)
    vertex[excluded] = -1
    vertex[np.bincount(tris.ravel(), minlength=num_welded) == 0] = -1
    return _Segmentation(faces, vertex, joints)


def _joint_zones(points, dominant, parents, positions) -> tuple[np.ndarray, np.ndarray]:
    """Zone joint of every welded vertex and its place ``s`` in the zone (0 at the joint).

    A vertex of bone ``d`` (its dominant joint) lies at ``t`` along the bone from ``d`` to the
    child it projects farthest towards (``t = (p − p_d) · b / |b|²``). It belongs to the zone
    of ``d`` while ``t < ½`` (``s = 2|t|``) and to the child's beyond (``s = 2|1 − t|``), so every
    zone is centred on a joint and bounded half-way along the bones beside it, where the skin
    moves rigidly; fields that vanish at ``s = 1`` are continuous across zones. Projections,
    not distances, so a limb's thickness does not count. A leaf bone (a hand, a head) has no
    child: its ``s`` is twice the distance past the joint along the parent bone over that
    bone's length, so its fields fade out half a parent bone beyond the joint.
    """
    n_joints = len(parents)
    home = np.where(dominant >= 0, dominant, n_joints)
    start = np.r_[positions, np.zeros((1, 3))][home]
    offset = points - start
    along = np.full(len(points), -np.inf)
    towards = np.full(len(points), -1, np.int64)
    # Per joint, its vertices against its own children only (a table of every joint's
    # children would be joints × most children wide), a block of vertices at a time.
    order = np.argsort(home, kind="stable")
    bounds = np.searchsorted(home[order], np.arange(n_joints + 1))
    kids = np.argsort(np.where(parents >= 0, parents, n_joints), kind="stable")
    kid_bounds = np.searchsorted(np.where(parents >= 0, parents, n_joints)[kids],
                                 np.arange(n_joints + 1))
    for j in np.flatnonzero(np.diff(kid_bounds) > 0):
        members = order[bounds[j]:bounds[j + 1]]
        own = kids[kid_bounds[j]:kid_bounds[j + 1]]
        bone = positions[own] - positions[j]
        length2 = np.einsum("ij,ij->i", bone, bone)
        step = max(1, _PAIRS_AT_ONCE // len(own))
        for first in range(0, len(members), step):
            block = members[first:first + step]
            t = np.divide(np.einsum("vk,ck->vc", offset[block], bone), length2,
                          out=np.full((len(block), len(own)), -np.inf), where=length2 > 0)
            best = np.argmax(t, axis=1)
            along[block] = t[np.arange(len(block)), best]
            towards[block] = np.where(np.isfinite(along[block]), own[best], -1)
    has_child = np.isfinite(along)
    beyond = has_child & (along >= 0.5)
    zone = np.where(beyond, towards, dominant)
    s = np.where(beyond, 2.0 * np.abs(1.0 - along), 2.0 * np.abs(np.where(has_child, along, 0)))
    parent = np.r_[parents, -1][home]
    leaf = ~has_child & (parent >= 0) & (dominant >= 0)
    up = start[leaf] - positions[parent[leaf]]
    up_length = np.linalg.norm(up, axis=1)
    s[leaf] = np.divide(2.0 * np.abs(np.einsum("ij,ij->i", offset[leaf], up)), up_length**2,
                        out=np.zeros(len(up)), where=up_length > 0)
    return np.where(dominant >= 0, zone, -1), np.clip(s, 0.0, 1.0)


def _region_bulges(points, group, n_groups, closure_group, closure_vertex, group_joint,
                   positions, parents, scale) -> np.ndarray:
    """The ``bulge`` field of every dominant-bone region along its bone (``_bulge``)."""
    bulge = np.zeros(len(points))
    # Each region's vertices and closure in one stable sort (ascending, like flatnonzero).
    by_group = np.argsort(group, kind="stable")
    member_start = np.searchsorted(group[by_group], np.arange(n_groups + 1))
    closure_start = np.searchsorted(closure_group, np.arange(n_groups + 1))  # sorted keys
    for r, joint in enumerate(group_joint):
        members = by_group[member_start[r]:member_start[r + 1]]
        bulge[members] = _bulge(points, members,
                                closure_vertex[closure_start[r]:closure_start[r + 1]], joint,
                                positions, parents, scale)
    return bulge


def _lumped_area_and_edge_length(points, triangles, counts, indices, weld_map):
    """Rest lumped vertex area (a third of incident triangle areas) and mean incident edge."""
    n = len(points)
    a, b, c = (points[triangles[:, k]] for k in range(3))
    area = 0.5 * row_lengths(cross_rows(b - a, c - a))
    lumped = np.bincount(triangles.ravel(), weights=np.repeat(area / 3, 3), minlength=n)
    offsets = np.cumsum(counts) - counts
    face = np.repeat(np.arange(len(counts)), counts)
    corner = np.arange(len(indices))
    following = np.where(corner + 1 == offsets[face] + counts[face], offsets[face], corner + 1)
    start, end = weld_map[indices], weld_map[indices[following]]
    real = start != end
    start, end = start[real], end[real]
    key = _sorted_unique(np.minimum(start, end) * np.int64(max(n, 1)) + np.maximum(start, end))
    edges = np.stack([key // max(n, 1), key % max(n, 1)], axis=1)
    length = row_lengths(points[edges[:, 0]] - points[edges[:, 1]])
    total = np.bincount(edges.ravel(), weights=np.repeat(length, 2), minlength=n)
    count = np.bincount(edges.ravel(), minlength=n)
    return lumped, np.divide(total, count, out=np.zeros(n), where=count > 0)


def degenerate_reason(bind_points: np.ndarray, face_vertex_counts: np.ndarray,
                      face_vertex_indices: np.ndarray) -> str | None:
    """Why a mesh's bind shape encloses nothing a correction could keep, or None.

    Such a mesh (all points at one place, e.g. a zero scale or a singular geomBindTransform;
    or only zero-area, repeated-index or two-corner faces) is baked as skinned; the caller
    reports the reason. Degenerate single regions are left to the solver, which leaves a
    region without rest volume uncorrected and says so per frame.
    """
    points = np.asarray(bind_points, dtype=np.float64)
    if len(points) == 0:
        return "the mesh has no points"
    if not np.isfinite(points).all():
        return "bind-pose points are not finite"
    scale = float(np.linalg.norm(np.ptp(points, axis=0)))
    if not np.isfinite(scale):
        return "the bind-pose shape is too large to measure"
    if scale == 0:
        return "all bind-pose points coincide (zero scale or singular geomBindTransform)"
    counts = np.asarray(face_vertex_counts, np.int64)
    indices = np.asarray(face_vertex_indices, np.int64)
    # A mesh worth correcting shows a face with area among its first few: look there before
    # triangulating the whole mesh, which only a degenerate one needs.
    first = min(len(counts), _FIRST_FACES)
    for faces in dict.fromkeys((first, len(counts))):
        corners = fan_triangles(counts[:faces], indices[:int(counts[:faces].sum())])
        a, b, c = (points[corners[:, k]] for k in range(3))
        if (row_lengths(cross_rows(b - a, c - a)) > (1e-9 * scale) ** 2).any():
            return None
    return "no face has area (zero-area, repeated-index or two-corner faces)"


def prepare_mesh(bind_points: np.ndarray, face_vertex_counts: np.ndarray,
                 face_vertex_indices: np.ndarray, joint_indices: np.ndarray,
                 joint_weights: np.ndarray, *, joint_names: Sequence[str],
                 joint_bind_xforms: np.ndarray, joint_parents: np.ndarray,
                 options: RegionOptions = RegionOptions(),
                 weight_sums: np.ndarray | None = None) -> Precomputed:
    """Weld, triangulate, segment, cap and build γ for one mesh (rules: module docstring).

    Parameters
    ----------
    bind_points : (V, 3) float64, the rest shape in skeleton space (the volume reference)
    face_vertex_counts, face_vertex_indices : polygons in USD layout, any n-gons
    joint_indices, joint_weights : (V, K) influences, weights need not be normalised
    joint_names : J names, the order ``joint_indices`` refers to
    joint_bind_xforms : (J, 4, 4) float64, row-vector convention; translations are joint positions
    joint_parents : (J,) int, -1 for roots
    weight_sums : (V,) what each point's weights summed to before a reader renormalised them
        (None: the sums of ``joint_weights``)
    """
    points = np.asarray(bind_points, dtype=np.float64)
    counts = np.asarray(face_vertex_counts, dtype=np.int64)
    indices = np.asarray(face_vertex_indices, dtype=np.int64)
    names = tuple(joint_names)
    positions = np.asarray(joint_bind_xforms, dtype=np.float64).reshape(-1, 4, 4)[:, 3, :3]
    parents = np.asarray(joint_parents, dtype=np.int64)
    n_points = len(points)
    if points.shape != (n_points, 3):
        raise ValueError(f"bind_points: expected (V, 3), got {points.shape}")
    if counts.sum() != len(indices) or np.any(counts < 0):
        raise ValueError("face_vertex_counts do not add up to len(face_vertex_indices)")
    if len(indices) and (indices.min() < 0 or indices.max() >= n_points):
        raise ValueError("face_vertex_indices refer to missing points")
    if np.shape(joint_indices) != np.shape(joint_weights) or len(joint_indices) != n_points:
        raise ValueError("joint_indices and joint_weights must both be (V, K)")
    if len(positions) != len(names) or len(parents) != len(names):
        raise ValueError("joint_bind_xforms and joint_parents must have one entry per joint")

    scale = float(np.linalg.norm(np.ptp(points, axis=0))) if n_points else 0.0
    weld_map, welded = _weld(points, options.weld_tolerance * scale)
    n_welded = len(welded)
    corner_tris, tri_face = _triangulate(counts, indices)
    tris = weld_map[corner_tris]
    good = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 2] != tris[:, 0])
    tris, tri_face = tris[good], tri_face[good]

    n_joints = len(names)
    target, exclude, pin, mix = _joint_table(names, options)
    dominant, best, squares = _dominant_joints(joint_indices, joint_weights, weld_map, n_welded,
                                               n_joints)
    merged = np.where(dominant >= 0, target[np.maximum(dominant, 0)], -1)

    corner_face = np.repeat(np.arange(len(counts)), counts)
    corner_vertex = weld_map[indices]
    face_joint = _majority(corner_face, merged[corner_vertex], len(counts), best[corner_vertex])
    face_joint[counts < 3] = -1
    face_joint[(face_joint >= 0) & exclude[np.maximum(face_joint, 0)]] = -1
    excluded = (merged >= 0) & exclude[np.maximum(merged, 0)]
    regions = _segments(face_joint, merged, tris, tri_face, n_joints, n_welded, excluded,
                        options.min_region_faces)
    if options.constraints == "regions":
        constraints, along = regions, None
    else:
        zone, along = _joint_zones(welded, merged, parents, positions)
        zone[merged < 0] = -1
        face_zone = _majority(corner_face, zone[corner_vertex], len(counts), best[corner_vertex])
        face_zone[face_joint < 0] = -1
        constraints = _segments(face_zone, zone, tris, tri_face, n_joints, n_welded,
                                excluded, options.min_region_faces)
    group, n_groups = constraints.vertex, len(constraints.joints)

    in_group = group >= 0
    tri_group = constraints.faces[tri_face].astype(np.int64)
    closure = _sorted_unique(np.repeat(tri_group, 3) * n_welded + tris.ravel())
    closure = closure[closure >= 0]
    closure_group, closure_vertex = closure // n_welded, closure % n_welded
    # The joint field 1 − Σ w² (squared) is smooth in the weights: no crease at 50/50 lines.
    joint_field = np.where(dominant >= 0, (1.0 - squares) ** 2, 0.0)
    if along is None:
        window = in_group.astype(np.float64)
        bulge = _region_bulges(welded, group, n_groups, closure_group, closure_vertex,
                               constraints.joints, positions, parents, scale)
    else:
        window = np.where(in_group, (1.0 - along**2) ** 2, 0.0)
        bulge = np.where(in_group, (4.0 * along * (1.0 - along)) ** 2, 0.0)
    joint_field = joint_field * window
    peak = np.zeros(n_groups)
    np.maximum.at(peak, closure_group, joint_field[closure_vertex])
    group_peak = np.r_[peak, 0.0][group]
    joint_field = np.divide(joint_field, group_peak, out=np.zeros(n_welded),
                            where=group_peak > 0)
    mu = mix[np.where(dominant >= 0, dominant, n_joints)]
    gamma = mu[:, 0] * window + mu[:, 1] * joint_field + mu[:, 2] * bulge
    pinned = (dominant >= 0) & pin[np.maximum(dominant, 0)]
    gamma = np.where(in_group & ~pinned, np.clip(gamma, 0.0, 1.0), 0.0)

    free = in_group & ~pinned
    group_max = np.zeros(n_groups)
    np.maximum.at(group_max, group[in_group], gamma[in_group])
    has_free = np.bincount(group[free], minlength=n_groups) > 0
    fallback = has_free & (group_max <= 0)
    bulge_max = np.zeros(n_groups)
    np.maximum.at(bulge_max, group[free], bulge[free])
    use = free & np.r_[fallback, False][group]
    gamma[use] = np.where(bulge_max[group[use]] > 0, bulge[use], window[use])

    area, edge_length = _lumped_area_and_edge_length(welded, tris, counts, indices, weld_map)
    sums = (np.asarray(joint_weights, np.float64).sum(axis=1) if weight_sums is None
            else np.asarray(weight_sums, np.float64))
    duplicates = np.bincount(weld_map, minlength=n_welded)
    weight_sum = np.divide(np.bincount(weld_map, weights=sums, minlength=n_welded), duplicates,
                           out=np.zeros(n_welded), where=duplicates > 0)
    return Precomputed(
        num_points=n_points, weld_map=weld_map, welded_points=welded, triangles=tris,
        triangle_face=tri_face, face_regions=regions.faces,
        region_joints=tuple(names[j] for j in regions.joints),
        region_pinned=pin[regions.joints], face_constraints=constraints.faces,
        constraint_joints=tuple(names[j] for j in constraints.joints),
        constraint_pinned=pin[constraints.joints], constraint_fallback=fallback,
        constraint_joint_index=constraints.joints, constraint_centres=positions[constraints.joints],
        constraint_axes=bone_axes(positions, parents)[constraints.joints],
        welded_constraint=group,
        scale=scale, welded_gamma=gamma, vertex_area=area,
        edge_length=edge_length, welded_weight_sum=weight_sum,
        fingerprint=compute_fingerprint(
            points, counts, indices, joint_indices, joint_weights, joint_names=names,
            joint_bind_xforms=joint_bind_xforms, joint_parents=parents, options=options,
            weight_sums=weight_sums))

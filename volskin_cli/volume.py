"""Volumes of closed and capped triangle meshes and their exact gradients (method.md §3, §4).

For a closed, consistently oriented triangle mesh ``V = 1/6 Σ_t det[p1 p2 p3]``. V is trilinear
in the x, y and z coordinates, so a step along one axis changes it affinely, and its gradient
``∂V/∂p_i = 1/6 Σ_{t∋i} p_j × p_k`` is exact. An open patch (a body region, a mesh with holes)
is closed by fanning every connected component of its boundary to the mean of that component's
vertices: the mean is linear in the coordinates, so all of the above still holds, the capped
volume moves with the patch, and adjacent patches sharing a boundary loop share its cap.

Only numpy, scipy and numba; no I/O. The per-frame passes over the triangles are small
compiled loops (:mod:`numba`, ``cache=True`` so a process pays the JIT once per install, not
per run): one pass gathers the corners once and yields every triangle's normal and every
region's volume; the gradient, its projection on given directions and vertex normal sums are
scatters of those normals through index tables built once from topology. Every loop runs in a
fixed order, so results are deterministic to the bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

_jit = numba.njit(cache=True, nogil=True, boundscheck=False)


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (N, 3) arrays (faster than ``np.cross`` for small rows)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def compute_volume(points: np.ndarray, triangles: np.ndarray) -> float:
    """Signed volume of a closed triangle mesh (positive when the triangles face outwards).

    Parameters
    ----------
    points : (V, 3) float64
    triangles : (T, 3) int, counter-clockwise seen from outside
    """
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles)
    a, b, c = p[t[:, 0]], p[t[:, 1]], p[t[:, 2]]
    return float(np.einsum("ij,ij->", a, cross_rows(b, c)) / 6.0)


def compute_volume_gradient(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(V, 3) float64: ``∂V/∂p_i = 1/6 Σ_{t∋i} p_j × p_k`` (method.md §3), exact for any step."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles)
    a, b, c = p[t[:, 0]], p[t[:, 1]], p[t[:, 2]]
    corners = t.T.ravel()
    parts = np.concatenate([cross_rows(b, c), cross_rows(c, a), cross_rows(a, b)])
    grad = np.stack([np.bincount(corners, weights=parts[:, k], minlength=len(p))
                     for k in range(3)], axis=1)
    return grad.reshape(len(p), 3) / 6.0


def _boundary_edges(triangles: np.ndarray, triangle_region: np.ndarray, num_points: int):
    """Directed boundary edges ``(region, a, b)`` of every region's triangle patch.

    An undirected edge is on a region's boundary when its directed uses inside that region do
    not cancel (one side outside the region, a hole, or a non-manifold fin); the net count
    gives the edge's direction and multiplicity, so the boundary is always a 1-cycle.
    """
    a = triangles.ravel()
    b = triangles[:, [1, 2, 0]].ravel()
    region = np.repeat(triangle_region.astype(np.int64), 3)
    lo, hi = np.minimum(a, b).astype(np.int64), np.maximum(a, b).astype(np.int64)
    key = (region * num_points + lo) * num_points + hi
    unique, inverse = np.unique(key, return_inverse=True)
    net = np.bincount(inverse, weights=np.where(a < b, 1.0, -1.0), minlength=len(unique))
    net = np.rint(net).astype(np.int64)
    keep = net != 0
    unique, net = unique[keep], net[keep]
    times = np.abs(net)
    unique, net = np.repeat(unique, times), np.repeat(net, times)
    edge_region = unique // (num_points * num_points)
    lo = (unique // num_points) % num_points
    hi = unique % num_points
    start = np.where(net > 0, lo, hi)
    end = np.where(net > 0, hi, lo)
    return edge_region, start, end


@_jit
def _evaluate_kernel(points, cap_points, triangles, bins, cap_edges, cap_index, cap_bins,
                     num_bins, normals, vertex_sums, reference, flipped, u, corner_entry,
                     cap_corner_entry, member_cap, member_entry, member_vertex, member_weight,
                     along):
    """One pass over the triangles computing ``n_t`` once; returns 6 × bin volumes.

    Each output is skipped when its array is empty: ``normals`` (T + Tc, 3) receives ``n_t``;
    ``vertex_sums`` (V, 3) the sum of the input triangles' ``n_t`` at each vertex; ``flipped``
    (T,) whether ``n_t · reference_t < 0``; ``along`` (N,) ``u_v · ∂V_r/∂p_v`` per entry.
    """
    keep_normals = normals.shape[0] > 0
    want_sums = vertex_sums.shape[0] > 0
    want_flips = flipped.shape[0] > 0
    want = along.shape[0] > 0
    n_points = points.shape[0]
    ox, oy, oz = 0.0, 0.0, 0.0
    for i in range(n_points):
        ox += points[i, 0]
        oy += points[i, 1]
        oz += points[i, 2]
    if n_points:
        ox, oy, oz = ox / n_points, oy / n_points, oz / n_points
    vols = np.zeros(num_bins)
    n_tri = triangles.shape[0]
    for t in range(n_tri):
        i, j, k = triangles[t, 0], triangles[t, 1], triangles[t, 2]
        ax, ay, az = points[i, 0], points[i, 1], points[i, 2]
        bx, by, bz = points[j, 0] - ax, points[j, 1] - ay, points[j, 2] - az
        cx, cy, cz = points[k, 0] - ax, points[k, 1] - ay, points[k, 2] - az
        nx = by * cz - bz * cy
        ny = bz * cx - bx * cz
        nz = bx * cy - by * cx
        if keep_normals:
            normals[t, 0] = nx
            normals[t, 1] = ny
            normals[t, 2] = nz
        vols[bins[t]] += (ax - ox) * nx + (ay - oy) * ny + (az - oz) * nz
        if want_sums:
            for c in range(3):
                v = triangles[t, c]
                vertex_sums[v, 0] += nx
                vertex_sums[v, 1] += ny
                vertex_sums[v, 2] += nz
        if want_flips:
            flipped[t] = nx * reference[t, 0] + ny * reference[t, 1] + nz * reference[t, 2] < 0
        if want:
            for c in range(3):
                e = corner_entry[t, c]
                if e >= 0:
                    v = triangles[t, c]
                    along[e] += u[v, 0] * nx + u[v, 1] * ny + u[v, 2] * nz
    sums = np.zeros((cap_points.shape[0], 3))
    for q in range(cap_edges.shape[0]):
        i, j, k = cap_edges[q, 0], cap_edges[q, 1], cap_index[q]
        ax, ay, az = points[i, 0], points[i, 1], points[i, 2]
        bx, by, bz = points[j, 0] - ax, points[j, 1] - ay, points[j, 2] - az
        cx, cy, cz = cap_points[k, 0] - ax, cap_points[k, 1] - ay, cap_points[k, 2] - az
        nx = by * cz - bz * cy
        ny = bz * cx - bx * cz
        nz = bx * cy - by * cx
        if keep_normals:
            normals[n_tri + q, 0] = nx
            normals[n_tri + q, 1] = ny
            normals[n_tri + q, 2] = nz
        vols[cap_bins[q]] += (ax - ox) * nx + (ay - oy) * ny + (az - oz) * nz
        if want:
            sums[k, 0] += nx
            sums[k, 1] += ny
            sums[k, 2] += nz
            for c in range(2):
                v = cap_edges[q, c]
                along[cap_corner_entry[q, c]] += u[v, 0] * nx + u[v, 1] * ny + u[v, 2] * nz
    if want:
        for m in range(member_cap.shape[0]):
            e, c, v = member_entry[m], member_cap[m], member_vertex[m]
            along[e] += member_weight[m] * (u[v, 0] * sums[c, 0] + u[v, 1] * sums[c, 1]
                                            + u[v, 2] * sums[c, 2])
        for e in range(along.shape[0]):
            along[e] /= 6.0
    return vols


@_jit
def _cap_sums(normals, n_tri, cap_index, num_caps):
    """(C, 3): the summed normals of every cap's fan."""
    out = np.zeros((num_caps, 3))
    for q in range(cap_index.shape[0]):
        c = cap_index[q]
        for k in range(3):
            out[c, k] += normals[n_tri + q, k]
    return out


@_jit
def _gradient_kernel(normals, corner_entry, cap_corner_entry, cap_index, num_caps,
                     member_cap, member_entry, member_weight, num_entries):
    """(N, 3) entry gradients ``1/6 Σ n_t`` with each cap centre's share handed on."""
    out = np.zeros((num_entries, 3))
    n_tri = corner_entry.shape[0]
    for t in range(n_tri):
        for c in range(3):
            e = corner_entry[t, c]
            if e >= 0:
                for k in range(3):
                    out[e, k] += normals[t, k]
    for q in range(cap_corner_entry.shape[0]):
        for c in range(2):
            e = cap_corner_entry[q, c]
            for k in range(3):
                out[e, k] += normals[n_tri + q, k]
    sums = _cap_sums(normals, n_tri, cap_index, num_caps)
    for m in range(member_cap.shape[0]):
        e, c, w = member_entry[m], member_cap[m], member_weight[m]
        for k in range(3):
            out[e, k] += w * sums[c, k]
    return out / 6.0


@_jit
def _projected_kernel(normals, u, triangles, corner_entry, cap_edges, cap_corner_entry,
                      cap_index, num_caps, member_cap, member_entry, member_vertex,
                      member_weight, num_entries):
    """(N,) ``u_v · ∂V_r/∂p_v`` at every entry (r, v), without forming the gradients."""
    out = np.zeros(num_entries)
    n_tri = corner_entry.shape[0]
    for t in range(n_tri):
        nx, ny, nz = normals[t, 0], normals[t, 1], normals[t, 2]
        for c in range(3):
            e = corner_entry[t, c]
            if e >= 0:
                v = triangles[t, c]
                out[e] += u[v, 0] * nx + u[v, 1] * ny + u[v, 2] * nz
    for q in range(cap_corner_entry.shape[0]):
        nx, ny, nz = normals[n_tri + q, 0], normals[n_tri + q, 1], normals[n_tri + q, 2]
        for c in range(2):
            e = cap_corner_entry[q, c]
            v = cap_edges[q, c]
            out[e] += u[v, 0] * nx + u[v, 1] * ny + u[v, 2] * nz
    sums = _cap_sums(normals, n_tri, cap_index, num_caps)
    for m in range(member_cap.shape[0]):
        e, c, v = member_entry[m], member_cap[m], member_vertex[m]
        out[e] += member_weight[m] * (u[v, 0] * sums[c, 0] + u[v, 1] * sums[c, 1]
                                      + u[v, 2] * sums[c, 2])
    return out / 6.0


@_jit
def _vertex_sums_kernel(normals, triangles, num_points):
    """(V, 3): the summed normals of every vertex's input triangles."""
    out = np.zeros((num_points, 3))
    for t in range(triangles.shape[0]):
        for c in range(3):
            v = triangles[t, c]
            for k in range(3):
                out[v, k] += normals[t, k]
    return out


def _index(array) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class Evaluation:
    """What :meth:`CappedVolumes.evaluate` computed at one set of points (None: not asked)."""

    volumes: np.ndarray  # (R,)
    normals: np.ndarray | None  # (T + Tc, 3) doubled area normals, caps last
    vertex_sums: np.ndarray | None  # (V, 3) summed input-triangle normals per vertex
    flipped: np.ndarray | None  # (T,) bool, input triangles turned against the reference
    along: np.ndarray | None  # (N,) u_v · ∂V_r/∂p_v per entry


@dataclass(frozen=True, eq=False)
class CappedVolumes:
    """Capped volumes of R triangle patches of one mesh, and their gradients.

    Built once from topology (:meth:`build`); per frame one compiled pass over the triangles
    gives every triangle's doubled area normal ``n_t = (b − a) × (c − a)`` and every region's
    volume ``1/6 Σ (a − o) · n_t`` (``o`` the points' mean, so volumes stay accurate far from
    the world origin). Triangles of no region are kept, in input order, so the same pass
    yields every input triangle's normal. Each patch's capped surface is closed, so every
    vertex's star is closed and ``∂V/∂p_i = 1/6 Σ_{t∋i} n_t``, which is origin-free.
    Gradients live at *entries*, the (region, vertex) pairs where they can be non-zero
    (``entry_vertex``, ``entry_region``, sorted vertex-major: vertex v's entries are
    ``entry_ptr[v]:entry_ptr[v + 1]``), so R regions never cost R × V memory.

    Attributes
    ----------
    num_regions, num_points : int
    cap_centres : (C, V) sparse float64, each row the mean of one boundary component
    triangles : (T, 3) int64, the input triangles
    triangle_bin : (T,) int64, region of each triangle, ``num_regions`` for none
    cap_edges : (Tc, 2) int64, cap triangle ``(cap_edges[q, 0], cap_edges[q, 1], centre)``
    cap_index, cap_bin : (Tc,) int64, the cap (row of ``cap_centres``) and region of each
    corner_entry : (T, 3) int64, entry of each corner (-1 for triangles of no region)
    cap_corner_entry : (Tc, 2) int64, entry of the two rim corners of each cap triangle
    member_cap, member_vertex, member_entry : (M,) int64 and member_weight (M,) float64: rim
        vertex ``member_vertex`` of cap ``member_cap`` receives ``member_weight`` of the
        centre's gradient at ``member_entry``
    entry_region, entry_vertex : (N,) int64; entry_ptr : (V + 1,) int64
    """

    num_regions: int
    num_points: int
    cap_centres: sp.csr_matrix
    triangles: np.ndarray
    triangle_bin: np.ndarray
    cap_edges: np.ndarray
    cap_index: np.ndarray
    cap_bin: np.ndarray
    corner_entry: np.ndarray
    cap_corner_entry: np.ndarray
    member_cap: np.ndarray
    member_vertex: np.ndarray
    member_entry: np.ndarray
    member_weight: np.ndarray
    entry_region: np.ndarray
    entry_vertex: np.ndarray
    entry_ptr: np.ndarray

    @classmethod
    def build(cls, triangles: np.ndarray, triangle_region: np.ndarray, num_regions: int,
              num_points: int) -> CappedVolumes:
        """Cap every region's patch (method.md §4) and build the index tables.

        Parameters
        ----------
        triangles : (T, 3) int, vertex indices in ``[0, num_points)``
        triangle_region : (T,) int, region of each triangle in ``[0, num_regions)``; triangles
            with a negative region are ignored
        """
        all_input = _index(np.asarray(triangles).reshape(-1, 3))
        input_region = np.asarray(triangle_region, dtype=np.int64)
        keep = input_region >= 0
        tris, tri_region = all_input[keep], input_region[keep]
        edge_region, start, end = _boundary_edges(tris, tri_region, num_points)

        # Connected components of each region's boundary graph, over (region, vertex) nodes.
        node_key, node = np.unique(
            np.concatenate([edge_region * num_points + start, edge_region * num_points + end]),
            return_inverse=True)
        n_edges = len(start)
        graph = sp.csr_matrix((np.ones(n_edges), (node[:n_edges], node[n_edges:])),
                              shape=(len(node_key), len(node_key)))
        n_caps, component = connected_components(graph, directed=False)
        size = np.bincount(component, minlength=n_caps).astype(np.float64)
        node_vertex = node_key % num_points
        cap_centres = sp.csr_matrix((1.0 / size[component], (component, node_vertex)),
                                    shape=(n_caps, num_points))

        # Entries: every (region, vertex) of a region's triangle corners, vertex-major.
        regions = max(num_regions, 1)
        entry_key = np.unique(tris.ravel() * regions + np.repeat(tri_region, 3))
        entry_vertex, entry_region = entry_key // regions, entry_key % regions
        corner_entry = np.full(all_input.shape, -1, np.int64)
        corner_entry[keep] = np.searchsorted(entry_key, tris * regions + tri_region[:, None])
        cap_edges = np.stack([end, start], axis=1)
        cap_corner_entry = np.searchsorted(entry_key, cap_edges * regions + edge_region[:, None])
        member_entry = np.searchsorted(entry_key, node_vertex * regions + node_key // num_points)
        return cls(
            num_regions, num_points, cap_centres, all_input,
            _index(np.where(keep, input_region, num_regions)), _index(cap_edges),
            _index(component[node[:n_edges]]), _index(edge_region), corner_entry,
            _index(cap_corner_entry), _index(component), _index(node_vertex),
            _index(member_entry), np.ascontiguousarray(1.0 / size[component]),
            _index(entry_region), _index(entry_vertex),
            _index(np.searchsorted(entry_vertex, np.arange(num_points + 1))))

    @property
    def num_entries(self) -> int:
        return len(self.entry_vertex)

    @property
    def num_triangles(self) -> int:
        return len(self.triangles)

    def evaluate(self, points: np.ndarray, u: np.ndarray | None = None, *,
                 normals: bool = True, vertex_sums: bool = False,
                 reference: np.ndarray | None = None) -> Evaluation:
        """One pass at ``points`` (V, 3): volumes and whichever of the other outputs are asked
        for (see :class:`Evaluation`); ``u`` (V, 3) asks for the projected gradients, and
        ``reference`` (T + Tc, 3) normals for the flipped-triangle mask."""
        p = np.ascontiguousarray(points, dtype=np.float64)
        cap_points = np.ascontiguousarray(self.cap_centres @ p)
        n_all = len(self.triangles) + len(self.cap_edges)
        out_normals = np.empty((n_all if normals else 0, 3))
        sums = np.zeros((self.num_points if vertex_sums else 0, 3))
        flipped = np.zeros(0 if reference is None else len(self.triangles), bool)
        ref = np.zeros((0, 3)) if reference is None else reference
        along = np.zeros(0 if u is None else self.num_entries)
        directions = np.zeros((0, 3)) if u is None else np.ascontiguousarray(u, np.float64)
        vols = _evaluate_kernel(p, cap_points, self.triangles, self.triangle_bin,
                                self.cap_edges, self.cap_index, self.cap_bin,
                                self.num_regions + 1, out_normals, sums, ref, flipped,
                                directions, self.corner_entry, self.cap_corner_entry,
                                self.member_cap, self.member_entry, self.member_vertex,
                                self.member_weight, along)
        return Evaluation(vols[:self.num_regions] / 6.0, out_normals if normals else None,
                          sums if vertex_sums else None, None if reference is None else flipped,
                          None if u is None else along)

    def volumes_and_normals(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Volumes (R,) at ``points`` (V, 3) and every triangle's ``n_t`` (T + Tc, 3), caps last."""
        result = self.evaluate(points)
        return result.volumes, result.normals

    def gradients(self, normals: np.ndarray) -> np.ndarray:
        """(N, 3) float64 entry gradients from :meth:`volumes_and_normals`' ``n_t``."""
        return _gradient_kernel(normals, self.corner_entry, self.cap_corner_entry,
                                self.cap_index, self.cap_centres.shape[0], self.member_cap,
                                self.member_entry, self.member_weight, self.num_entries)

    def projected_gradients(self, normals: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(N,) float64: ``u_v · ∂V_r/∂p_v`` at every entry, for (V, 3) directions ``u``."""
        return _projected_kernel(normals, np.ascontiguousarray(u, dtype=np.float64),
                                 self.triangles, self.corner_entry, self.cap_edges,
                                 self.cap_corner_entry, self.cap_index,
                                 self.cap_centres.shape[0], self.member_cap, self.member_entry,
                                 self.member_vertex, self.member_weight, self.num_entries)

    def vertex_sums(self, normals: np.ndarray) -> np.ndarray:
        """(V, 3) float64: each vertex's summed input-triangle normals (all input triangles)."""
        return _vertex_sums_kernel(normals, self.triangles, self.num_points)

    def volumes(self, points: np.ndarray) -> np.ndarray:
        """(R,) float64: each region's capped volume at ``points`` (V, 3)."""
        return self.volumes_and_normals(points)[0]

    def volumes_and_gradients(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Volumes (R,) and gradients (N, 3) at the entries, both float64."""
        vols, normals = self.volumes_and_normals(points)
        return vols, self.gradients(normals)

    def dense_gradient(self, gradients: np.ndarray, region: int) -> np.ndarray:
        """(V, 3) float64: one region's gradient scattered from entry form, for checks."""
        out = np.zeros((self.num_points, 3))
        rows = self.entry_region == region
        out[self.entry_vertex[rows]] = gradients[rows]
        return out

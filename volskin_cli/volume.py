"""Volumes of closed and capped triangle meshes and their exact gradients (method.md §3, §4).

For a closed, consistently oriented triangle mesh ``V = 1/6 Σ_t det[p1 p2 p3]``. V is trilinear
in the x, y and z coordinates, so a step along one axis changes it affinely, and its gradient
``∂V/∂p_i = 1/6 Σ_{t∋i} p_j × p_k`` is exact. An open patch (a body region, a mesh with holes)
is closed by fanning its boundary edges to cap centres: the mean of the vertices of each
connected component of the *interface network*, the union of every region's boundary edges.
The mean is linear in the coordinates, so all of the above still holds and the capped volume
moves with the mesh. Because both regions on either side of an interface edge fan it to the
same centre, with opposite orientations, the caps cancel in the sum: region volumes add up to
the whole mesh's volume even where three or more regions meet (per-region components would
not cancel at such junctions). Each region's boundary is a union of cycles, so fanning it to
any points closes it, and its volume stays independent of the origin.

Only numpy and scipy; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (N, 3) arrays (faster than ``np.cross`` for small rows)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def cross_columns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise cross product of two (3, N) arrays (contiguous rows: the fast layout)."""
    out = np.empty_like(a)
    scratch = np.empty_like(a[0])
    for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(a[i], b[j], out=out[k])
        np.multiply(a[j], b[i], out=scratch)
        out[k] -= scratch
    return out


def gather_columns(points_t: np.ndarray, triangles_t: np.ndarray) -> tuple[np.ndarray, ...]:
    """The three corners (3, T) of every triangle from (3, V) points and (3, T) indices."""
    return tuple(np.take(points_t, corner, axis=1) for corner in triangles_t)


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
    grad = np.zeros_like(p)
    for corner, contribution in zip(t.T, (cross_rows(b, c), cross_rows(c, a), cross_rows(a, b))):
        np.add.at(grad, corner, contribution)
    return grad / 6.0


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


@dataclass(frozen=True, eq=False)
class CappedVolumes:
    """Capped volumes of R triangle patches of one mesh, and their gradients, as sparse operators.

    Built once from topology (:meth:`build`); per frame it costs one cross product per
    triangle and a sparse product. Triangles of no region (negative label) are kept, first and
    in input order, so :meth:`volumes_and_normals` also yields every input triangle's normal.
    Each patch's capped surface is closed, so every vertex's star is closed and
    ``∂V/∂p_i = 1/6 Σ_{t∋i} n_t`` with ``n_t = (b − a) × (c − a)``, the triangle's doubled
    area normal, which is origin-free; volumes use ``(a − centroid) · n_t``, so they stay
    accurate far from the world origin. Gradients are returned at *entries*, the
    (region, vertex) pairs where they can be non-zero (``entry_region``, ``entry_vertex``,
    sorted region-major), so R regions never cost R × V memory.

    Attributes
    ----------
    num_regions, num_points : int
    cap_centres : (C, V) sparse float64, each row the mean of one boundary component
    triangles : (3, T) int64, corner-major indices into ``[points; cap_centres @ points]``:
        the input triangles, then the caps
    triangle_bin : (T,) int64, region of each triangle, ``num_regions`` for none
    gradient_operator : (N, T) sparse float64, triangle normals to entry gradients
    entry_region, entry_vertex : (N,) int64
    """

    num_regions: int
    num_points: int
    cap_centres: sp.csr_matrix
    triangles: np.ndarray
    triangle_bin: np.ndarray
    gradient_operator: sp.csr_matrix
    entry_region: np.ndarray
    entry_vertex: np.ndarray

    @classmethod
    def build(cls, triangles: np.ndarray, triangle_region: np.ndarray, num_regions: int,
              num_points: int) -> CappedVolumes:
        """Cap every region's patch (method.md §4) and assemble the gradient operator.

        Parameters
        ----------
        triangles : (T, 3) int, vertex indices in ``[0, num_points)``
        triangle_region : (T,) int, region of each triangle in ``[0, num_regions)``; triangles
            with a negative region are ignored
        """
        all_input = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        input_region = np.asarray(triangle_region, dtype=np.int64)
        keep = input_region >= 0
        tris, tri_region = all_input[keep], input_region[keep]
        edge_region, start, end = _boundary_edges(tris, tri_region, num_points)

        # Connected components of the interface network (all regions' boundary edges together),
        # so that the two regions beside an interface edge fan it to the same centre.
        node_key, node = np.unique(np.concatenate([start, end]), return_inverse=True)
        n_edges = len(start)
        graph = sp.csr_matrix((np.ones(n_edges), (node[:n_edges], node[n_edges:])),
                              shape=(len(node_key), len(node_key)))
        n_caps, component = connected_components(graph, directed=False)
        size = np.bincount(component, minlength=n_caps).astype(np.float64)
        cap_centres = sp.csr_matrix(
            (1.0 / size[component], (component, node_key)),
            shape=(n_caps, num_points))
        cap_tris = np.stack([end, start, num_points + component[node[:n_edges]]], axis=1)
        all_tris = np.concatenate([tris, cap_tris])
        all_region = np.concatenate([tri_region, edge_region])
        # Triangle index in the stored order (all input triangles, then the caps).
        stored = np.concatenate([np.flatnonzero(keep), len(all_input) + np.arange(len(cap_tris))])

        # Every corner passes n_t / 6 to its (region, vertex) entry, through the extension
        # [I; cap_centres] so that a cap centre hands its share on to the vertices it averages.
        extension = sp.vstack([sp.identity(num_points, format="csr"), cap_centres]).tocsr()
        ext_vertex = all_tris.T.ravel()
        corner_region = np.tile(all_region, 3)
        corner_triangle = np.tile(stored, 3)
        lengths = np.diff(extension.indptr)[ext_vertex]
        offset = np.arange(lengths.sum()) - np.repeat(np.cumsum(lengths) - lengths, lengths)
        position = np.repeat(extension.indptr[ext_vertex], lengths) + offset
        vertex = extension.indices[position].astype(np.int64)
        key = np.repeat(corner_region, lengths) * num_points + vertex
        entry_key, entry = np.unique(key, return_inverse=True)
        gradient_operator = sp.csr_matrix(
            (extension.data[position] / 6.0, (entry, np.repeat(corner_triangle, lengths))),
            shape=(len(entry_key), len(all_input) + len(cap_tris)))
        bins = np.concatenate([np.where(keep, input_region, num_regions), edge_region])
        return cls(num_regions, num_points, cap_centres,
                   np.ascontiguousarray(np.concatenate([all_input, cap_tris]).T), bins,
                   gradient_operator, entry_key // num_points, entry_key % num_points)

    def volumes_and_normals(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Volumes (R,) at ``points`` (V, 3) and every triangle's ``n_t`` (3, T), caps last."""
        p = np.asarray(points, dtype=np.float64)
        ext = np.concatenate([p.T, (self.cap_centres @ p).T], axis=1)
        if ext.shape[1]:
            ext -= ext[:, :self.num_points].mean(axis=1, keepdims=True)
        a, b, c = gather_columns(ext, self.triangles)
        b -= a
        c -= a
        normals = cross_columns(b, c)
        det = np.einsum("ij,ij->j", a, normals)
        vols = np.bincount(self.triangle_bin, weights=det, minlength=self.num_regions + 1)
        return vols[:self.num_regions] / 6.0, normals

    def gradients(self, normals: np.ndarray) -> np.ndarray:
        """(N, 3) float64 entry gradients from :meth:`volumes_and_normals`' ``n_t``."""
        return np.stack([self.gradient_operator @ n for n in normals], axis=1)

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

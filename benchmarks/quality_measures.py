"""The measures of issue 8's quality table, as pure numpy/scipy functions.

This module is the referee: it shares no code with volskin's regions, volume or solver modules,
so a bug there cannot hide in the measurement. Every function takes plain arrays:

- ``tris`` (F, 3) int: triangles over *welded* vertex indices (see :func:`weld`);
- ``rest`` (V, 3) float64: welded rest (bind-pose) points, the reference for lengths;
- ``points`` / ``plain`` (V, 3) or (T, V, 3) float64: a configuration's and plain skinning's
  welded points in the same space as ``rest``;
- ``D = points - plain``: the correction against plain skinning.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree


def weld(points: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge points closer than ``tolerance`` (seam duplicates share one welded vertex).

    Returns ``weld_map`` (V,) giving each input point's welded index and ``representative``
    (W,) the first input point of each welded vertex. Connected components of the "closer than"
    graph are merged, so the result does not depend on point order.
    """
    pairs = cKDTree(points).query_pairs(tolerance, output_type="ndarray")
    n = len(points)
    graph = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = sparse.csgraph.connected_components(graph, directed=False)
    # Number the components by their first point so welded order follows input order.
    first = np.full(labels.max() + 1, n)
    np.minimum.at(first, labels, np.arange(n))
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[labels], first[order]


def triangulate(counts: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons; returns (T, 3) triangles and each triangle's polygon index."""
    counts = np.asarray(counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    face = np.repeat(np.arange(len(counts)), np.maximum(counts - 2, 0))
    local = np.arange(len(face)) - np.repeat(np.cumsum(np.maximum(counts - 2, 0))
                                             - np.maximum(counts - 2, 0), np.maximum(counts - 2, 0))
    base = starts[face]
    tris = np.stack([indices[base], indices[base + local + 1], indices[base + local + 2]], axis=1)
    return tris, face


def triangle_normals(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """(F, 3) unnormalised triangle normals, length = twice the area (right-hand rule)."""
    a, b, c = (points[..., tris[:, k], :] for k in range(3))
    return np.cross(b - a, c - a)


def vertex_areas(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Lumped vertex areas: a third of every incident triangle's area."""
    area = 0.5 * np.linalg.norm(triangle_normals(points, tris), axis=-1)
    out = np.zeros(len(points))
    for k in range(3):
        np.add.at(out, tris[:, k], area / 3.0)
    return out


def vertex_normals(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (sum of incident triangles' area vectors)."""
    face = triangle_normals(points, tris)
    out = np.zeros((len(points), 3))
    for k in range(3):
        np.add.at(out, tris[:, k], face)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return out / np.where(length > 0, length, 1.0)


def polygon_edges(counts: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """(E, 2) unique undirected edges of the polygons (a quad's triangulation diagonal is not
    an edge); ``indices`` may be welded, edges collapsed by the weld are dropped."""
    counts = np.asarray(counts)
    starts = np.repeat(np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    position = np.arange(len(indices)) - starts
    following = starts + (position + 1) % np.repeat(counts, counts)
    edges = np.sort(np.stack([indices, indices[following]], axis=1), axis=1)
    edges = edges[edges[:, 0] != edges[:, 1]]
    return np.unique(edges, axis=0)


def local_edge_length(rest: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Per vertex, the mean rest length of its edges (``edges`` from :func:`polygon_edges`)."""
    length = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    total = np.bincount(edges.ravel(), np.repeat(length, 2), minlength=len(rest))
    count = np.bincount(edges.ravel(), minlength=len(rest))
    return total / np.maximum(count, 1)


def mesh_volume(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Enclosed volume by the divergence theorem, Σ a·(b×c)/6 (per frame for (T, V, 3))."""
    a, b, c = (points[..., tris[:, k], :] for k in range(3))
    return np.einsum("...i,...i->...", a, np.cross(b, c)).sum(axis=-1) / 6.0


def cross_section_areas(points: np.ndarray, tris: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """Area of the closed mesh's cut by each plane x = c, for c in ``xs``.

    Each triangle crossing the plane contributes one segment of the cut polygon, oriented along
    e_x × n (n its outward normal), so chained segments run counter-clockwise seen from +x; the
    area is the shoelace sum ½ Σ (y₁z₂ − y₂z₁) over the segments, which is exact for polygons
    and signed where the surface folds over itself. Planes through a vertex are the caller's to
    avoid (a vertex exactly on the plane is treated as lying above it).
    """
    out = np.empty(len(xs))
    p = points[tris]  # (F, 3, 3)
    normal = triangle_normals(points, tris)
    for n_c, c in enumerate(xs):
        above = p[:, :, 0] >= c
        count = above.sum(axis=1)
        cross = (count == 1) | (count == 2)
        q, up, nrm = p[cross], above[cross], normal[cross]
        # The lone vertex is the one on the other side from the two others.
        lone = np.where(up.sum(axis=1) == 1, np.argmax(up, axis=1), np.argmin(up, axis=1))
        rows = np.arange(len(q))
        lo = q[rows, lone]
        ends = []
        for step in (1, 2):
            other = q[rows, (lone + step) % 3]
            s = (c - lo[:, 0]) / (other[:, 0] - lo[:, 0])
            ends.append(lo + s[:, None] * (other - lo))
        a, b = ends
        direction = np.stack([np.zeros(len(q)), -nrm[:, 2], nrm[:, 1]], axis=1)  # e_x × n
        flip = np.einsum("ij,ij->i", b - a, direction) < 0
        a, b = np.where(flip[:, None], b, a), np.where(flip[:, None], a, b)
        out[n_c] = 0.5 * np.sum(a[:, 1] * b[:, 2] - b[:, 1] * a[:, 2])
    return out


def normal_displacement_shares(D: np.ndarray, plain: np.ndarray, tris: np.ndarray,
                               shaft: np.ndarray) -> tuple[float, float]:
    """(shaft share, outward share) of the area-weighted normal displacement at one frame.

    Per vertex ``m_i = a_i (D_i · n_i)`` with ``a_i`` the lumped area and ``n_i`` the unit
    area-weighted normal of the plain-skinned surface. Shaft share = Σ_shaft |m_i| / Σ |m_i|;
    outward share = Σ max(m_i, 0) / Σ |m_i|. NaN when nothing moved.
    """
    m = vertex_areas(plain, tris) * np.einsum("ij,ij->i", D, vertex_normals(plain, tris))
    total = np.abs(m).sum()
    if total == 0:
        return float("nan"), float("nan")
    return float(np.abs(m[shaft]).sum() / total), float(np.maximum(m, 0).sum() / total)


def step_per_edge(D: np.ndarray, edge: np.ndarray) -> np.ndarray:
    """(T − 1,) per pair of consecutive frames t, t+1: max over vertices i of
    |D[t+1, i] − D[t, i]| / e_i (the table reports the max over t)."""
    return (np.linalg.norm(np.diff(D, axis=0), axis=2) / edge).max(axis=1)


def displacement_p99(D: np.ndarray, edge: np.ndarray) -> tuple[np.ndarray, float]:
    """(per-frame p99, p99 pooled over frames) of |D_i| / e_i for (T, V, 3) D; the table
    reports the worst frame's p99 and the pooled one."""
    ratio = np.linalg.norm(D, axis=2) / edge
    return np.percentile(ratio, 99, axis=1), float(np.percentile(ratio, 99))


def radius_gain_creases(points: np.ndarray, plain: np.ndarray, ring: np.ndarray,
                        k0: int) -> tuple[float, np.ndarray, np.ndarray]:
    """Crease-ring ratio of a tube along x: (|s_k0| / max(|s_k0−1|, |s_k0+1|), g, s).

    ``ring`` (V,) gives each vertex's ring index (-1: not on a ring, e.g. cap centres). The
    radius gain g_k = mean over ring k of the distance from the x axis, corrected over plain;
    s_k = g_{k+1} − 2 g_k + g_{k−1} is its second difference (s is NaN on the first and last
    ring). A kink in the correction at ring k0 makes |s_k0| stand out from its neighbours; a
    smooth gain gives a ratio near 1. NaN when the gain has no curvature at all (|s| < 1e-9).
    """
    rings = ring.max() + 1
    valid = ring >= 0

    def mean_radius(p: np.ndarray) -> np.ndarray:
        r = np.hypot(p[valid, 1], p[valid, 2])
        return np.bincount(ring[valid], r, rings) / np.bincount(ring[valid], minlength=rings)

    g = mean_radius(points) / mean_radius(plain)
    s = np.full(rings, np.nan)
    s[1:-1] = g[2:] - 2 * g[1:-1] + g[:-2]
    neighbours = max(abs(s[k0 - 1]), abs(s[k0 + 1]))
    if np.nanmax(np.abs(s)) < 1e-9:
        return float("nan"), g, s
    return float(abs(s[k0]) / max(neighbours, 1e-12)), g, s


def angle_degrees(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-row angle between vectors a and b in degrees (robust atan2 form)."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.einsum("...i,...i->...", a, b)
    return np.degrees(np.arctan2(cross, dot))


def one_ring_matrix(tris: np.ndarray, num_vertices: int) -> sparse.csr_matrix:
    """(F, V) 0/1 matrix: vertex v is in face f's 1-ring (a vertex of a face sharing a vertex
    with f, f's own included)."""
    f = len(tris)
    incidence = sparse.csr_matrix((np.ones(3 * f), (np.repeat(np.arange(f), 3), tris.ravel())),
                                  shape=(f, num_vertices))
    ring = (incidence @ incidence.T @ incidence).tocsr()
    ring.data[:] = 1.0
    return ring


def inverted_faces(rest: np.ndarray, points: np.ndarray, tris: np.ndarray,
                   ring: sparse.csr_matrix) -> np.ndarray:
    """Faces (triangles) flipped against their neighbourhood's rigid motion, per frame.

    For each triangle f, R_f is the Kabsch rotation best taking the rest positions of f's 1-ring
    (``ring`` row f) to their deformed positions (both centred on their means); f is inverted
    when n_def · (R_f n_rest) < 0. ``points`` (T, V, 3); returns (T, F) bool.
    """
    size = np.asarray(ring.sum(axis=1))
    rest_mean = ring @ rest / size
    n_rest = triangle_normals(rest, tris)
    out = np.zeros((len(points), len(tris)), bool)
    for t, p in enumerate(points):
        # H_f = Σ_v (rest_v − c_rest)(p_v − c_def)ᵀ = Σ_v rest_v p_vᵀ − size · c_rest c_defᵀ
        # (coordinates are centred on the mesh first to keep the cancellation small).
        r0, p0 = rest - rest.mean(axis=0), p - p.mean(axis=0)
        outer = (r0[:, :, None] * p0[:, None, :]).reshape(-1, 9)
        r_mean = rest_mean - rest.mean(axis=0)
        p_mean = ring @ p0 / size
        H = (ring @ outer).reshape(-1, 3, 3) - size[:, :, None] * (
            r_mean[:, :, None] * p_mean[:, None, :])
        U, _, Vt = np.linalg.svd(H)
        V, Ut = np.transpose(Vt, (0, 2, 1)), np.transpose(U, (0, 2, 1))
        d = np.sign(np.linalg.det(V @ Ut))
        d[d == 0] = 1.0
        # R = V diag(1, 1, d) Uᵀ maps rest offsets onto deformed offsets.
        fix = np.ones((len(tris), 3))
        fix[:, 2] = d
        R = V @ (fix[:, :, None] * Ut)
        rotated = np.einsum("fij,fj->fi", R, n_rest)
        out[t] = np.einsum("fi,fi->f", triangle_normals(p, tris), rotated) < 0
    return out


def _intervals(proj: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Möller's interval of a triangle on the intersection line of two planes.

    ``proj`` (N, 3): the triangle's vertices projected on the line; ``dist`` (N, 3): their
    signed distances to the other triangle's plane, not all of one sign. Returns the sorted
    interval (lo, hi) and a mask of coplanar cases (all distances zero).
    """
    d0, d1, d2 = dist.T
    lone = np.where(d0 * d1 > 0, 2,
                    np.where(d0 * d2 > 0, 1,
                             np.where((d1 * d2 > 0) | (d0 != 0), 0,
                                      np.where(d1 != 0, 1, 2))))
    coplanar = (d0 == 0) & (d1 == 0) & (d2 == 0)
    rows = np.arange(len(proj))
    ends = []
    for step in (1, 2):
        other = (lone + step) % 3
        dl, do = dist[rows, lone], dist[rows, other]
        denom = dl - do
        safe = np.where(denom == 0, 1.0, denom)  # only separated or coplanar pairs have 0 here
        ends.append(proj[rows, lone] + (proj[rows, other] - proj[rows, lone]) * dl / safe)
    return np.minimum(*ends), np.maximum(*ends), coplanar


def _segments_cross_2d(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Proper crossing of 2D segments pq and rs (strict, touching does not count)."""
    def orient(a, b, c):
        return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    return (orient(p, q, r) * orient(p, q, s) < 0) & (orient(r, s, p) * orient(r, s, q) < 0)


def _inside_2d(point: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Strictly inside a 2D triangle (either orientation)."""
    signs = []
    for k in range(3):
        a, b = tri[:, k], tri[:, (k + 1) % 3]
        signs.append((b[:, 0] - a[:, 0]) * (point[:, 1] - a[:, 1])
                     - (b[:, 1] - a[:, 1]) * (point[:, 0] - a[:, 0]))
    s = np.stack(signs, axis=1)
    return (s > 0).all(axis=1) | (s < 0).all(axis=1)


def _coplanar_intersect(V: np.ndarray, U: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Two coplanar triangles overlap: an edge pair crosses or a vertex lies inside the other."""
    axis = np.argmax(np.abs(normal), axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]
    rows = np.arange(len(V))[:, None, None]
    v2 = V[rows, np.arange(3)[None, :, None], keep[:, None, :]]
    u2 = U[rows, np.arange(3)[None, :, None], keep[:, None, :]]
    hit = _inside_2d(v2[:, 0], u2) | _inside_2d(u2[:, 0], v2)
    for i in range(3):
        for j in range(3):
            hit |= _segments_cross_2d(v2[:, i], v2[:, (i + 1) % 3], u2[:, j], u2[:, (j + 1) % 3])
    return hit


def triangles_intersect(V: np.ndarray, U: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Exact-predicate-style triangle–triangle intersection test, Möller (1997), vectorised.

    ``V``, ``U`` (N, 3, 3): N triangle pairs. Signed distances smaller than ``eps`` times the
    triangle's size are snapped to zero (Möller's epsilon); interval overlap is strict, so
    pairs that only touch do not count.
    """
    def plane_dist(T, P):
        n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
        d = np.einsum("nij,nj->ni", P - T[:, :1], n)
        scale = np.linalg.norm(n, axis=1, keepdims=True) * np.abs(P - T[:, :1]).max(axis=(1, 2))[
            :, None]
        return np.where(np.abs(d) <= eps * scale, 0.0, d), n

    du, n1 = plane_dist(V, U)
    dv, n2 = plane_dist(U, V)
    separated = ((du > 0).all(1) | (du < 0).all(1)) | ((dv > 0).all(1) | (dv < 0).all(1))
    line = np.cross(n1, n2)
    axis = np.argmax(np.abs(line), axis=1)
    rows = np.arange(len(V))
    pv, pu = V[rows, :, axis], U[rows, :, axis]
    lo1, hi1, coplanar = _intervals(pv, dv)
    lo2, hi2, _ = _intervals(pu, du)
    hit = ~separated & (np.maximum(lo1, lo2) < np.minimum(hi1, hi2))
    coplanar &= ~separated
    if coplanar.any():
        hit[coplanar] = _coplanar_intersect(V[coplanar], U[coplanar], n1[coplanar])
    return hit


def candidate_pairs(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Triangle pairs whose bounding spheres (centroid, farthest corner) overlap and that share
    no vertex: the broadphase of :func:`self_intersections`.

    Triangles are grouped by radius in powers of two and each pair of groups is searched with
    k-d trees on the centroids at that pair's largest reach, so a few big triangles do not
    widen the search for all the small ones.
    """
    corners = points[tris]
    centre = corners.mean(axis=1)
    radius = np.linalg.norm(corners - centre[:, None], axis=2).max(axis=1)
    group = np.floor(np.log2(np.maximum(radius, 1e-300) / max(radius.max(), 1e-300)))
    group = np.maximum(group, -8).astype(int)
    members = [np.flatnonzero(group == g) for g in np.unique(group)]
    trees = [cKDTree(centre[m]) for m in members]
    reach = [radius[m].max() for m in members]
    found = []
    for a in range(len(members)):
        pairs = trees[a].query_pairs(2 * reach[a], output_type="ndarray")
        found.append(members[a][pairs])
        for b in range(a + 1, len(members)):
            near = trees[a].sparse_distance_matrix(trees[b], reach[a] + reach[b],
                                                   output_type="ndarray")
            found.append(np.stack([members[a][near["i"]], members[b][near["j"]]], axis=1))
    pairs = np.concatenate(found).reshape(-1, 2)
    i, j = pairs[:, 0].copy(), pairs[:, 1].copy()
    gap = centre[i] - centre[j]
    close = np.einsum("ij,ij->i", gap, gap) <= (radius[i] + radius[j]) ** 2
    i, j = i[close], j[close]
    shared = (tris[i][:, :, None] == tris[j][:, None, :]).any(axis=(1, 2))
    return np.stack([i[~shared], j[~shared]], axis=1)


def self_intersections(points: np.ndarray, tris: np.ndarray) -> int:
    """Number of triangle pairs that share no (welded) vertex and intersect."""
    pairs = candidate_pairs(points, tris)
    if len(pairs) == 0:
        return 0
    return int(triangles_intersect(points[tris[pairs[:, 0]]], points[tris[pairs[:, 1]]]).sum())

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

Only numpy and scipy, and for the per-frame passes the compiled loops of
:mod:`volskin_cli._kernels`; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from volskin_cli import _kernels
from volskin_cli.vectors import cross_rows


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
    if len(key) and int(key.max()) < 2**61:
        # One plain sort of (key, direction) codes; each key's run splits into its two
        # directions, and the net use is their difference.
        code = np.sort(key * 2 + (a < b))
        key, forward = code >> 1, (code & 1).astype(np.int64)
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        unique = key[starts]
        net = 2 * np.add.reduceat(forward, starts) - np.diff(np.r_[starts, len(key)])
    else:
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


def _pair_fans(tris: np.ndarray, bins: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Greedily pair consecutive triangles ``(a, b, c), (a, c, d)`` of one bin into units.

    Returns the units (U, 4) as ``(a, b, c, d)``, with ``d = a`` for a lone triangle, and the
    positions (U, 2) of their two triangles in ``tris`` (-1 for a lone unit's second).
    """
    n = len(tris)
    pairable = np.zeros(n, bool)
    if n > 1:
        pairable[:-1] = ((bins[1:] == bins[:-1]) & (tris[1:, 0] == tris[:-1, 0])
                         & (tris[1:, 1] == tris[:-1, 2]))
    # In a run of pairable positions s, s + 1, ... the greedy choice pairs s, s + 2, ...
    index = np.arange(n)
    previous = np.zeros(n, bool)
    previous[1:] = pairable[:-1]
    run_start = np.maximum.accumulate(np.where(pairable & ~previous, index, 0)) if n else index
    first = pairable & ((index - run_start) % 2 == 0)
    second = np.zeros(n, bool)
    second[1:] = first[:-1]
    head = np.flatnonzero(~second)
    paired = first[head]
    units = np.concatenate([tris[head], tris[head, :1]], axis=1)
    units[paired, 3] = tris[head[paired] + 1, 2]
    slots = np.stack([head, np.where(paired, head + 1, -1)], axis=1)
    return units, slots


def _runs(sorted_bins: np.ndarray, offset: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The distinct values of a sorted array and where each of their runs starts (+ offset)."""
    if len(sorted_bins) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    starts = np.flatnonzero(np.r_[True, sorted_bins[1:] != sorted_bins[:-1]])
    return sorted_bins[starts].astype(np.int64), starts.astype(np.int64) + offset


_NO_NORMALS = np.empty((3, 0))
_NO_CUBICS = np.empty((4, 0))
_NO_LABELS = np.empty(0, np.int64)


def unsigned(indices: np.ndarray) -> np.ndarray:
    """The same non-negative indices seen as unsigned integers, without a copy: a compiled
    loop indexing with them skips the check for negative (from the end) indices, which
    costs as much as the loop's arithmetic. The view is read-only whatever the array is, as
    numba compiles a loop once per read-only flag too."""
    view = indices.view(np.dtype(f"u{indices.dtype.itemsize}"))
    view.flags.writeable = False
    return view


def sparse_rows(matrix: sp.csr_matrix, x: np.ndarray, out: np.ndarray | None = None
                ) -> np.ndarray:
    """``matrix @ x[k]`` for the three rows of ``x`` (3, n), into ``out`` (3, m) or a new array:
    one compiled loop over the matrix, bit for bit scipy's product. The rows go to the loop
    one by one, contiguous (a strided row, of a transposed ``x``, as a copy), so views and
    whole arrays share one compiled signature, the one the neighbour blends use too."""
    if matrix.format != "csr":  # the kernel reads indptr as rows: a CSC matrix would give Aᵀx
        raise TypeError(f"sparse_rows needs a CSR matrix, not {matrix.format}")
    if out is None:
        out = np.empty((3, matrix.shape[0]))
    _kernels.csr_rows(unsigned(matrix.indptr), unsigned(matrix.indices), matrix.data,
                      *map(np.ascontiguousarray, x), *out)
    return out


def blend_with_neighbours(matrix: sp.csr_matrix, x: np.ndarray, passes: int) -> np.ndarray:
    """``x ← ½ x + ½ matrix @ x``, ``passes`` times, for each row of ``x`` ((k, n) or (n,)),
    into a new array, bit for bit the numpy form: one compiled sweep of the matrix per pass
    (for all three rows of a field) or per pass and row."""
    if matrix.format != "csr":  # the kernel reads indptr as rows: a CSC matrix would give Aᵀx
        raise TypeError(f"blend_with_neighbours needs a CSR matrix, not {matrix.format}")
    out = np.array(x, np.float64, ndmin=2, order="C")
    _kernels.csr_blends(unsigned(matrix.indptr), unsigned(matrix.indices), matrix.data, out,
                        passes, np.empty_like(out))
    return out.reshape(np.shape(x))


@dataclass(frozen=True, eq=False)
class CappedVolumes:
    """Capped volumes of R triangle patches of one mesh, and their gradients.

    Built once from topology (:meth:`build`). The geometry is a list of *units*: two
    consecutive fan triangles ``(a, b, c), (a, c, d)`` of one region, or a lone triangle
    ``(a, b, c, a)``; the caps are lone units whose third corner is a cap centre. A unit's
    doubled area normals are ``n1 = (b − a) × (c − a)``, ``n2 = (c − a) × (d − a)`` and their
    sum ``N = (c − a) × (d − b)``, and its volume share is ``(a − o) · N / 6`` (``o`` the points'
    mean, so volumes stay accurate far from the world origin): a quad costs one cross product
    for its volume instead of two. Triangles of no region are kept (bin R) so that a pass
    yields every input triangle's normal.

    Each patch's capped surface is closed, so ``∂V_r/∂p_v = 1/6 Σ n_t`` over the triangles of
    r around v (cap centres hand their share on to the vertices they average). For an
    *interior* vertex, whose triangles are all in one region and which is on no boundary, that
    is the vertex's whole normal sum ``S_v / 6``, which the solver needs anyway; only the few
    *border* entries (region, vertex) need their own sparse sums.

    Attributes
    ----------
    num_regions, num_points : int
    cap_centres : (C, V) sparse float64, each row the mean of one boundary component
    units : (4, U) intp, corners into ``[points; cap_centres @ points]``: input units sorted
        by bin, then cap units sorted by region
    num_input_units : int
    unit_triangles : (2, Ui) int64, input triangle of each input unit's n1 and n2 (-1: none)
    vertex_sums : (V, 3U) sparse, normals buffer ``[N | n1 | n2]`` to vertex normal sums
    vertex_region : (V,) int64, region of an interior vertex, ``num_regions`` otherwise
    border_region, border_vertex : (B,) int64, border entries sorted vertex-major
    border_direct : (B, 3U) sparse, border entry ← normals of its own triangles and caps
    cap_pairs : (K, 3U) sparse, (cap, region) ← its cap triangles' normals
    cap_handoff : (B, K) sparse, border entry ← ``1/|cap|`` of each cap it is a member of
    entry_region, entry_vertex : (N,) int64, every entry: the interior vertices' in vertex
        order, then the border entries
    border_pair_a, border_pair_b, border_pair_key : border entries sharing a vertex (every
        ordered pair) and ``region_a * R + region_b``
    border_runs : (distinct border vertices, where each one's entries start)
    input_bins, cap_bins : (bins present, where their units start in ``units``) in each part
    """

    num_regions: int
    num_points: int
    cap_centres: sp.csr_matrix
    units: np.ndarray
    num_input_units: int
    unit_triangles: np.ndarray
    vertex_sums: sp.csr_matrix
    vertex_region: np.ndarray
    border_region: np.ndarray
    border_vertex: np.ndarray
    border_direct: sp.csr_matrix
    cap_pairs: sp.csr_matrix
    cap_handoff: sp.csr_matrix
    entry_region: np.ndarray
    entry_vertex: np.ndarray
    border_pair_a: np.ndarray
    border_pair_b: np.ndarray
    border_pair_key: np.ndarray
    border_runs: tuple
    input_bins: tuple
    cap_bins: tuple

    @classmethod
    def build(cls, triangles: np.ndarray, triangle_region: np.ndarray, num_regions: int,
              num_points: int) -> CappedVolumes:
        """Cap every region's patch (method.md §4) and build the unit and entry tables.

        Parameters
        ----------
        triangles : (T, 3) int, vertex indices in ``[0, num_points)``
        triangle_region : (T,) int, region of each triangle in ``[0, num_regions)``; triangles
            with a negative region are ignored
        """
        n_pts, n_reg = num_points, num_regions
        all_input = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        input_region = np.asarray(triangle_region, dtype=np.int64)
        keep = input_region >= 0
        edge_region, start, end = _boundary_edges(all_input[keep], input_region[keep], n_pts)

        # Connected components of the interface network (all regions' boundary edges together),
        # so that the two regions beside an interface edge fan it to the same centre.
        node_key, node = np.unique(np.concatenate([start, end]), return_inverse=True)
        n_edges = len(start)
        graph = sp.csr_matrix((np.ones(n_edges), (node[:n_edges], node[n_edges:])),
                              shape=(len(node_key), len(node_key)))
        n_caps, component = connected_components(graph, directed=False)
        size = np.bincount(component, minlength=n_caps).astype(np.float64)
        cap_centres = sp.csr_matrix((1.0 / size[component], (component, node_key)),
                                    shape=(n_caps, n_pts))

        bins = np.where(keep, input_region, n_reg)
        order = np.argsort(bins, kind="stable")
        in_units, in_slots = _pair_fans(all_input[order], bins[order])
        in_bins = bins[order][in_slots[:, 0]]
        unit_triangles = np.where(in_slots >= 0, order[np.maximum(in_slots, 0)], -1).T
        cap_order = np.argsort(edge_region, kind="stable")
        cap_edge_comp = component[node[:n_edges]]
        cap_units = np.stack([end, start, n_pts + cap_edge_comp, end], axis=1)[cap_order]
        cap_bins = edge_region[cap_order]
        units = np.ascontiguousarray(np.concatenate([in_units, cap_units]).T, dtype=np.intp)
        n_in, n_units = len(in_units), len(in_units) + len(cap_units)
        unit = np.arange(n_units)
        # Column of each corner's normal in the buffer [N | n1 | n2]: a and c lie on both
        # triangles of a unit, b only on the first, d only on the second.
        corner_column = np.stack([unit, n_units + unit, unit, 2 * n_units + unit])
        paired = np.r_[unit_triangles[1] >= 0, np.zeros(len(cap_units), bool)]
        use = np.stack([np.ones(n_units, bool)] * 3 + [paired])  # (4, U) real corners
        use[:, n_in:] = False

        rows, cols = units[use], corner_column[use]
        vertex_sums = sp.csr_matrix((np.ones(len(rows)), (rows, cols)),
                                    shape=(n_pts, 3 * n_units))
        # Interior vertices: every incident input triangle in one region, on no boundary.
        corner_bin = np.repeat(bins, 3).astype(np.float64)
        corner_vertex = all_input.ravel()
        count = np.bincount(corner_vertex, minlength=n_pts)
        total = np.bincount(corner_vertex, weights=corner_bin, minlength=n_pts)
        squares = np.bincount(corner_vertex, weights=corner_bin**2, minlength=n_pts)
        on_boundary = np.zeros(n_pts, bool)
        on_boundary[node_key] = True
        interior = (count > 0) & (total * total == squares * count) & ~on_boundary
        region = np.divide(total, count, out=np.full(n_pts, float(n_reg)), where=count > 0)
        interior &= region < n_reg
        vertex_region = np.where(interior, np.rint(region), n_reg).astype(np.int64)

        # Border entries: the rest of the (region, vertex) pairs with a possible gradient.
        unit_bin = np.r_[in_bins, cap_bins]
        rim = use.copy()
        rim[:2, n_in:] = True  # a cap unit's rim corners a, b (its c is the cap centre)
        direct_vertex, direct_column = units[rim], corner_column[rim]
        direct_region = np.broadcast_to(unit_bin, units.shape)[rim]
        border = (direct_region < n_reg) & ~interior[direct_vertex]
        direct_vertex, direct_column = direct_vertex[border], direct_column[border]
        direct_region = direct_region[border]
        pair_key, pair_of_cap = np.unique(cap_edge_comp[cap_order] * (n_reg + 1) + cap_bins,
                                          return_inverse=True)
        pair_comp, pair_region = pair_key // (n_reg + 1), pair_key % (n_reg + 1)
        by_component = np.argsort(component, kind="stable")
        component_start = np.cumsum(size).astype(np.int64) - size.astype(np.int64)
        member_count = size[pair_comp].astype(np.int64)
        offset = np.arange(member_count.sum()) - np.repeat(
            np.cumsum(member_count) - member_count, member_count)
        member_node = by_component[np.repeat(component_start[pair_comp], member_count) + offset]
        member_pair = np.repeat(np.arange(len(pair_key)), member_count)
        member_vertex = node_key[member_node]
        member_region = pair_region[member_pair]
        stride = max(n_reg, 1)
        key = np.concatenate([direct_vertex * stride + direct_region,
                              member_vertex * stride + member_region])
        border_key, border_of = np.unique(key, return_inverse=True)
        n_direct = len(direct_vertex)
        n_border = len(border_key)
        border_direct = sp.csr_matrix(
            (np.ones(n_direct), (border_of[:n_direct], direct_column)),
            shape=(n_border, 3 * n_units))
        cap_pairs = sp.csr_matrix(
            (np.ones(len(cap_units)), (pair_of_cap, n_in + np.arange(len(cap_units)))),
            shape=(len(pair_key), 3 * n_units))
        cap_handoff = sp.csr_matrix(
            (1.0 / size[pair_comp[member_pair]], (border_of[n_direct:], member_pair)),
            shape=(n_border, len(pair_key)))
        border_region, border_vertex = border_key % stride, border_key // stride
        # Border entries that share a vertex, for the Jacobian's cross terms.
        first = np.r_[True, border_vertex[1:] != border_vertex[:-1]][:n_border]
        run = np.cumsum(first) - 1
        run_start = np.flatnonzero(first)
        run_length = np.diff(np.r_[run_start, n_border])
        length = run_length[run]
        pair_a = np.repeat(np.arange(n_border), length)
        pair_b = np.repeat(run_start[run], length) + (
            np.arange(length.sum()) - np.repeat(np.cumsum(length) - length, length))
        inside = np.flatnonzero(vertex_region < n_reg)
        return cls(n_reg, n_pts, cap_centres, units, n_in, unit_triangles, vertex_sums,
                   vertex_region, border_region, border_vertex, border_direct, cap_pairs,
                   cap_handoff, np.r_[vertex_region[inside], border_region],
                   np.r_[inside, border_vertex], pair_a, pair_b,
                   border_region[pair_a] * stride + border_region[pair_b],
                   (border_vertex[run_start], run_start), _runs(in_bins),
                   _runs(cap_bins, n_in))

    @property
    def num_units(self) -> int:
        return self.units.shape[1]

    def extend(self, centred: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write the cap centres of ``centred`` (3, V) after it in ``out`` (3, V + C)."""
        sparse_rows(self.cap_centres, centred, out[:, self.num_points:])
        return out

    def pass_volumes(self, ext: np.ndarray, normals: np.ndarray | None = None,
                     groups: tuple[np.ndarray, int] | None = None):
        """(R,) volumes at the centred, extended points ``ext`` (3, V + C).

        With ``normals`` (3, 3U) it also receives every unit's ``[N | n1 | n2]``. One compiled
        loop over the units (:func:`volskin_cli._kernels.unit_pass`). With ``groups``, a label
        in ``[0, count)`` for every input unit, it also returns the uncapped volume of each
        group of input units (a closed piece of the mesh needs no caps).
        """
        det = np.empty(self.num_units)
        labels, count = self._checked(groups) if groups is not None else (_NO_LABELS, 0)
        held = np.zeros(count)
        _kernels.unit_pass(ext, unsigned(self.units), det,
                           _NO_NORMALS if normals is None else normals, normals is not None,
                           unsigned(labels), held)
        vols = np.zeros(self.num_regions + 1)
        for (present, starts), hi in ((self.input_bins, self.num_input_units),
                                      (self.cap_bins, self.num_units)):
            _kernels.bin_sums(det, present, starts, hi, vols)
        vols = vols[:self.num_regions] / 6.0
        if groups is None:
            return vols
        return vols, held / 6.0

    def _checked(self, groups: tuple[np.ndarray, int]) -> tuple[np.ndarray, int]:
        """``groups`` refused unless every label is an input unit's and in ``[0, count)``: the
        compiled loops that sum by label read and write no bounds."""
        labels, count = groups
        if len(labels) > self.num_input_units:
            raise ValueError(f"groups: {len(labels)} labels for {self.num_input_units} units")
        if len(labels) and not (labels.min() >= 0 and labels.max() < count):
            raise ValueError(f"groups: labels outside [0, {count})")
        return labels, count

    def cubics(self, ext: np.ndarray, field: np.ndarray,
               groups: tuple[np.ndarray, int] | None = None) -> np.ndarray:
        """(4, R): each region's volume at ``ext + λ field`` is ``Σ_k out[k] λ^k`` (both (3, V + C),
        centred and extended; V is trilinear, so a step along a fixed field is cubic). With
        ``groups`` (:meth:`pass_volumes`) the uncapped cubics of the groups instead (4, count)."""
        if groups is not None:
            labels, count = self._checked(groups)
            out = np.zeros((4, count))
            if not len(labels):
                return out
            _kernels.unit_cubic(ext, field, unsigned(self.units), _NO_CUBICS, unsigned(labels),
                                out)
            return out / 6.0
        coef = np.empty((4, self.num_units))
        _kernels.unit_cubic(ext, field, unsigned(self.units), coef, unsigned(_NO_LABELS),
                            _NO_CUBICS)
        out = np.zeros((4, self.num_regions + 1))
        for k in range(4):
            for (present, starts), hi in ((self.input_bins, self.num_input_units),
                                          (self.cap_bins, self.num_units)):
                _kernels.bin_sums(coef[k], present, starts, hi, out[k])
        return out[:, :self.num_regions] / 6.0

    def centred(self, points: np.ndarray) -> np.ndarray:
        """(3, V + C) extended points centred on the points' mean, ready for a pass."""
        p = np.asarray(points, dtype=np.float64)
        ext = np.empty((3, self.num_points + self.cap_centres.shape[0]))
        if len(p):
            np.subtract(p.T, p.mean(axis=0)[:, None], out=ext[:, :self.num_points])
        return self.extend(ext[:, :self.num_points], ext)

    def volumes(self, points: np.ndarray) -> np.ndarray:
        """(R,) float64: each region's capped volume at ``points`` (V, 3)."""
        return self.pass_volumes(self.centred(points))

    def volumes_and_normals(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Volumes (R,) at ``points`` (V, 3) and the normals buffer ``[N | n1 | n2]`` (3, 3U)."""
        normals = np.empty((3, 3 * self.num_units))
        return self.pass_volumes(self.centred(points), normals), normals

    def flipped_triangles(self, before: np.ndarray, after: np.ndarray) -> np.ndarray:
        """Input triangles whose normal turned by more than 90° between two normals buffers."""
        n_units, n_in = self.num_units, self.num_input_units
        out = []
        for slot, start in enumerate((n_units, 2 * n_units)):
            out.append(self.unit_triangles[slot][_kernels.turned_over(before, after, start,
                                                                      start + n_in)])
        return np.concatenate(out)

    def normal_sums(self, normals: np.ndarray) -> np.ndarray:
        """(3, V): every vertex's sum of its input triangles' doubled area normals."""
        return sparse_rows(self.vertex_sums, normals)

    def border_gradients(self, normals: np.ndarray) -> np.ndarray:
        """(3, B): ``∂V_r/∂p_v`` at the border entries."""
        direct = sparse_rows(self.border_direct, normals)
        return (direct + sparse_rows(self.cap_handoff, sparse_rows(self.cap_pairs, normals))) / 6.0

    def gradients(self, normals: np.ndarray) -> np.ndarray:
        """(N, 3) float64 entry gradients from a normals buffer."""
        inside = self.vertex_region < self.num_regions
        interior = self.normal_sums(normals)[:, inside] / 6.0
        return np.concatenate([interior, self.border_gradients(normals)], axis=1).T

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

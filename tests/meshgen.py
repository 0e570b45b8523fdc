"""Closed test meshes with closed-form volumes, bone weights, a tiny LBS and slow references.

Everything here is written independently of ``volskin_cli`` (plain loops, dicts) so tests can
compare the library against it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PolyMesh:
    """Polygons in USD layout plus (optional) skinning data in skeleton space."""

    points: np.ndarray
    counts: np.ndarray
    indices: np.ndarray
    joint_indices: np.ndarray | None = None
    joint_weights: np.ndarray | None = None
    joint_names: tuple[str, ...] = ()
    bind_xforms: np.ndarray | None = None
    parents: np.ndarray | None = None

    def polygons(self) -> list[list[int]]:
        out, o = [], 0
        for n in self.counts:
            out.append([int(i) for i in self.indices[o:o + n]])
            o += n
        return out

    def prepare_args(self) -> dict:
        return dict(bind_points=self.points, face_vertex_counts=self.counts,
                    face_vertex_indices=self.indices, joint_indices=self.joint_indices,
                    joint_weights=self.joint_weights, joint_names=self.joint_names,
                    joint_bind_xforms=self.bind_xforms, joint_parents=self.parents)


def _mesh(points, polygons, **kw) -> PolyMesh:
    return PolyMesh(np.asarray(points, dtype=np.float64),
                    np.array([len(p) for p in polygons], dtype=np.int64),
                    np.array([i for p in polygons for i in p], dtype=np.int64), **kw)


def box(size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)) -> PolyMesh:
    """An axis-aligned box as 6 outward quads; volume ``prod(size)``."""
    sx, sy, sz = size
    pts = [(x * sx, y * sy, z * sz) for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    pts = np.array(pts) + np.asarray(origin)
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    return _mesh(pts, quads)


def tetrahedron(points) -> PolyMesh:
    """Four points (positively oriented: ``det[b-a, c-a, d-a] > 0``) as an outward tetrahedron."""
    return _mesh(points, [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])


def uv_sphere(n_lat: int, n_lon: int, radius: float = 1.0) -> PolyMesh:
    """Poles, ``n_lat - 1`` rings of ``n_lon`` points; planar quads and pole triangles."""
    theta = np.pi * np.arange(1, n_lat) / n_lat
    phi = 2 * np.pi * np.arange(n_lon) / n_lon
    ring = [(radius * np.sin(t) * np.cos(p), radius * np.sin(t) * np.sin(p), radius * np.cos(t))
            for t in theta for p in phi]
    pts = [(0.0, 0.0, radius)] + ring + [(0.0, 0.0, -radius)]
    south = len(pts) - 1

    def v(i, j):
        return 1 + i * n_lon + j % n_lon

    polys = [[0, v(0, j), v(0, j + 1)] for j in range(n_lon)]
    for i in range(n_lat - 2):
        polys += [[v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)] for j in range(n_lon)]
    polys += [[south, v(n_lat - 2, j + 1), v(n_lat - 2, j)] for j in range(n_lon)]
    return _mesh(pts, polys)


def uv_sphere_volume(n_lat: int, n_lon: int, radius: float = 1.0) -> float:
    """Exact volume of :func:`uv_sphere`: a stack of regular n-gon frustums and two pyramids."""
    theta = np.pi * np.arange(n_lat + 1) / n_lat
    z = radius * np.cos(theta)
    area = 0.5 * n_lon * (radius * np.sin(theta)) ** 2 * np.sin(2 * np.pi / n_lon)
    h = z[:-1] - z[1:]
    return float(np.sum(h / 3 * (area[:-1] + area[1:] + np.sqrt(area[:-1] * area[1:]))))


def smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def cylinder(n_seg: int, n_rings: int, *, radius: float = 1.0, length: float = 4.0,
             n_joints: int = 2, blend: float = 0.5, seam: bool = False, grade: float = 0.0,
             jitter: float = 0.0, rng: np.random.Generator | None = None) -> PolyMesh:
    """A capped tube along +y from 0 to ``length``, skinned to a chain of joints along its axis.

    Joint j sits at ``y = j * length / n_joints`` and dominates ``[j, j + 1) * length / n_joints``;
    weights blend with a smoothstep over ``blend`` around each inner joint (``blend = 0``: hard
    skinning, one influence per point). ``seam`` duplicates the first column of points (a UV
    seam). ``jitter`` perturbs ring radii randomly (still closed). ``grade`` in [0, 1) spaces
    the rings unevenly (denser near the ends, sparser in the middle; the middle ring stays).
    """
    rng = rng or np.random.default_rng(0)
    cols = n_seg + 1 if seam else n_seg
    phi = 2 * np.pi * np.arange(cols) / n_seg
    u = np.arange(n_rings + 1) / n_rings
    y = length * (u - grade * np.sin(2 * np.pi * u) / (2 * np.pi))
    r = radius * (1 + jitter * rng.uniform(-1, 1, size=(n_rings + 1, n_seg)))
    if seam:
        r = np.concatenate([r, r[:, :1]], axis=1)
    pts = [(r[i, j] * np.cos(phi[j]), y[i], -r[i, j] * np.sin(phi[j]))
           for i in range(n_rings + 1) for j in range(cols)]
    bottom, top = len(pts), len(pts) + 1
    pts += [(0.0, 0.0, 0.0), (0.0, length, 0.0)]

    def v(i, j):
        if seam:
            return i * cols + j  # column n_seg is the duplicate of column 0
        return i * cols + j % n_seg

    polys = []
    for i in range(n_rings):
        polys += [[v(i, j), v(i, j + 1), v(i + 1, j + 1), v(i + 1, j)] for j in range(n_seg)]
    polys += [[bottom, v(0, j + 1), v(0, j)] for j in range(n_seg)]
    polys += [[top, v(n_rings, j), v(n_rings, j + 1)] for j in range(n_seg)]
    pts = np.array(pts)

    seg = length / n_joints
    yy = pts[:, 1]
    lower = np.clip(np.floor(yy / seg), 0, n_joints - 1).astype(int)
    idx = np.stack([lower, np.minimum(lower + 1, n_joints - 1)], axis=1)
    w = np.zeros((len(pts), 2))
    w[:, 0] = 1.0
    if blend > 0:
        for j in range(1, n_joints):
            s = smoothstep((yy - (j * seg - blend / 2)) / blend)
            near = np.abs(yy - j * seg) < blend / 2
            idx[near] = [j - 1, j]
            w[near] = np.stack([1 - s[near], s[near]], axis=1)
    binds = np.tile(np.eye(4), (n_joints, 1, 1))
    binds[:, 3, 1] = seg * np.arange(n_joints)
    names = tuple(f"j{j}" for j in range(n_joints))
    parents = np.arange(n_joints) - 1
    polys_arr = _mesh(pts, polys)
    return PolyMesh(polys_arr.points, polys_arr.counts, polys_arr.indices, idx, w, names,
                    binds, parents)


def rotation(axis, angle: float) -> np.ndarray:
    """(3, 3) row-vector rotation: ``p @ R`` rotates ``p`` by ``angle`` about ``axis``."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    column = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    return column.T


def xform(rot=None, trans=(0.0, 0.0, 0.0)) -> np.ndarray:
    m = np.eye(4)
    if rot is not None:
        m[:3, :3] = rot
    m[3, :3] = trans
    return m


def chain_skinning_xforms(bind_xforms, parents, local_rotations, root=None) -> np.ndarray:
    """(J, 4, 4) ``inverse(bind_j) @ world_j`` for joints rotating about their bind positions."""
    n = len(bind_xforms)
    world = np.zeros((n, 4, 4))
    for j in range(n):
        p = parents[j]
        offset = bind_xforms[j, 3, :3] - (bind_xforms[p, 3, :3] if p >= 0 else 0.0)
        local = xform(local_rotations[j], offset)
        world[j] = local @ (world[p] if p >= 0 else (root if root is not None else np.eye(4)))
    return np.linalg.inv(bind_xforms) @ world


def skin(points, joint_indices, joint_weights, skinning_xforms) -> np.ndarray:
    """Linear blend skinning, row-vector convention (model.py)."""
    m = skinning_xforms[joint_indices]  # (V, K, 4, 4)
    moved = np.einsum("vc,vkcd->vkd", points, m[:, :, :3, :3]) + m[:, :, 3, :3]
    return np.einsum("vk,vkd->vd", joint_weights, moved)


def fan_triangles(mesh: PolyMesh) -> list[tuple[int, int, int, int]]:
    """(face, a, b, c) per fan triangle, by plain loops."""
    out = []
    for f, poly in enumerate(mesh.polygons()):
        for i in range(1, len(poly) - 1):
            out.append((f, poly[0], poly[i], poly[i + 1]))
    return out


def _find(parent: dict[int, int], x: int) -> int:
    while parent.setdefault(x, x) != x:
        x = parent[x]
    return x


def reference_region_volumes(points, mesh: PolyMesh, face_regions, num_regions) -> np.ndarray:
    """Capped region volumes with dicts and loops (method.md §4), for closed input meshes.

    Assumes no welding is needed. A region's boundary is its net directed edge set; the boundary
    edges of all regions together form the interface network, and each edge is fanned to the
    mean of the vertices of its connected component in that network.
    """
    points = np.asarray(points, dtype=np.float64)
    vols = np.zeros(num_regions)
    boundaries: dict[int, list[tuple[int, int]]] = {}
    for r in range(num_regions):
        tris = [t[1:] for t in fan_triangles(mesh) if face_regions[t[0]] == r]
        net: dict[tuple[int, int], int] = {}
        for a, b, c in tris:
            vols[r] += np.linalg.det(np.array([points[a], points[b], points[c]])) / 6
            for u, w in ((a, b), (b, c), (c, a)):
                net[(u, w)] = net.get((u, w), 0) + 1
                net[(w, u)] = net.get((w, u), 0) - 1
        boundaries[r] = [e for e, n in net.items() if n > 0 for _ in range(n)]
    parent: dict[int, int] = {}
    for edges in boundaries.values():
        for u, w in edges:
            parent[_find(parent, u)] = _find(parent, w)
    groups: dict[int, set[int]] = {}
    for edges in boundaries.values():
        for u, w in edges:
            groups.setdefault(_find(parent, u), set()).update((u, w))
    centre = {k: points[sorted(g)].mean(axis=0) for k, g in groups.items()}
    for r, edges in boundaries.items():
        for u, w in edges:
            c = centre[_find(parent, u)]
            vols[r] += np.linalg.det(np.array([points[w], points[u], c])) / 6
    return vols

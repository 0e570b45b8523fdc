"""Independent re-implementations for tests: region volumes straight from method.md §3-§4.

Deliberately simple (Python loops, dictionaries) and sharing no code with volskin_cli, so a
bug in the product cannot hide in its own check.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np


def weld(points: np.ndarray, tolerance: float) -> np.ndarray:
    """Index of a representative for each point: points closer than ``tolerance`` coincide."""
    keys = np.round(points / tolerance).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_inverse=True)
    return first.ravel()


def _triangles(counts, indices):
    offset = 0
    for face, count in enumerate(counts):
        polygon = indices[offset:offset + count]
        offset += count
        for k in range(1, count - 1):
            yield face, (polygon[0], polygon[k], polygon[k + 1])


def _union_find():
    """``find(v)``, a root for ``v``; join two sets with ``find.parent[find(a)] = find(b)``."""
    parent: dict[int, int] = {}

    def find(v):
        while parent.setdefault(v, v) != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    find.parent = parent
    return find


def region_volumes(points: np.ndarray, counts, indices, face_regions, welded) -> dict[int, float]:
    """Capped volume of every region: its open patch closed by fanning each boundary edge to the
    mean of its connected component in the interface network (method.md §4)."""
    points = np.asarray(points, dtype=np.float64)
    position = {}
    for i, w in enumerate(welded):
        position.setdefault(int(w), points[i])
    by_region = defaultdict(list)
    for face, (a, b, c) in _triangles(counts, indices):
        region = int(face_regions[face])
        if region >= 0:
            by_region[region].append((int(welded[a]), int(welded[b]), int(welded[c])))
    boundaries = {}
    for region, triangles in by_region.items():
        directed = defaultdict(int)
        for a, b, c in triangles:
            for edge in ((a, b), (b, c), (c, a)):
                directed[edge] += 1
        boundaries[region] = [e for e, n in directed.items() for _ in range(n)
                              if directed.get((e[1], e[0]), 0) == 0]
    # The interface network: every region's boundary edges together; both regions beside an
    # edge fan it to the mean of the same connected component.
    find = _union_find()
    parent = find.parent

    for edges in boundaries.values():
        for a, b in edges:
            parent[find(a)] = find(b)
    members = defaultdict(set)
    for edges in boundaries.values():
        for a, b in edges:
            members[find(a)].update((a, b))
    centre = {root: np.mean([position[v] for v in verts], axis=0)
              for root, verts in members.items()}
    volumes = {}
    for region, triangles in by_region.items():
        total = 0.0
        for a, b, c in triangles:
            total += np.dot(position[a], np.cross(position[b], position[c]))
        for a, b in boundaries[region]:
            total += np.dot(position[b], np.cross(position[a], centre[find(a)]))
        volumes[region] = total / 6.0
    return volumes


def shell_labels(counts, indices, welded) -> np.ndarray:
    """(F,) label of every polygon's connected piece (polygons sharing a welded vertex)."""
    find = _union_find()
    parent = find.parent

    faces = []
    offset = 0
    for count in counts:
        corners = [int(welded[i]) for i in indices[offset:offset + count]]
        offset += count
        faces.append(corners)
        for v in corners[1:]:
            parent[find(v)] = find(corners[0])
    roots = {}
    return np.array([roots.setdefault(find(c[0]), len(roots)) if c else -1 for c in faces])

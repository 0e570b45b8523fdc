"""Independent re-implementations for tests: region volumes straight from method.md §3-§4.

Deliberately simple (the topology found with Python loops and dictionaries, the per-frame sums
as plain numpy) and sharing no code with volskin_cli, so a bug in the product cannot hide in its
own check.
"""

from __future__ import annotations

import functools
from collections import defaultdict
from types import SimpleNamespace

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
    plan = _volume_plan(_key(counts), _key(indices), _key(face_regions), _key(welded))
    position = points  # the plan's indices are each welded vertex's first point
    centres = np.zeros((plan.component_count, 3))
    np.add.at(centres, plan.member_component, position[plan.member_vertex])
    centres /= plan.member_count[:, None]
    a, b, c = (position[plan.triangles[:, k]] for k in range(3))
    triple = np.einsum("ij,ij->i", a, np.cross(b, c))
    e0, e1 = position[plan.edges[:, 0]], position[plan.edges[:, 1]]
    fan = np.einsum("ij,ij->i", e1, np.cross(e0, centres[plan.edge_component]))
    totals = np.zeros(len(plan.regions))
    np.add.at(totals, plan.triangle_region, triple)
    np.add.at(totals, plan.edge_region, fan)
    return {region: float(total / 6.0) for region, total in zip(plan.regions, totals)}


class _Key(bytes):
    """An array's bytes, hashable, with the array kept for the one call that needs it."""

    array: np.ndarray


def _key(values) -> _Key:
    array = np.ascontiguousarray(np.asarray(values, dtype=np.int64))
    key = _Key(array.tobytes())
    key.array = array
    return key


@functools.lru_cache(maxsize=32)
def _volume_plan(counts, indices, face_regions, welded) -> SimpleNamespace:
    """What region_volumes needs of the topology, found once with plain loops and dictionaries:
    each region's welded triangles, its boundary edges (directed edges without a reverse twin)
    and the interface component every boundary vertex belongs to."""
    counts, indices = counts.array, indices.array
    face_regions, welded = face_regions.array, welded.array
    representative = {}
    for i, w in enumerate(welded):
        representative.setdefault(int(w), i)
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
    component = {root: k for k, root in enumerate(members)}
    member_pairs = [(component[root], v) for root, verts in members.items() for v in verts]
    regions = list(by_region)
    as_index = np.vectorize(lambda w: representative[w], otypes=[np.int64])

    def rows(pairs, width):
        return np.array(pairs, np.int64).reshape(-1, width)

    return SimpleNamespace(
        regions=regions,
        triangles=as_index(rows([t for r in regions for t in by_region[r]], 3)),
        triangle_region=np.array([k for k, r in enumerate(regions) for _ in by_region[r]],
                                 np.int64),
        edges=as_index(rows([e for r in regions for e in boundaries[r]], 2)),
        edge_region=np.array([k for k, r in enumerate(regions) for _ in boundaries[r]],
                             np.int64),
        edge_component=np.array([component[find(a)] for r in regions
                                 for a, _ in boundaries[r]], np.int64),
        component_count=len(members),
        member_component=rows(member_pairs, 2)[:, 0],
        member_vertex=as_index(rows(member_pairs, 2)[:, 1]),
        member_count=np.array([len(verts) for verts in members.values()], np.float64),
    )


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

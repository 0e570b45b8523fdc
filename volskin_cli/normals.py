"""Authored normals that follow the corrected surface: pure numpy, no I/O.

The correction moves points a little along the surface's normals, which tilts the surface
where the displacement varies. Renderers shade with the written normals, so they must tilt
with it. Each skinned normal is turned by the smallest rotation that takes the vertex normal
of the skinned surface to the vertex normal of the corrected one. That keeps what the artist
authored (hard edges, custom normals): the angle between a written normal and the surface's
own normal is the same as before the correction.
"""

from __future__ import annotations

import numpy as np

from volskin_cli.volume import cross_rows


def fan_triangles(counts: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """(T, 3) int64 fan triangles ``(first, i, i + 1)`` of every polygon, in input indices."""
    counts = np.asarray(counts, np.int64)
    indices = np.asarray(indices, np.int64)
    per_face = np.maximum(counts - 2, 0)
    base = np.repeat(np.cumsum(counts) - counts, per_face)
    local = np.arange(per_face.sum()) - np.repeat(np.cumsum(per_face) - per_face, per_face)
    return np.stack([indices[base], indices[base + local + 1], indices[base + local + 2]], 1)


def vertex_normals(points: np.ndarray, triangles: np.ndarray, num_points: int) -> np.ndarray:
    """(W, 3) unit area-weighted vertex normals (zero where a vertex has no area)."""
    a, b, c = (points[triangles[:, k]] for k in range(3))
    face = cross_rows(b - a, c - a)
    sums = np.stack([np.bincount(triangles.ravel(), weights=np.repeat(face[:, k], 3),
                                 minlength=num_points) for k in range(3)], axis=1)
    length = np.sqrt(np.einsum("ij,ij->i", sums, sums))
    return sums * np.divide(1.0, length, out=np.zeros_like(length), where=length > 0)[:, None]


def rotate_between(vectors: np.ndarray, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Turn each row of ``vectors`` by the smallest rotation taking ``before`` to ``after``.

    ``before``/``after`` are (N, 3) unit vectors (rows of zeros leave the vector as it is, and
    so do opposite pairs, whose smallest rotation is not unique). Rodrigues' formula with
    ``k = before × after`` and ``c = before · after``: ``v c + k × v + k (k · v) / (1 + c)``.
    """
    k = cross_rows(before, after)
    c = np.einsum("ij,ij->i", before, after)
    ok = (np.einsum("ij,ij->i", before, before) > 0) & (np.einsum("ij,ij->i", after, after) > 0)
    ok &= c > -1.0 + 1e-9
    c = np.where(ok, c, 1.0)
    k[~ok] = 0.0
    along = np.einsum("ij,ij->i", k, vectors) / (1.0 + c)
    return vectors * c[:, None] + cross_rows(k, vectors) + k * along[:, None]

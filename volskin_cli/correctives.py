"""Compact corrective morph targets for engines that play the skin themselves (method.md §10).

An engine skins ``POSITION + Σ c_i · T_i`` with linear blend skinning, so a correction must be
expressed before skinning. Per point ``v`` and frame ``t`` the skin is the affine map
``x ↦ x · A_v + b_v`` with ``[A_v; b_v] = Σ_k w_k · M_{j_k}(t)`` (Gf row-vector form); the
pre-skinning position that lands on the corrected point ``X`` is ``q = (X − b_v) · A_v⁻¹``, and
the frame's correction is ``D_t = q − pre_t`` (``pre_t``: the pre-skinning points the engine
has without the correctives). This holds whatever skinned the bake (hybrid, dual quaternions):
the corrective carries the corrected points minus the engine's linear skin.

Points whose correction, as the engine shows it, never exceeds ``NEGLIGIBLE`` of the tolerance
get exactly zero in every target and stay out of the SVD, so the file can store the targets
sparsely and the basis is spent on the points that move. The other points' corrections over
all frames, ``D`` (T × 3V'), are compressed by a truncated SVD: K targets (scaled so
that their weights stay within [−1, 1]) and a (T, K) weight track. A truncation error that is
small per point still adds up over a surface, so each frame's K weights are then refitted
(minimum-norm Gauss–Newton) so that every shell (welded connected piece) of the shown surface
has the corrected surface's volume again. K is the smallest count whose error as the engine
shows it (float32 targets and weights, then skinned) stays within ``tolerance`` of each frame's
bounding-box diagonal. Pure numpy/scipy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

VOLUME_STEPS = 4  # Gauss–Newton steps of the per-frame volume refit
NEGLIGIBLE = 0.25  # of the tolerance: a point whose correction never exceeds it gets none


@dataclass(frozen=True)
class Part:
    """One mesh part sharing the weight track (a glTF primitive of one node).

    ``corrected`` (T, V, 3): the baked points; ``pre_skin`` (T, V, 3) or (V, 3): what the engine
    skins without correctives; ``skinning_xforms`` (T, J, 4, 4) Gf form; ``joint_indices`` and
    ``joint_weights`` (V, K): the influences the engine uses; ``triangles`` (F, 3): the
    surface whose shells keep their volume (empty: none).
    """

    corrected: np.ndarray
    pre_skin: np.ndarray
    skinning_xforms: np.ndarray
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    triangles: np.ndarray

    def shells(self) -> list[np.ndarray]:
        """The triangles of each closed connected piece (points welded where they coincide at
        rest): an open piece encloses no volume to keep."""
        triangles = np.asarray(self.triangles, np.int64).reshape(-1, 3)
        if not len(triangles):
            return []
        _, welded = np.unique(np.asarray(self.pre(0)), axis=0, return_inverse=True)
        corners = welded.ravel()[triangles]
        count = int(welded.max()) + 1
        edges = coo_matrix((np.ones(2 * len(corners)),
                            (np.r_[corners[:, 0], corners[:, 1]],
                             np.r_[corners[:, 1], corners[:, 2]])), shape=(count, count))
        _, labels = connected_components(edges, directed=False)
        face_labels = labels[corners[:, 0]]
        return [triangles[face_labels == label] for label in np.unique(face_labels)
                if _closed(corners[face_labels == label])]

    def skin(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3, 3) linear parts and (V, 3) offsets of each point's blended transform."""
        blended = np.einsum("vk,vkij->vij", np.asarray(self.joint_weights, np.float64),
                            self.skinning_xforms[frame][self.joint_indices])
        return blended[:, :3, :3], blended[:, 3, :3]

    def pre(self, frame: int) -> np.ndarray:
        pre = np.asarray(self.pre_skin, np.float64)
        return pre if pre.ndim == 2 else pre[frame]


@dataclass(frozen=True)
class Correctives:
    """K targets per part, the (T, K) weights, and the error the engine will show."""

    targets: tuple[np.ndarray, ...]  # per part (K, V, 3) float32
    rows: tuple[np.ndarray, ...]  # per part, the points the targets move (the rest are zero)
    weights: np.ndarray  # (T, K) float32
    error: float  # worst |shown − corrected| / the frame's bbox diagonal
    tolerance: float

    @property
    def count(self) -> int:
        return self.weights.shape[1]


def bind_space_corrections(part: Part) -> np.ndarray:
    """(T, V, 3) ``D_t``: per point, the baked point mapped back through the inverse of its
    linear-blend transform, minus the engine's pre-skinning point (least squares where the
    transform is singular, e.g. a point without weights)."""
    frames, count = part.corrected.shape[:2]
    result = np.empty((frames, count, 3))
    for t in range(frames):
        linear, offset = part.skin(t)
        residual = np.asarray(part.corrected[t], np.float64) - offset
        scale = np.abs(linear).max(axis=(1, 2))
        regular = np.abs(np.linalg.det(linear)) > 1e-9 * np.maximum(scale, 1e-300) ** 3
        solved = np.empty((count, 3))
        # x · A = r  <=>  Aᵀ · xᵀ = rᵀ
        solved[regular] = np.linalg.solve(np.swapaxes(linear[regular], 1, 2),
                                          residual[regular][..., None])[..., 0]
        if not regular.all():
            solved[~regular] = np.einsum("vi,vij->vj", residual[~regular],
                                         np.linalg.pinv(linear[~regular]))
        result[t] = solved - part.pre(t)
    return result


def compress(parts: list[Part], tolerance: float) -> Correctives:
    """The fewest SVD targets of the parts' stacked corrections within ``tolerance``, their
    weights refitted per frame to the corrected shells' volumes."""
    corrections = [bind_space_corrections(part) for part in parts]
    frames = len(corrections[0])
    diagonals = _diagonals(np.concatenate([part.corrected for part in parts], axis=1))
    rows = tuple(_moving_rows(part, c, diagonals, NEGLIGIBLE * tolerance)
                 for part, c in zip(parts, corrections, strict=True))
    matrix = np.concatenate([c[:, r].reshape(frames, -1)
                             for c, r in zip(corrections, rows, strict=True)], axis=1)
    u, s, vt = np.linalg.svd(matrix, full_matrices=False)
    peak = np.abs(u).max(axis=0)
    peak = np.where(peak > 0, peak, 1.0)
    weights = u / peak
    starts = np.cumsum([0, *(c.shape[1] for c in corrections)])
    kept = np.concatenate([3 * (start + r)[:, None] + np.arange(3)
                           for start, r in zip(starts[:-1], rows, strict=True)]).ravel()
    targets = np.zeros((len(s), 3 * starts[-1]), np.float32)
    targets[:, kept] = (s * peak)[:, None] * vt  # the negligible points' columns stay zero
    splits = 3 * starts[1:-1]
    shells = [part.shells() for part in parts]

    def skinned(t: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per part at frame ``t``: the engine's points with no corrective weight, and each
        point's (3, 3) linear map. They do not depend on the targets or weights, so every
        step of a frame's refit and its error share them."""
        result = []
        for part in parts:
            linear, offset = part.skin(t)
            base = part.pre(t).astype(np.float32).astype(np.float64)
            result.append((np.einsum("vi,vij->vj", base, linear) + offset, linear))
        return result

    def shown(frame: list[tuple[np.ndarray, np.ndarray]], blocks: list[np.ndarray],
              frame_weights: np.ndarray) -> list[np.ndarray]:
        """Per part: the engine's points at a frame (:func:`skinned`) with ``frame_weights``
        on ``blocks``' targets. The skin is linear in the pre-skinning points, so the weighted
        targets are summed first and skinned once, as the engine sums them before skinning."""
        return [points + np.einsum("vi,vij->vj", (frame_weights @ block).reshape(-1, 3), linear)
                for (points, linear), block in zip(frame, blocks, strict=True)]

    def refit(k: int, t: int, frame: list[tuple[np.ndarray, np.ndarray]],
              blocks: list[np.ndarray]) -> np.ndarray:
        """Frame ``t``'s weights, moved as little as possible to give every shell the
        corrected points' volume (float32, as stored)."""
        frame_weights = np.array(weights[t, :k], np.float64)
        wanted = [_volume(np.asarray(part.corrected[t], np.float64), shell)
                  for part, part_shells in zip(parts, shells, strict=True)
                  for shell in part_shells]
        for _ in range(VOLUME_STEPS if k and wanted else 0):
            rows, misses = [], []
            for points, (_, linear), block, part_shells in zip(
                    shown(frame, blocks, frame_weights), frame, blocks, shells, strict=True):
                for shell in part_shells:
                    volume, gradient = _volume_and_gradient(points, shell)
                    # A weight moves a point by its target through the point's linear map
                    # (row form, x · A), so the volume's slope by it is target · (A gradient).
                    rows.append(block @ np.einsum("vij,vj->vi", linear, gradient).ravel())
                    misses.append(volume)
            residual = np.array(wanted) - np.array(misses)
            if np.all(np.abs(residual) <= 1e-12 * np.maximum(np.abs(wanted), 1e-300)):
                break
            step, *_ = np.linalg.lstsq(np.array(rows), residual, rcond=None)
            frame_weights += step
        return frame_weights.astype(np.float32)

    # Frames with the largest corrections first: a count that misses the tolerance
    # usually misses it there, and is given up at the first frame that does.
    order = np.argsort(-np.einsum("ij,ij->i", matrix, matrix), kind="stable")

    def error(k: int, give_up_above: float | None = None) -> tuple[float, np.ndarray | None]:
        """The worst error with ``k`` targets and their refitted weights; ``(error, None)``
        as soon as a frame's error passes ``give_up_above``."""
        blocks = np.split(np.asarray(targets[:k], np.float64), splits, axis=1)
        fitted = np.empty((frames, k), np.float32)
        worst = 0.0
        for t in order:
            frame = skinned(t)
            fitted[t] = refit(k, t, frame, blocks)
            for points, part in zip(shown(frame, blocks, fitted[t].astype(np.float64)), parts,
                                    strict=True):
                miss = np.linalg.norm(points - part.corrected[t], axis=1).max(initial=0.0)
                worst = max(worst, float(miss) / diagonals[t])
            if give_up_above is not None and worst > give_up_above:
                return worst, None
        return worst, fitted

    # The smallest count within the tolerance (the error falls with it), by bisection. The
    # full count, the dearest to measure, is measured first only with no tolerance (every
    # component kept unless none is needed); otherwise only when no smaller count passes.
    low, high = 0, len(s)
    best = best_weights = None
    if not tolerance > 0:
        best, best_weights = error(high)
        if best > tolerance:
            low = high
    while low < high:
        middle = (low + high) // 2
        found, found_weights = error(middle, give_up_above=tolerance)
        if found <= tolerance:
            high, best, best_weights = middle, found, found_weights
        else:
            low = middle + 1
    if best is None:
        best, best_weights = error(high)
    per_part = np.split(targets[:high], splits, axis=1)
    return Correctives(targets=tuple(t.reshape(high, len(part.corrected[0]), 3)
                                     for t, part in zip(per_part, parts, strict=True)),
                       rows=rows, weights=best_weights, error=best, tolerance=tolerance)


def _moving_rows(part: Part, corrections: np.ndarray, diagonals: np.ndarray,
                 bound: float) -> np.ndarray:
    """Indices of the points whose correction, skinned as the engine shows it, exceeds
    ``bound`` of the frame's bounding-box diagonal at some frame."""
    moving = np.zeros(len(corrections[0]), bool)
    for t, correction in enumerate(corrections):
        linear, _ = part.skin(t)
        shown = np.linalg.norm(np.einsum("vi,vij->vj", correction, linear), axis=1)
        moving |= shown > bound * diagonals[t]
    return np.flatnonzero(moving)


def _closed(corners: np.ndarray) -> bool:
    """Whether every directed edge of the (welded) triangles is matched by its reverse."""
    edges = corners[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    forward = np.unique(edges, axis=0, return_counts=True)
    backward = np.unique(edges[:, ::-1], axis=0, return_counts=True)
    return all(np.array_equal(a, b) for a, b in zip(forward, backward, strict=True))


def _volume(points: np.ndarray, triangles: np.ndarray) -> float:
    """Signed volume enclosed by ``triangles`` (method.md §3, uncapped: a closed shell)."""
    a, b, c = (points[triangles[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->", a, np.cross(b, c))) / 6.0


def _volume_and_gradient(points: np.ndarray, triangles: np.ndarray) -> tuple[float, np.ndarray]:
    """:func:`_volume` and its (V, 3) derivative by each point, from one gather of the
    corners. Each point's terms are summed corner by corner in triangle order, as
    ``np.add.at`` would, by one ``np.bincount`` per axis (which is many times faster)."""
    a, b, c = (points[triangles[:, i]] for i in range(3))
    across = np.cross(b, c)
    volume = float(np.einsum("ij,ij->", a, across)) / 6.0
    terms = np.concatenate([across, np.cross(c, a), np.cross(a, b)]) / 6.0
    corners = triangles.T.ravel()
    gradient = np.stack([np.bincount(corners, weights=terms[:, axis], minlength=len(points))
                         for axis in range(3)], axis=1)
    return volume, gradient


def _diagonals(points: np.ndarray) -> np.ndarray:
    """(T,) bounding-box diagonal per frame (1 where the points coincide)."""
    points = np.asarray(points, np.float64)
    diagonal = np.linalg.norm(points.max(axis=1) - points.min(axis=1), axis=1)
    return np.where(diagonal > 0, diagonal, 1.0)

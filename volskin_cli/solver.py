"""Per-frame correction back to rest volume (method.md §6): pure numpy/scipy, no I/O, no logging.

The skinned points ``P`` move along fixed direction fields, ``X = P + Σ_s α_s D_s``, with one
unknown per region, and all regions are solved together for ``V_r(X) = V̄_r``. Every field has
the form ``D_s,i = c_s,i u_i``: ``u_i`` is the skinned vertex normal (``normal``) or one axis of
the root frame (``axes``) and ``c_s,i = (γ_i / m_i) (u_i · ∂V_s/∂p_i)``. With ``smoothing = k``
the factor ``u · ∂V_s/∂p`` is averaged k times with its mesh neighbours (½ self, ½ neighbour
mean) *before* multiplying by ``γ/m``, so γ = 0 vertices still never move, and the solve stays
exact because Newton satisfies the constraints along whatever fields it is given.

- ``normal``: Newton on the R × R system ``J_rs = ∇V_r(X) · D_s`` with a backtracking guard;
  the constraints are cubic in α, so a few iterations reach machine precision.
- ``axes``: three linear solves along the root frame's x, y, z; V is affine along one axis, so
  each solve is exact and restores a third, a half, then all of the remaining ``ΔV_r``.
- ``global`` scope: the whole mesh (holes capped) is one region.

Hard-skinned rigs are handled in the γ map (:mod:`volskin_cli.regions`): γ is never all zero on
an unpinned region, so every region that changed volume has a field to move along. Regions that
still cannot be solved (pinned, zero rest volume, no free vertex) are left as skinned and
reported with the reason.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import scipy.sparse as sp

from volskin_cli.options import SolveOptions
from volskin_cli.regions import Precomputed
from volskin_cli.volume import CappedVolumes

WHOLE_MESH = "(whole mesh)"


@dataclass(frozen=True)
class RegionDiagnostics:
    """One constraint's volumes; ``rel_error_*`` is ``(V − V̄) / |V̄|`` (NaN for V̄ = 0)."""

    joint: str
    rest_volume: float
    volume_before: float
    volume_after: float
    rel_error_before: float
    rel_error_after: float
    corrected: bool
    reason: str | None = None


@dataclass(frozen=True)
class FrameDiagnostics:
    """What one frame's correction did; ``to_dict()`` is JSON-ready (NaN becomes None)."""

    direction: str
    scope: str
    regions: tuple[RegionDiagnostics, ...]
    iterations: int
    converged: bool
    max_displacement_ratio: float
    flipped_faces: int

    @property
    def uncorrected(self) -> dict[str, str]:
        """Joint name → reason, for every constraint left as skinned."""
        return {r.joint: r.reason for r in self.regions if not r.corrected}

    @property
    def max_rel_error_after(self) -> float:
        errors = [abs(r.rel_error_after) for r in self.regions
                  if r.corrected and math.isfinite(r.rel_error_after)]
        return max(errors, default=0.0)

    def to_dict(self) -> dict:
        def clean(value):
            if isinstance(value, float) and not math.isfinite(value):
                return None
            return value

        out = asdict(self)
        out["regions"] = [{k: clean(v) for k, v in r.items()} for r in out["regions"]]
        out["uncorrected"] = self.uncorrected
        return out


def _vertex_normals(tri_normals: np.ndarray, pre: Precomputed) -> np.ndarray:
    """(W, 3) unit area-weighted vertex normals, zero where undefined."""
    normals = np.stack([pre.vertex_triangles @ n for n in tri_normals], axis=1)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


@dataclass(frozen=True, eq=False)
class _Fields:
    """The direction fields of one solve, ``D_s = c[:, s] * u``, and Jacobians against them."""

    volumes: CappedVolumes
    u: np.ndarray  # (W, 3)
    c: sp.csr_matrix  # (W, R)
    region_start: np.ndarray  # (R + 1,) where each region's entries start (region-major)

    @classmethod
    def build(cls, volumes: CappedVolumes, gradients: np.ndarray, u: np.ndarray,
              weight: np.ndarray, neighbour_average: sp.csr_matrix, smoothing: int) -> _Fields:
        shape = (len(weight), volumes.num_regions)
        along = np.einsum("ij,ij->i", gradients, u[volumes.entry_vertex])
        c = sp.csr_matrix((along, (volumes.entry_vertex, volumes.entry_region)), shape=shape)
        for _ in range(smoothing):
            c = 0.5 * c + 0.5 * (neighbour_average @ c)
        start = np.searchsorted(volumes.entry_region, np.arange(volumes.num_regions + 1))
        return cls(volumes, u, (sp.diags(weight) @ c).tocsr(), start)

    def movable(self) -> np.ndarray:
        """(R,) bool: regions whose field is not identically zero."""
        return np.bincount(self.c.indices[self.c.data != 0],
                           minlength=self.volumes.num_regions) > 0

    def jacobian(self, gradients: np.ndarray) -> np.ndarray:
        """(R, R) float64: ``∂V_r/∂α_s`` at the point where ``gradients`` were taken."""
        v = self.volumes
        along = np.einsum("ij,ij->i", gradients, self.u[v.entry_vertex])
        s = sp.csr_matrix((along, v.entry_vertex, self.region_start),
                          shape=(v.num_regions, self.c.shape[0]))
        return (s @ self.c).toarray()

    def displace(self, points: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        return points + (self.c @ alpha)[:, None] * self.u


def _relative(volumes: np.ndarray, target: np.ndarray) -> np.ndarray:
    scale = np.abs(target)
    return np.divide(volumes - target, scale, out=np.full(len(target), np.nan), where=scale > 0)


def _worst(volumes: np.ndarray, target: np.ndarray, active: np.ndarray) -> float:
    errors = np.abs(_relative(volumes, target)[active])
    return float(errors.max()) if len(errors) else 0.0


def _solve_normal(points, fields, target, active, vols, normals, grads, options):
    """Newton with backtracking; returns points, volumes, triangle normals, iterations."""
    caps = fields.volumes
    alpha = np.zeros(len(target))
    x = points
    error = _worst(vols, target, active)
    iterations = 0
    while error > options.tolerance and iterations < options.max_iterations:
        step = np.linalg.solve(fields.jacobian(grads)[np.ix_(active, active)],
                               (target - vols)[active])
        for halving in range(8):
            trial = alpha.copy()
            trial[active] += step * 0.5**halving
            x_trial = fields.displace(points, trial)
            vols_trial, normals_trial = caps.volumes_and_normals(x_trial)
            error_trial = _worst(vols_trial, target, active)
            if error_trial < error:
                break
        if not error_trial < error:
            break  # at the rounding floor: no step improves any more
        alpha, x, vols, normals, error = trial, x_trial, vols_trial, normals_trial, error_trial
        iterations += 1
        if error > options.tolerance:
            grads = caps.gradients(normals)
    return x, vols, normals, iterations


def _solve_axes(points, caps, target, active, vols, grads, axes, weight, pre, options):
    """Three exact linear sub-steps along the rows of ``axes``; returns points, volumes, normals."""
    x = points
    for k in range(3):
        u = np.broadcast_to(axes[k], x.shape)
        fields = _Fields.build(caps, grads, u, weight, pre.neighbour_average, options.smoothing)
        moving = active & fields.movable()
        alpha = np.zeros(len(target))
        alpha[moving] = np.linalg.solve(fields.jacobian(grads)[np.ix_(moving, moving)],
                                        (target - vols)[moving] / (3 - k))
        x = fields.displace(x, alpha)
        vols, normals = caps.volumes_and_normals(x)
        if k < 2:
            grads = caps.gradients(normals)
    return x, vols, normals


def _root_axes(root_rotation: np.ndarray | None) -> np.ndarray:
    """Orthonormal rows of the root frame (the nearest rotation to what the caller gave)."""
    if root_rotation is None:
        return np.eye(3)
    u, _, vt = np.linalg.svd(np.asarray(root_rotation, dtype=np.float64).reshape(3, 3))
    return u @ vt


def correct_frame(pre: Precomputed, skinned_points: np.ndarray, *,
                  options: SolveOptions = SolveOptions(),
                  root_rotation: np.ndarray | None = None,
                  ) -> tuple[np.ndarray, FrameDiagnostics]:
    """Move the skinned points as little as the γ map allows so every region regains V̄_r.

    Parameters
    ----------
    pre : the mesh's precompute (:func:`volskin_cli.regions.prepare_mesh`)
    skinned_points : (V, 3) float64, in the same skeleton space as the bind points
    root_rotation : (3, 3), rows are the root frame's axes in skeleton space (row-vector
        convention, e.g. ``root_motion[:3, :3]``); only ``axes`` uses it; identity by default

    Returns
    -------
    points : (V, 3) float64, a new array; every duplicate of a moved welded vertex gets its
        corrected position (so seams stay shut), points that do not move keep their input
    diagnostics : :class:`FrameDiagnostics`
    """
    skinned = np.asarray(skinned_points, dtype=np.float64)
    if skinned.shape != (pre.num_points, 3):
        raise ValueError(f"skinned_points: expected ({pre.num_points}, 3), got {skinned.shape}")
    points = skinned if pre.weld_is_identity else pre.weld_average @ skinned
    if options.scope == "local":
        caps, target, names = pre.local_volumes, pre.rest_volumes, pre.region_joints
        pinned = pre.region_pinned
    else:
        caps, target, names = pre.global_volumes, np.array([pre.total_rest_volume]), (WHOLE_MESH,)
        pinned = np.zeros(1, bool)
    if options.metric == "area":
        inverse_mass = np.divide(1.0, pre.vertex_area, out=np.zeros(pre.num_welded),
                                 where=pre.vertex_area > 0)
    else:
        inverse_mass = np.ones(pre.num_welded)
    weight = pre.welded_gamma * inverse_mass

    vols_before, normals_before = caps.volumes_and_normals(points)
    grads = caps.gradients(normals_before)
    n_tri = len(pre.triangles)
    reasons: list[str | None] = [None] * len(target)
    tiny = 1e-12 * pre.scale**3
    for r in range(len(target)):
        if pinned[r]:
            reasons[r] = "pinned"
        elif not abs(target[r]) > tiny:
            reasons[r] = "zero rest volume"
        elif not np.isfinite(vols_before[r]):
            reasons[r] = "non-finite skinned volume"
    active = np.array([reason is None for reason in reasons], dtype=bool)

    x, vols_after, normals_after, iterations = points, vols_before, normals_before, 0
    if _worst(vols_before, target, active) > max(options.tolerance, options.skip_below):
        if options.direction == "normal":
            fields = _Fields.build(caps, grads, _vertex_normals(normals_before[:, :n_tri], pre),
                                   weight, pre.neighbour_average, options.smoothing)
            frozen = active & ~fields.movable()
            for r in np.flatnonzero(frozen):
                reasons[r] = "no free vertex can change its volume (γ = 0)"
            active &= ~frozen
            if active.any():
                x, vols_after, normals_after, iterations = _solve_normal(
                    points, fields, target, active, vols_before, normals_before, grads, options)
        elif active.any():
            x, vols_after, normals_after = _solve_axes(
                points, caps, target, active, vols_before, grads, _root_axes(root_rotation),
                weight, pre, options)
            iterations = 3

    displacement = x - points
    out = skinned.copy()
    moved = np.any(displacement != 0, axis=1)[pre.weld_map]
    out[moved] = x[pre.weld_map[moved]]
    flipped = np.einsum("ij,ij->j", normals_before[:, :n_tri], normals_after[:, :n_tri]) < 0
    flipped_faces = int(np.count_nonzero(np.bincount(
        pre.triangle_face[flipped], minlength=len(pre.face_regions))))
    has_edge = pre.edge_length > 0
    ratio = np.linalg.norm(displacement[has_edge], axis=1) / pre.edge_length[has_edge]
    before, after = _relative(vols_before, target), _relative(vols_after, target)
    regions = tuple(
        RegionDiagnostics(
            joint=names[r], rest_volume=float(target[r]), volume_before=float(vols_before[r]),
            volume_after=float(vols_after[r]), rel_error_before=float(before[r]),
            rel_error_after=float(after[r]), corrected=reasons[r] is None, reason=reasons[r])
        for r in range(len(target)))
    return out, FrameDiagnostics(
        direction=options.direction, scope=options.scope, regions=regions,
        iterations=iterations,
        converged=_worst(vols_after, target, active) <= options.tolerance,
        max_displacement_ratio=float(ratio.max()) if len(ratio) else 0.0,
        flipped_faces=flipped_faces)

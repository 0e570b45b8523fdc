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

import numba
import numpy as np
import scipy.sparse as sp

from volskin_cli.regions import Precomputed
from volskin_cli.volume import CappedVolumes

_jit = numba.njit(cache=True, nogil=True, boundscheck=False)

DIRECTIONS = ("normal", "axes")
SCOPES = ("local", "global")
METRICS = ("area", "uniform")
WHOLE_MESH = "(whole mesh)"


@dataclass(frozen=True)
class SolveOptions:
    """How one frame is corrected (method.md §6)."""

    direction: str = "normal"
    scope: str = "local"
    metric: str = "area"
    smoothing: int = 0
    tolerance: float = 1e-12
    max_iterations: int = 50
    # A frame whose worst relative region error is at most this is left exactly as skinned:
    # float32 skinning rounds points by an ulp, which is not a volume loss (the rest pose).
    skip_below: float = 0.0

    def __post_init__(self) -> None:
        for value, allowed in ((self.direction, DIRECTIONS), (self.scope, SCOPES),
                               (self.metric, METRICS)):
            if value not in allowed:
                raise ValueError(f"{value!r} is not one of {allowed}")
        if self.smoothing < 0 or self.max_iterations < 1 or not self.tolerance > 0:
            raise ValueError("smoothing >= 0, max_iterations >= 1 and tolerance > 0 required")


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


@_jit
def _displace_kernel(points, u, c_ptr, c_region, c_value, alpha):
    """``X_i = P_i + (Σ_s c_is α_s) u_i`` over the CSR rows of ``c``."""
    out = points.copy()
    for i in range(points.shape[0]):
        beta = 0.0
        for q in range(c_ptr[i], c_ptr[i + 1]):
            beta += c_value[q] * alpha[c_region[q]]
        if beta != 0.0:
            for k in range(3):
                out[i, k] = points[i, k] + beta * u[i, k]
    return out


@_jit
def _jacobian_kernel(along, entry_ptr, entry_region, c_ptr, c_region, c_value, num_regions):
    """``J_rs = Σ_i along_(r,i) c_is``: both factors are per-vertex sparse rows."""
    out = np.zeros((num_regions, num_regions))
    for i in range(entry_ptr.shape[0] - 1):
        for e in range(entry_ptr[i], entry_ptr[i + 1]):
            a = along[e]
            if a != 0.0:
                r = entry_region[e]
                for q in range(c_ptr[i], c_ptr[i + 1]):
                    out[r, c_region[q]] += a * c_value[q]
    return out


@_jit
def _unit_rows(vectors):
    """Rows scaled to unit length, zero where the length is zero."""
    out = np.zeros_like(vectors)
    for i in range(vectors.shape[0]):
        x, y, z = vectors[i, 0], vectors[i, 1], vectors[i, 2]
        length = np.sqrt(x * x + y * y + z * z)
        if length > 0:
            out[i, 0], out[i, 1], out[i, 2] = x / length, y / length, z / length
    return out


@_jit
def _displacement_stats(points, x, edge_length):
    """Which rows moved, and the largest displacement relative to the local edge length."""
    moved = np.zeros(points.shape[0], np.bool_)
    worst = 0.0
    for i in range(points.shape[0]):
        dx, dy, dz = x[i, 0] - points[i, 0], x[i, 1] - points[i, 1], x[i, 2] - points[i, 2]
        if dx != 0.0 or dy != 0.0 or dz != 0.0:
            moved[i] = True
        if edge_length[i] > 0:
            ratio = np.sqrt(dx * dx + dy * dy + dz * dz) / edge_length[i]
            if ratio > worst:
                worst = ratio
    return moved, worst


@dataclass(frozen=True, eq=False)
class _Fields:
    """The direction fields of one solve, ``D_s = c[:, s] * u``, and Jacobians against them.

    ``c`` is a (W, R) CSR matrix kept as its three arrays; without smoothing its pattern is the
    entries' own (vertex-major), so it is never assembled.
    """

    volumes: CappedVolumes
    u: np.ndarray  # (W, 3)
    c_ptr: np.ndarray
    c_region: np.ndarray
    c_value: np.ndarray

    @classmethod
    def build(cls, volumes: CappedVolumes, along: np.ndarray, u: np.ndarray,
              weight: np.ndarray, neighbour_average, smoothing: int) -> _Fields:
        """``along`` (N,): ``u · ∂V_r/∂p`` at the entries; ``neighbour_average`` is a callable."""
        v = volumes
        if smoothing == 0:
            return cls(v, u, v.entry_ptr, v.entry_region, along * weight[v.entry_vertex])
        c = sp.csr_matrix((along, v.entry_region, v.entry_ptr),
                          shape=(v.num_points, v.num_regions))
        average = neighbour_average()
        for _ in range(smoothing):
            c = 0.5 * c + 0.5 * (average @ c)
        c = (sp.diags(weight) @ c).tocsr()
        c.sum_duplicates()
        c.sort_indices()
        return cls(v, u, c.indptr.astype(np.int64), c.indices.astype(np.int64),
                   np.ascontiguousarray(c.data, dtype=np.float64))

    def movable(self) -> np.ndarray:
        """(R,) bool: regions whose field is not identically zero."""
        return np.bincount(self.c_region[self.c_value != 0],
                           minlength=self.volumes.num_regions) > 0

    def jacobian(self, along: np.ndarray) -> np.ndarray:
        """(R, R) float64: ``∂V_r/∂α_s`` from ``u · ∇V_r`` at the entries, at the current X."""
        v = self.volumes
        return _jacobian_kernel(along, v.entry_ptr, v.entry_region, self.c_ptr, self.c_region,
                                self.c_value, v.num_regions)

    def displace(self, points: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        return _displace_kernel(points, self.u, self.c_ptr, self.c_region, self.c_value,
                                np.ascontiguousarray(alpha, dtype=np.float64))


def _relative(volumes: np.ndarray, target: np.ndarray) -> np.ndarray:
    scale = np.abs(target)
    return np.divide(volumes - target, scale, out=np.full(len(target), np.nan), where=scale > 0)


def _worst(volumes: np.ndarray, target: np.ndarray, active: np.ndarray) -> float:
    errors = np.abs(_relative(volumes, target)[active])
    return float(errors.max()) if len(errors) else 0.0


def _solve_normal(points, fields, target, active, vols, reference, along, options):
    """Newton with backtracking; returns points, volumes, flipped triangles, iterations.

    The fields are fixed, so each trial costs one pass that yields its volumes, its flipped
    triangles and, unless the step is expected to converge (the error is quadratic in the
    previous one), the projected gradients the next Jacobian needs.
    """
    caps = fields.volumes
    alpha = np.zeros(len(target))
    x, flipped = points, None
    error = _worst(vols, target, active)
    iterations = 0
    while error > options.tolerance and iterations < options.max_iterations:
        step = np.linalg.solve(fields.jacobian(along)[np.ix_(active, active)],
                               (target - vols)[active])
        expect_more = error * error > options.tolerance
        for halving in range(8):
            trial = alpha.copy()
            trial[active] += step * 0.5**halving
            x_trial = fields.displace(points, trial)
            result = caps.evaluate(x_trial, fields.u if expect_more else None, normals=False,
                                   reference=reference)
            error_trial = _worst(result.volumes, target, active)
            if error_trial < error:
                break
            expect_more = True
        if not error_trial < error:
            break  # at the rounding floor: no step improves any more
        alpha, x, vols, flipped, error = (trial, x_trial, result.volumes, result.flipped,
                                          error_trial)
        along = result.along
        iterations += 1
        if error > options.tolerance and along is None:
            along = caps.evaluate(x, fields.u, normals=False).along
    return x, vols, flipped, iterations


def _solve_axes(points, caps, target, active, vols, normals, axes, weight, pre, options):
    """Three exact linear sub-steps along the rows of ``axes``; returns points, volumes and
    flipped triangles."""
    x = points
    u = np.ascontiguousarray(np.broadcast_to(axes[0], x.shape))
    along = caps.projected_gradients(normals, u)
    for k in range(3):
        fields = _Fields.build(caps, along, u, weight, lambda: pre.neighbour_average,
                               options.smoothing)
        moving = active & fields.movable()
        alpha = np.zeros(len(target))
        alpha[moving] = np.linalg.solve(fields.jacobian(along)[np.ix_(moving, moving)],
                                        (target - vols)[moving] / (3 - k))
        x = fields.displace(x, alpha)
        u = np.ascontiguousarray(np.broadcast_to(axes[k + 1], x.shape)) if k < 2 else None
        result = caps.evaluate(x, u, normals=False, reference=normals)
        vols, along = result.volumes, result.along
    return x, vols, result.flipped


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
    points = np.ascontiguousarray(skinned) if pre.weld_is_identity else \
        np.ascontiguousarray(pre.weld_average @ skinned)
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

    first = caps.evaluate(points, vertex_sums=options.direction == "normal")
    vols_before, normals_before = first.volumes, first.normals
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

    x, vols_after, flipped, iterations = points, vols_before, None, 0
    if _worst(vols_before, target, active) > max(options.tolerance, options.skip_below):
        if options.direction == "normal":
            u = _unit_rows(first.vertex_sums)
            along = caps.projected_gradients(normals_before, u)
            fields = _Fields.build(caps, along, u, weight, lambda: pre.neighbour_average,
                                   options.smoothing)
            frozen = active & ~fields.movable()
            for r in np.flatnonzero(frozen):
                reasons[r] = "no free vertex can change its volume (γ = 0)"
            active &= ~frozen
            if active.any():
                x, vols_after, flipped, iterations = _solve_normal(
                    points, fields, target, active, vols_before, normals_before, along,
                    options)
        elif active.any():
            x, vols_after, flipped = _solve_axes(
                points, caps, target, active, vols_before, normals_before,
                _root_axes(root_rotation), weight, pre, options)
            iterations = 3

    if x is points:
        moved_welded, max_ratio, flipped_faces = np.zeros(pre.num_welded, bool), 0.0, 0
    else:
        moved_welded, max_ratio = _displacement_stats(points, x, pre.edge_length)
        flipped_faces = int(np.count_nonzero(np.bincount(
            pre.triangle_face[flipped], minlength=len(pre.face_regions))))
    if pre.weld_is_identity:
        out = x.copy() if x is skinned else x
    else:
        out = skinned.copy()
        moved = moved_welded[pre.weld_map]
        out[moved] = x[pre.weld_map[moved]]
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
        max_displacement_ratio=float(max_ratio),
        flipped_faces=flipped_faces)

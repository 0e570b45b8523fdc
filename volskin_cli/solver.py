"""Per-frame correction back to rest volume (method.md §6): pure numpy/scipy, no I/O, no logging.

By default (``hold = "shells"``, :func:`_correct_shells`) every connected shell of the mesh gets
its rest volume back exactly, and the joint zones only steer where: the zones that lost volume
(when their shell did) move outward along their fields, scaled by one Newton-solved factor per
shell; the inside of a bend takes none, and skin that lies against other skin almost none.

With ``hold = "each"`` the skinned points ``P`` move along fixed direction fields,
``X = P + Σ_s α_s D_s``, with one unknown per constraint (a joint zone or a region), and all
are solved together for ``V_r(X) = V̄_r``. Every field has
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

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from volskin_cli import _kernels
from volskin_cli.options import SolveOptions
from volskin_cli.proximity import crowding_blocks
from volskin_cli.regions import Batch, Precomputed
from volskin_cli.volume import CappedVolumes, blend_with_neighbours, unsigned

WHOLE_MESH = "(whole mesh)"
# Neighbour-averaging passes over the shells' steering field, each neighbour weighted by its
# inverse rest edge length (``Precomputed.close_average``): a sliver triangle's corners then
# move together instead of each along its own normal, which could fold it over.
FIELD_PASSES = 2
# How fast the inside of a bend stops taking volume: none at all from an inside measure of
# 1 / 0.65 ≈ 1.54 (a bend of about 100° at its inner crease), smoothly (zero slope at both
# ends); a steeper cut makes the outer bulge grow faster from frame to frame.
INSIDE_GAIN = 0.65
# Crowding (:mod:`volskin_cli.proximity`) at which the bulge starts to be held back, and at
# which it is held back entirely. The crowding is first averaged CROWD_PASSES times with the
# neighbours' (by closeness, as the steering field), which keeps its rise smooth over frames.
CROWDED_FROM = 0.0
CROWDED_FULL = 0.25
CROWD_PASSES = 5
# What a fully crowded point keeps of its share: never zero, so a shell crowded all over (a
# squashed mesh) still has a field to regain its volume along.
CROWDED_KEEPS = 0.001
# How far above (below) its rest volume a zone may end when its shell lost (gained) volume,
# as a share of its rest volume.
ZONE_MARGIN = 0.05
# A point moves at most LIMIT_EDGES of its mean rest edge, or LIMIT_THICKNESS of its zone's
# thickness where that is more, and at most TILT_ROOM of the way to turning one of its
# triangles over (:func:`_tilt_room`, sines below MIN_SINE count as MIN_SINE); the saturation
# starts at KNEE of that limit.
LIMIT_EDGES = 1.5
LIMIT_THICKNESS = 1.0
TILT_ROOM = 1.0
MIN_SINE = 0.05
KNEE = 0.5
MAX_LIMITED_STEPS = 60
# Passes of Precomputed.sliver_average over the field: a sliver's corners move together.
SLIVER_PASSES = 8
# A shell's scale stops where, to first order, one of its zones would take (or give) more
# than its budget plus ZONE_SLACK of its rest volume: past it the zone would end further from
# rest than plain skinning leaves it by most of the harm table's 10 % (the report says where).
ZONE_SLACK = 0.25


@dataclass(slots=True)  # not frozen: a frame of a 59-mesh character makes 700, at 3.5 µs each
class ConstraintDiagnostics:
    """One constraint's volumes; ``rel_error_*`` is ``(V − V̄) / |V̄|`` (NaN for V̄ = 0)."""

    joint: str
    rest_volume: float
    volume_before: float
    volume_after: float
    rel_error_before: float
    rel_error_after: float
    corrected: bool
    reason: str | None = None
    # The displacement limit kept this held volume from its target (method.md §6.3): it is
    # as close as the limit allows, and ``rel_error_after`` says how close.
    limited: bool = False

    def to_dict(self) -> dict:
        """JSON-ready: a volume that is not finite becomes None."""
        return {name: None if isinstance(value, float) and not math.isfinite(value) else value
                for name in _CONSTRAINT_FIELDS for value in (getattr(self, name),)}


_CONSTRAINT_FIELDS = tuple(f.name for f in dataclasses.fields(ConstraintDiagnostics))


@dataclass(frozen=True)
class FrameDiagnostics:
    """What one frame's correction did; ``to_dict()`` is JSON-ready (NaN becomes None)."""

    direction: str
    scope: str
    constraints: tuple[ConstraintDiagnostics, ...]
    iterations: int
    converged: bool
    max_displacement_ratio: float
    flipped_faces: int
    # With ``hold = "shells"``: the joint zones' volumes, which steer where volume goes back.
    zones: tuple[ConstraintDiagnostics, ...] = ()

    @property
    def uncorrected(self) -> dict[str, str]:
        """Joint name → reason, for every constraint left as skinned."""
        return {r.joint: r.reason for r in self.constraints if not r.corrected}

    @property
    def max_rel_error_after(self) -> float:
        """The worst error of the held volumes no safety limit kept from their target."""
        errors = [abs(r.rel_error_after) for r in self.constraints
                  if r.corrected and not r.limited and math.isfinite(r.rel_error_after)]
        return max(errors, default=0.0)

    def to_dict(self) -> dict:
        # By hand, not dataclasses.asdict: its deep copies cost a small mesh's frame more
        # than its correction does.
        out = {name: getattr(self, name) for name in _FRAME_FIELDS}
        for key in ("constraints", "zones"):
            out[key] = [r.to_dict() for r in out[key]]
        out["uncorrected"] = self.uncorrected
        return out


_FRAME_FIELDS = tuple(f.name for f in dataclasses.fields(FrameDiagnostics))


@dataclass(frozen=True, eq=False)
class _Fields:
    """The direction fields of one solve, ``D_s,i = c_is u_i``, and Jacobians against them.

    Without smoothing ``c`` has the entries' pattern: one value per interior vertex
    (``interior``, (V,), its region's) and one per border entry (``border``, (B,)), so
    displacements and Jacobians are a gather and a bincount, not sparse products. With
    smoothing ``c`` is a general sparse (V, R) matrix (``smoothed``).
    """

    caps: CappedVolumes
    u: np.ndarray  # (3, V), or (3, 1) for one axis
    interior: np.ndarray
    border: np.ndarray
    smoothed: sp.csr_matrix | None

    @classmethod
    def build(cls, caps: CappedVolumes, u: np.ndarray, along_interior: np.ndarray,
              along_border: np.ndarray, weight: np.ndarray, pre: Precomputed,
              smoothing: int) -> _Fields:
        """``along_*``: ``u · ∇V_r`` at the interior vertices (V,) and border entries (B,)."""
        inside = caps.vertex_region < caps.num_regions
        interior = np.where(inside, weight * along_interior, 0.0)
        border = weight[caps.border_vertex] * along_border
        if smoothing == 0:
            return cls(caps, u, interior, border, None)
        c = _entry_matrix(caps, along_interior, along_border)
        average = pre.neighbour_average
        for _ in range(smoothing):
            c = 0.5 * c + 0.5 * (average @ c)
        return cls(caps, u, interior, border, (sp.diags(weight) @ c).tocsr())

    def movable(self) -> np.ndarray:
        """(R,) bool: regions whose field is not identically zero."""
        caps = self.caps
        if self.smoothed is not None:
            c = self.smoothed
            return np.bincount(c.indices[c.data != 0], minlength=caps.num_regions) > 0
        n = caps.num_regions
        size = np.bincount(caps.vertex_region, weights=np.abs(self.interior), minlength=n + 1)
        size += np.bincount(caps.border_region, weights=np.abs(self.border), minlength=n + 1)
        return size[:n] > 0

    def jacobian(self, along_interior: np.ndarray, along_border: np.ndarray) -> np.ndarray:
        """(R, R) float64: ``∂V_r/∂α_s`` from ``u · ∇V_r`` at the current points."""
        caps = self.caps
        n = caps.num_regions
        if self.smoothed is not None:
            return (_entry_matrix(caps, along_interior, along_border).T @ self.smoothed).toarray()
        diagonal = np.bincount(caps.vertex_region, weights=along_interior * self.interior,
                               minlength=n + 1)[:n]
        cross = np.bincount(caps.border_pair_key, minlength=n * n, weights=(
            along_border[caps.border_pair_a] * self.border[caps.border_pair_b]))
        return cross.reshape(n, n) + np.diag(diagonal)

    def stiffness(self, along_interior: np.ndarray, along_border: np.ndarray) -> np.ndarray:
        """(R,) the Jacobian's diagonal ``∂V_r/∂α_r`` (a border entry pairs with itself)."""
        caps = self.caps
        n = caps.num_regions
        if self.smoothed is not None:
            return np.diag(self.jacobian(along_interior, along_border))
        diagonal = np.bincount(caps.vertex_region, weights=along_interior * self.interior,
                               minlength=n + 1)[:n]
        return diagonal + np.bincount(caps.border_region, weights=along_border * self.border,
                                      minlength=n)

    def displacement(self, alpha: np.ndarray) -> np.ndarray:
        """(V,) ``Σ_s α_s c_is``: how far each vertex moves along its ``u``."""
        if self.smoothed is not None:
            return self.smoothed @ alpha
        caps = self.caps
        beta = self.interior * _with_none(alpha)[caps.vertex_region]
        vertices, starts = caps.border_runs
        if len(starts):
            beta[vertices] += np.add.reduceat(self.border * alpha[caps.border_region], starts)
        return beta


def _entry_matrix(caps: CappedVolumes, interior: np.ndarray, border: np.ndarray):
    """(V, R) sparse: per-vertex interior values and border-entry values at their entries."""
    inside = np.flatnonzero(caps.vertex_region < caps.num_regions)
    return sp.csr_matrix((np.r_[interior[inside], border], (caps.entry_vertex, caps.entry_region)),
                         shape=(caps.num_points, caps.num_regions))


class _Frame:
    """One frame's evaluation buffers: points centred on the skinned mean, extended by caps.

    Three normals buffers hold the skinned pose's, the current iterate's and a trial's.
    """

    def __init__(self, caps: CappedVolumes, points: np.ndarray,
                 blocks: np.ndarray | None = None):
        """``blocks``: (P + 1,) offsets of the member meshes' points, each centred on its own
        mean (the volumes' rounding then is what the member's own correction gives)."""
        self.caps = caps
        n = caps.num_points
        self.base = np.empty((3, n))
        np.copyto(self.base, points.T)
        # Row sums of the contiguous (3, V) copy: far faster than a mean over axis 0.
        offsets = np.array([0, n]) if blocks is None else blocks
        for lo, hi in zip(offsets[:-1], offsets[1:]):
            block = self.base[:, lo:hi]
            block -= (block.sum(axis=1) / max(hi - lo, 1))[:, None]
        self.ext = np.empty((3, n + caps.cap_centres.shape[0]))
        self.move = np.empty((3, n))
        self.slots = [np.empty((3, 3 * caps.num_units)) for _ in range(3)]
        self.before: np.ndarray | None = None

    def evaluate(self, base: np.ndarray, u: np.ndarray | None = None,
                 beta: np.ndarray | None = None, keep: np.ndarray | None = None,
                 groups: tuple[np.ndarray, int] | None = None):
        """Volumes (and ``groups``' volumes, :meth:`CappedVolumes.pass_volumes`) and the normals
        buffer at ``base + beta u``.

        The normals land in a buffer that is neither the first evaluation's nor ``keep``.
        """
        caps, n = self.caps, self.caps.num_points
        ext = self.ext
        if beta is None:
            ext[:, :n] = base
        else:
            np.multiply(u, beta, out=self.move)
            np.add(base, self.move, out=ext[:, :n])
        caps.extend(ext[:, :n], ext)
        normals = next(b for b in self.slots if b is not self.before and b is not keep)
        if self.before is None:
            self.before = normals
        return caps.pass_volumes(ext, normals, groups), normals

    def along(self, normals: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``u · ∇V_r`` at the interior vertices (V,) and the border entries (B,)."""
        caps = self.caps
        sums = caps.normal_sums(normals)
        interior = np.einsum("ij,ij->j", np.broadcast_to(u, sums.shape), sums) / 6.0
        border = caps.border_gradients(normals)
        ub = u[:, caps.border_vertex] if u.shape[1] > 1 else u
        return interior, np.einsum("ij,ij->j", np.broadcast_to(ub, border.shape), border)


def _worst_each(volumes: np.ndarray, target: np.ndarray, active: np.ndarray,
                members: tuple[np.ndarray, int]) -> np.ndarray:
    """:func:`_worst` of each member's shells; ``members``: each shell's member, and their
    count."""
    member, count = members
    out = np.zeros(count)
    np.maximum.at(out, member[active], np.abs(_relative(volumes, target)[active]))
    return out


def _any_each(flags: np.ndarray, member: np.ndarray, count: int) -> np.ndarray:
    """(count,) bool: members with any element flagged."""
    return np.bincount(member[flags], minlength=count) > 0


def _with_none(values: np.ndarray) -> np.ndarray:
    """``values`` and a 0 after them, read at index -1 by what belongs to none (np.r_ is
    several times slower, and this runs per shell and per step)."""
    return np.concatenate((values, (0.0,)))


def _relative(volumes: np.ndarray, target: np.ndarray) -> np.ndarray:
    scale = np.abs(target)
    return np.divide(volumes - target, scale, out=np.full(len(target), np.nan), where=scale > 0)


def _worst(volumes: np.ndarray, target: np.ndarray, active: np.ndarray) -> float:
    errors = np.abs(_relative(volumes, target)[active])
    return float(errors.max()) if len(errors) else 0.0


def _solve_normal(frame, fields, target, active, vols, normals, along, options):
    """Newton with backtracking; returns the displacement (V,), volumes, normals, iterations.

    The fields are fixed, so a trial costs one pass; the next Jacobian's vertex sums are only
    taken when another step is expected.
    """
    alpha = np.zeros(len(target))
    beta = np.zeros(frame.caps.num_points)
    error = _worst(vols, target, active)
    iterations = 0
    while error > options.tolerance and iterations < options.max_iterations:
        step = np.linalg.solve(fields.jacobian(*along)[np.ix_(active, active)],
                               (target - vols)[active])
        for halving in range(8):
            trial = alpha.copy()
            trial[active] += step * 0.5**halving
            beta_trial = fields.displacement(trial)
            vols_trial, normals_trial = frame.evaluate(frame.base, fields.u, beta_trial,
                                                       keep=normals)
            error_trial = _worst(vols_trial, target, active)
            if error_trial < error:
                break
        if not error_trial < error:
            break  # at the rounding floor: no step improves any more
        alpha, beta, error = trial, beta_trial, error_trial
        vols, normals = vols_trial, normals_trial
        iterations += 1
        if error > options.tolerance:
            along = frame.along(normals, fields.u)
    return beta[None, :] * fields.u, vols, normals, iterations


def _solve_axes(frame, target, active, vols, normals, axes, weight, pre, options):
    """Three exact linear sub-steps along the rows of ``axes``; returns the displacement
    (3, V), volumes, normals and the regions that could move along no axis."""
    base = frame.base
    frozen_along = []
    for k in range(3):
        u = np.ascontiguousarray(axes[k][:, None])
        along = frame.along(normals, u)
        fields = _Fields.build(frame.caps, u, *along, weight, pre, options.smoothing)
        moving = active & fields.movable()
        frozen_along.append(active & ~moving)
        alpha = np.zeros(len(target))
        alpha[moving] = np.linalg.solve(fields.jacobian(*along)[np.ix_(moving, moving)],
                                        (target - vols)[moving] / (3 - k))
        vols, normals = frame.evaluate(base, u, fields.displacement(alpha), keep=normals)
        base = frame.ext[:, :frame.caps.num_points].copy()
    return base - frame.base, vols, normals, np.logical_and.reduce(frozen_along)


def _root_axes(root_rotation: np.ndarray | None) -> np.ndarray:
    """Orthonormal rows of the root frame (the nearest rotation to what the caller gave)."""
    if root_rotation is None:
        return np.eye(3)
    u, _, vt = np.linalg.svd(np.asarray(root_rotation, dtype=np.float64).reshape(3, 3))
    return u @ vt


def correct_frame(pre: Precomputed, skinned_points: np.ndarray, *,
                  options: SolveOptions = SolveOptions(),
                  root_rotation: np.ndarray | None = None,
                  joint_bends: np.ndarray | None = None,
                  blend_loss: np.ndarray | None = None,
                  ) -> tuple[np.ndarray, FrameDiagnostics]:
    """Move the skinned points as little as the γ map allows so every region regains V̄_r.

    Parameters
    ----------
    pre : the mesh's precompute (:func:`volskin_cli.regions.prepare_mesh`)
    skinned_points : (V, 3) float64, in the same skeleton space as the bind points
    root_rotation : (3, 3), rows are the root frame's axes in skeleton space (row-vector
        convention, e.g. ``root_motion[:3, :3]``); only ``axes`` uses it; identity by default
    joint_bends : (J, 2, 3), into which side each joint of the mesh bends, at bind time
        (:meth:`volskin_cli.skinning.JointPairs.bends`); with ``hold = "shells"`` no volume is
        added on the inside of a joint zone's bend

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
    if options.holds_shells:
        out, (diagnostics,) = _correct_shells(pre, skinned, points, options, joint_bends,
                                              [root_rotation], blend_loss)
        return out, diagnostics
    if options.scope == "local":
        caps, target, names = pre.local_volumes, pre.rest_volumes, pre.constraint_joints
        pinned = pre.constraint_pinned
    else:
        caps, target, names = pre.global_volumes, np.array([pre.total_rest_volume]), (WHOLE_MESH,)
        pinned = np.zeros(1, bool)
    weight = pre.area_weight if options.metric == "area" else pre.welded_gamma

    frame = _Frame(caps, points)
    vols_before, normals_before = frame.evaluate(frame.base)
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

    move, vols_after, normals_after, iterations = None, vols_before, normals_before, 0
    if _worst(vols_before, target, active) > max(options.tolerance, options.skip_below):
        if options.direction == "normal":
            sums = caps.normal_sums(normals_before)
            length = np.sqrt(np.einsum("ij,ij->j", sums, sums))
            u = sums * np.divide(1.0, length, out=np.zeros_like(length), where=length > 0)
            border = caps.border_gradients(normals_before)
            along = (length / 6.0, np.einsum("ij,ij->j", u[:, caps.border_vertex], border))
            fields = _Fields.build(caps, u, *along, weight, pre, options.smoothing)
            frozen = active & ~fields.movable()
            for r in np.flatnonzero(frozen):
                reasons[r] = "no free vertex can change its volume (γ = 0)"
            active &= ~frozen
        try:
            if options.direction == "normal" and active.any():
                move, vols_after, normals_after, iterations = _solve_normal(
                    frame, fields, target, active, vols_before, normals_before, along, options)
            elif options.direction == "axes" and active.any():
                move, vols_after, normals_after, frozen = _solve_axes(
                    frame, target, active, vols_before, normals_before,
                    _root_axes(root_rotation), weight, pre, options)
                iterations = 3
                for r in np.flatnonzero(frozen):
                    reasons[r] = "no free vertex can change its volume (γ = 0)"
        except np.linalg.LinAlgError:  # dependent direction fields: leave the frame as skinned
            move, vols_after, normals_after, iterations = None, vols_before, normals_before, 0
            for r in np.flatnonzero(active):
                reasons[r] = "singular system (the regions' direction fields are dependent)"

    out, ratio = _moved_points(pre, skinned, points, move)
    return out, _frame_diagnostics(
        pre, options, caps, (normals_before, normals_after), ratio, iterations,
        _diagnostics(names, target, vols_before, vols_after, reasons),
        _worst(vols_after, target, active))


def correct_batch(batch: Batch, skinned: list[np.ndarray], *,
                  options: SolveOptions = SolveOptions(),
                  root_rotations: list[np.ndarray | None] | None = None,
                  joint_bends: list[np.ndarray] | None = None,
                  blend_loss: list[np.ndarray] | None = None,
                  ) -> tuple[list[np.ndarray], list[FrameDiagnostics]]:
    """:func:`correct_frame` of every member of ``batch`` at once, each given as its own
    arguments (lists in member order), with the default ``hold = "shells"``: one pass over
    all members' points, and each member's points and diagnostics what
    :func:`correct_frame` gives it on its own."""
    if not options.holds_shells:
        raise ValueError("correct_batch: only the shells' hold (the default) is batched")
    blocks = batch.blocks
    for member, points in zip(batch.members, skinned, strict=True):
        if np.shape(points) != (member.num_points, 3):
            raise ValueError(f"skinned points: expected ({member.num_points}, 3), got "
                             f"{np.shape(points)}")
    for name, values in (("joint_bends", joint_bends), ("blend_loss", blend_loss),
                         ("root_rotations", root_rotations)):
        if values is not None and (len(values) != blocks.count
                                   or any(v is None for v in values)):
            raise ValueError(f"{name}: one array per member, or None for all")
    for member, bends in zip(batch.members, joint_bends or ()):
        if len(bends) < member.joints_used:
            raise ValueError(f"joint_bends: expected at least {member.joints_used} joints, "
                             f"got {len(bends)}")
    joined = np.concatenate([np.asarray(p, np.float64) for p in skinned])
    points = joined if batch.weld_is_identity else batch.weld_average @ joined
    bends = None if joint_bends is None else np.concatenate(
        [np.asarray(b, np.float64)[:m.joints_used] for m, b in zip(batch.members, joint_bends,
                                                                      strict=True)])
    loss = None if blend_loss is None else np.concatenate(blend_loss)
    out, diagnostics = _correct_shells(batch, joined, points, options, bends, root_rotations,
                                       loss)
    return [out[lo:hi] for lo, hi in zip(blocks.points[:-1], blocks.points[1:])], diagnostics


def _frame_diagnostics(pre, options, caps, normals, ratio, iterations, constraints, worst,
                       zones=()) -> FrameDiagnostics:
    flipped = caps.flipped_triangles(*normals)
    return FrameDiagnostics(
        direction=options.direction, scope=options.scope, constraints=constraints,
        iterations=iterations, converged=worst <= options.tolerance,
        max_displacement_ratio=float(ratio.max()) if len(ratio) else 0.0,
        flipped_faces=len(np.unique(pre.triangle_face[flipped[flipped >= 0]])), zones=zones)


def _moved_points(pre: Precomputed, skinned: np.ndarray, points: np.ndarray,
                  move: np.ndarray | None, still: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The corrected input points, and each moved vertex's displacement per edge length.

    Per member of ``pre`` as its own correction gives them: a member that took no step
    (``still``, per member) gets its input back, one whose welding is the identity its
    points plus the move, the others their moved welded vertices (the rest their input)."""
    if move is None:
        return skinned.copy(), np.zeros(0)
    has_edge, edge_length = pre.has_edge
    ratio = np.sqrt(np.einsum("ij,ij->j", move, move)[has_edge]) / edge_length
    x = points + move.T
    if pre.weld_is_identity:
        out = x  # a vertex that does not move gets back its own input, p + 0 = p
    else:
        moved = np.any(x != points, axis=1)[pre.weld_map]
        out = np.where(moved[:, None], x[pre.weld_map], skinned)
    if len(pre.members) > 1:
        member = pre.blocks.point_member
        if not pre.weld_is_identity:
            rows, vertices = pre.unwelded_points
            out[rows] = skinned[rows] + np.take(move, vertices, axis=1).T
        if still is not None and still.any():
            kept = still[member]
            out[kept] = skinned[kept]
    return out, ratio


def _diagnostics(names, target, before_volumes, after_volumes, reasons, limited=None):
    # Python floats and bools by tolist, once: converting element by element cost a frame of
    # a 59-mesh character more than some of its compiled passes.
    columns = [np.asarray(values, np.float64).tolist() for values in (
        target, before_volumes, after_volumes, _relative(before_volumes, target),
        _relative(after_volumes, target))]
    held = ([False] * len(target) if limited is None
            else np.asarray(limited, bool).tolist())
    return tuple(
        ConstraintDiagnostics(
            joint=name, rest_volume=rest, volume_before=before_volume,
            volume_after=after_volume, rel_error_before=before, rel_error_after=after,
            corrected=reason is None, reason=reason, limited=is_limited)
        for name, rest, before_volume, after_volume, before, after, reason, is_limited
        in zip(names, *columns, reasons, held, strict=True))


def _correct_shells(pre: Precomputed, skinned: np.ndarray, points: np.ndarray,
                    options: SolveOptions, joint_bends: np.ndarray | None,
                    root_rotations: list | None = None,
                    blend_loss: np.ndarray | None = None,
                    ) -> tuple[np.ndarray, list[FrameDiagnostics]]:
    """Hold every shell's volume, putting it back in the zones that lost it, never making a
    zone's volume worse than its budget allows, by a bounded displacement (method.md §6.3).

    Two layers steer where the volume goes, in turn, each up to what it can give:

    - the *look*: each zone's γ field (its preset's shape: the bulge at the bend), carrying
      what linear blending took from the zone (``blend_loss``, from the pose), but no more
      than the zone's budget, and kept off the rings where zones meet;
    - the *fill*: an even layer, a share of each zone's own thickness, weighted by the share
      of its rest volume the zone may still take.

    A zone's budget is what it may take before it ends more than ``ZONE_MARGIN`` above its
    rest volume (when its shell lost volume; what it may give, when its shell gained). One
    scale per shell then makes the shell's volume exact along that field, every point's
    displacement smoothly saturated (:func:`_saturate`): where the saturation holds it back,
    the volume is held as closely as the limit allows and the report says by how much.

    Every step is per shell or per vertex, and what decides for a whole mesh (whether to
    solve at all, when to stop) decides per member of ``pre`` (:class:`~volskin_cli.regions.
    Batch`): one diagnostics per member, each what the member's own correction gives.
    """
    shells, blocks = pre.shells, pre.blocks
    zone_caps, zone_target = pre.local_volumes, pre.rest_volumes
    shell_target = shells.rest_volumes
    members = (blocks.member_of("shells"), blocks.count)
    view = _ShellView(pre, points)
    vols_before, normals_before, zone_before = view.evaluate(None)
    zone_normals = normals_before if shells.closed else view.zone_normals
    n_shells = shells.count
    reasons: list[str | None] = list(pre.shell_left_alone)
    scale = np.array([m.scale for m in pre.members])[members[0]]
    unset = np.array([reason is None for reason in reasons], dtype=bool)
    zero = unset & ~(np.abs(shell_target) > 1e-12 * scale**3)
    for c in np.flatnonzero(zero):
        reasons[c] = "zero rest volume"
    for c in np.flatnonzero(unset & ~zero & ~np.isfinite(vols_before)):
        reasons[c] = "non-finite skinned volume"
    active = unset & ~zero & np.isfinite(vols_before)

    move, vols_after, normals_after, zone_after = None, vols_before, normals_before, zone_before
    iterations = np.zeros(blocks.count, np.int64)
    limited = np.zeros(n_shells, bool)
    busy = active & (_worst_each(vols_before, shell_target, active, members)
                     > max(options.tolerance, options.skip_below))[members[0]]
    if busy.any():
        sums = zone_caps.normal_sums(zone_normals)
        length = np.sqrt(np.einsum("ij,ij->j", sums, sums))
        u = sums * np.divide(1.0, length, out=np.zeros_like(length), where=length > 0)
        border = zone_caps.border_gradients(zone_normals)
        along = (length / 6.0, np.einsum("ij,ij->j", u[:, zone_caps.border_vertex], border))
        free_weight = pre.area_weight if options.metric == "area" else pre.welded_gamma
        bend = _bend_squeeze(pre, joint_bends)
        squeeze = bend * _contact_hold(pre, view.zone_frame.base, root_rotations)
        fields = _Fields.build(zone_caps, u, *along, free_weight * squeeze, pre,
                               options.smoothing)
        held = np.flatnonzero(busy)
        shell_sign = np.where(busy, np.sign(shell_target - vols_before), 0.0)
        zone_shell = shells.constraint_shell
        sign = np.where(zone_shell >= 0, _with_none(shell_sign)[zone_shell], 0.0)
        sign[pre.constraint_pinned | pre.zone_flat] = 0.0
        budget = _zone_budgets(zone_target, zone_before, sign)
        take = np.where(sign > 0, np.minimum(_blend_estimate(pre, blend_loss), budget), 0.0)
        look = _look_layer(pre, fields, u, squeeze, free_weight, take * sign,
                           fields.stiffness(*along))
        # The fill takes what the look leaves of each zone's budget, as the look's field
        # gives it (the planned take overstates it where the look is held back).
        look_gain = _zone_gains(zone_caps, sums, border, look) * sign
        fill = _fill_layer(pre, view, u, squeeze,
                           np.maximum(budget - np.maximum(look_gain, 0.0), 0.0), shell_sign)
        field, left = np.zeros_like(u), shell_target - vols_before
        # A sliver's corners move together (apart, it would turn over); γ = 0 stays still,
        # and so does the inside of a bend past the squeeze's cut-off.
        moves = (pre.welded_gamma > 0) & (bend > 0)
        for layer in _with_slivers_together(pre, look, fill):
            layer *= moves
            gain = view.first_order(sums, layer)
            share = np.clip(np.divide(left, gain, out=np.zeros(n_shells),
                                      where=gain * left > 0), 0.0, 1.0)
            field += _with_none(share)[view.vertex_shell][None, :] * layer
            left = left - share * gain
        steered = np.bincount(view.vertex_shell, weights=np.abs(field).sum(axis=0),
                              minlength=n_shells + 1)[:n_shells] > 0
        for c in held[~steered[held]]:
            reasons[c] = "nothing that may move can change its volume (γ = 0)"
            active[c] = False
        busy &= steered
        if busy.any():
            move, vols_after, normals_after, zone_after, iterations, limited = _solve_limited(
                view, shell_target, busy, vols_before, normals_before, zone_before, field,
                _displacement_limit(pre, view.zone_frame.base, u,
                                    np.any(field != 0.0, axis=0)),
                _scale_bound(pre, _zone_gains(zone_caps, sums, border, field) * sign,
                             budget, n_shells), options, members)
    out, ratio = _moved_points(pre, skinned, points, move, iterations == 0)
    zone_reasons = ["pinned" if pinned else None for pinned in pre.constraint_pinned]
    constraints = _diagnostics(tuple(f"(shell {c - blocks.shells[m]})"
                                     for c, m in enumerate(members[0])),
                               shell_target, vols_before, vols_after, reasons, limited & active)
    zones = _diagnostics(pre.constraint_joints, zone_target, zone_before, zone_after,
                         zone_reasons)
    worst = _worst_each(vols_after, shell_target, active & ~limited, members)
    flipped = view.caps.flipped_triangles(normals_before, normals_after)
    faces = np.unique(pre.triangle_face[flipped[flipped >= 0]])
    flipped_faces = np.bincount(np.searchsorted(blocks.faces, faces, side="right") - 1,
                                minlength=blocks.count)
    edge_starts = np.concatenate(([0], np.cumsum(pre.has_edge[0])))[blocks.welded]
    largest = _largest_each(ratio, edge_starts)
    diagnostics = []
    for k in range(blocks.count):
        diagnostics.append(FrameDiagnostics(
            direction=options.direction, scope=options.scope,
            constraints=constraints[blocks.shells[k]:blocks.shells[k + 1]],
            iterations=int(iterations[k]), converged=bool(worst[k] <= options.tolerance),
            max_displacement_ratio=largest[k],
            flipped_faces=int(flipped_faces[k]),
            zones=zones[blocks.constraints[k]:blocks.constraints[k + 1]]))
    return out, diagnostics


def _largest_each(values: np.ndarray, starts: np.ndarray) -> list[float]:
    """The largest of ``values`` between each pair of ``starts`` (0 where there are none), as
    Python floats, in one reduction."""
    sizes = np.diff(starts)
    out = np.zeros(len(sizes))
    has = sizes > 0
    if len(values):
        out[has] = np.maximum.reduceat(values, starts[:-1][has])
    return out.tolist()


def _with_slivers_together(pre: Precomputed, look: np.ndarray, fill: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """The two (3, W) layers, each blended SLIVER_PASSES times with
    ``Precomputed.sliver_average``, on the vertices it couples only (the others' rows are the
    identity), in one sweep of the matrix a pass for both."""
    coupled, block = pre.sliver_vertices
    if not len(coupled):
        return look, fill
    both = np.concatenate((look, fill))
    if len(coupled) == both.shape[1]:  # every vertex (a mesh of long thin quads)
        both = blend_with_neighbours(block, both, SLIVER_PASSES)
    else:
        both[:, coupled] = blend_with_neighbours(block, both[:, coupled], SLIVER_PASSES)
    return both[:3], both[3:]


def _blend_estimate(pre: Precomputed, blend_loss: np.ndarray | None) -> np.ndarray:
    """(C,) what linear blending took from each zone: its rest volume times the area-weighted
    mean of its points' blend loss (:meth:`volskin_cli.skinning.JointPairs.blend_loss`)."""
    n = pre.num_constraints
    if blend_loss is None:
        return np.zeros(n)
    loss = np.asarray(blend_loss) if pre.weld_is_identity else pre.weld_average @ blend_loss
    inside, zone, area = pre.zoned_vertices
    lost = np.bincount(zone, weights=pre.vertex_area[inside] * loss[inside], minlength=n)
    return np.divide(lost, area, out=np.zeros(n), where=area > 0) * np.abs(pre.rest_volumes)


def _zone_budgets(rest: np.ndarray, now: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """(C,) what each zone may take (``sign`` > 0: its shell lost volume) or give (< 0) before
    it ends more than ZONE_MARGIN of its rest volume beyond it; 0 where ``sign`` is 0."""
    size = np.abs(rest)
    take = np.maximum(size * (1.0 + ZONE_MARGIN) - now * np.sign(rest), 0.0)
    give = np.maximum(now * np.sign(rest) - size * (1.0 - ZONE_MARGIN), 0.0)
    return np.where(sign > 0, take, np.where(sign < 0, give, 0.0))


def _scale_bound(pre: Precomputed, gains: np.ndarray, budget: np.ndarray,
                 n_shells: int) -> np.ndarray:
    """(shells,) the largest scale at which no zone of the shell takes, to first order, more
    than its budget plus ZONE_SLACK of its rest volume (``gains``: each zone's first-order
    take at scale 1); at least 1, the scale the layers were planned for."""
    allowed = budget + ZONE_SLACK * np.abs(pre.rest_volumes)
    ratio = np.divide(allowed, gains, out=np.full(len(gains), np.inf), where=gains > 0)
    shell = pre.shells.constraint_shell
    bound = np.full(n_shells, np.inf)
    np.minimum.at(bound, shell[shell >= 0], ratio[shell >= 0])
    return np.maximum(bound, 1.0)


def _zone_gains(caps, sums: np.ndarray, border: np.ndarray, field: np.ndarray) -> np.ndarray:
    """(C,) each zone's first-order volume change along the (3, W) ``field``, from the skinned
    pose's normal sums (3, W) and border-entry gradients (3, B) (``CappedVolumes``)."""
    n = caps.num_regions
    inner = np.einsum("ij,ij->j", sums, field) / 6.0
    edge = np.einsum("ij,ij->j", border, field[:, caps.border_vertex])
    return (np.bincount(caps.vertex_region, weights=inner, minlength=n + 1)[:n]
            + np.bincount(caps.border_region, weights=edge, minlength=n))


def _look_layer(pre, fields, u, squeeze, free_weight, gains, stiffness) -> np.ndarray:
    """(3, W) the zones' γ fields, each scaled to give its zone ``gains`` to first order
    (held back where the bend squeezes or skin lies against skin, the rest of the zone
    making up for it), kept off the rings where zones meet (``Precomputed.zone_interior``)
    and averaged with the neighbours by closeness."""
    usable = (pre.shells.constraint_shell >= 0) & ~pre.constraint_pinned & (stiffness > 0)
    alpha = np.divide(gains, stiffness, out=np.zeros_like(gains), where=usable)
    interior = pre.zone_interior
    beta = fields.displacement(alpha) * interior
    out = blend_with_neighbours(pre.close_average, beta[None, :] * u, FIELD_PASSES)
    out *= (free_weight > 0) * squeeze * interior  # γ = 0 stays still
    return out


def _fill_layer(pre, view, u, squeeze, budget, shell_sign) -> np.ndarray:
    """(3, W) an even layer along ``u``: each vertex moves by its zone thickness
    (``Precomputed.even_thickness``) times the smallest share of their rest volume that the
    zones it touches may still take (``budget``), so a zone that may take nothing keeps its
    caps' rings still; pointing out of shells that lost volume, into those that gained."""
    size = np.abs(pre.rest_volumes)
    share = np.clip(np.divide(budget, size, out=np.zeros_like(size), where=size > 0), 0.0, 1.0)
    per_vertex = np.where(pre.welded_gamma > 0, pre.zone_minimum(share, 0.0, 1.0), 0.0)
    per_vertex = np.minimum(per_vertex, blend_with_neighbours(pre.close_average, per_vertex,
                                                              FIELD_PASSES))
    direction = _with_none(shell_sign)[view.vertex_shell]
    return u * (pre.even_thickness * squeeze * per_vertex * direction)[None, :]


def _displacement_limit(pre: Precomputed, base: np.ndarray, u: np.ndarray,
                        moving: np.ndarray) -> np.ndarray:
    """(W,) how far each vertex may move: LIMIT_EDGES of its mean rest edge or LIMIT_THICKNESS
    of its zone thickness, whichever is more (a fine mesh's edges are short), but never
    further than TILT_ROOM of the way to turning one of its triangles over (worked out for
    the ``moving`` vertices only; a still one keeps the first two, and does not move).
    Without that room, sliver averaging alone let a stressed pose's thin triangles turn
    (RiggedFigure's stress poses: 9 % of the triangles flipped against plain skinning,
    3.5 % with it)."""
    has, edge = pre.has_edge
    limit = np.zeros(pre.num_welded)
    limit[has] = LIMIT_EDGES * edge
    limit = np.maximum(limit, LIMIT_THICKNESS * pre.even_thickness)
    return np.minimum(limit, TILT_ROOM * _tilt_room(pre, base, u, moving))


def _tilt_room(pre: Precomputed, base: np.ndarray, u: np.ndarray,
               moving: np.ndarray) -> np.ndarray:
    """(W,) per ``moving`` vertex, the smallest over its triangles of the triangle's height at
    it over the sine of the angle between ``u`` and the triangle's normal: the least distance
    along ``u`` at which it can cross, in the triangle's plane, the opposite edge: 0 on a
    triangle of no area, as the room of a triangle whose area goes to 0; +inf (no bound) on no
    triangle, and for the vertices that do not move."""
    squared = np.full(pre.num_welded, np.inf)
    mask = np.ascontiguousarray(moving, np.bool_).view()
    mask.flags.writeable = False
    _kernels.tilt_room(_kernels.frozen(base), _kernels.frozen(u), unsigned(pre.triangles),
                       mask, MIN_SINE, squared)
    return np.sqrt(squared)


def _saturate(move: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """``move`` (3, W) with each column's length r·L (L = ``limit``) mapped to g(r)·L: g(r) = r
    up to KNEE, then ``KNEE + (1 − KNEE) tanh((r − KNEE) / (1 − KNEE))``, which has the same
    first and second derivative at KNEE and never reaches 1. A limit of 0 keeps the point
    still (a triangle of no area leaves it no room), as a limit going to 0 does."""
    length = np.sqrt(np.einsum("ij,ij->j", move, move))
    r = np.divide(length, limit, out=np.zeros_like(length), where=limit > 0)
    over = r > KNEE
    still = (limit <= 0) & (length > 0)
    if not over.any() and not still.any():
        return move
    g = r.copy()
    g[over] = KNEE + (1.0 - KNEE) * np.tanh((r[over] - KNEE) / (1.0 - KNEE))
    kept = np.divide(g, r, out=np.ones_like(r), where=r > 0)
    kept[still] = 0.0
    return move * kept


def _solve_limited(view, target, active, vols, normals, zones, field, limit, bound, options,
                   members):
    """One scale per shell along ``field``, each point's displacement saturated at ``limit``,
    each shell's scale within ±``bound`` (shells,).

    While no point passes the saturation's knee, this is :func:`_solve_scales` (exact, cubic).
    Otherwise the saturated volume is solved per shell by the Illinois method (regula falsi
    that halves a stale end), from the scale 0 and the cubic's root; a shell whose volume
    the limit keeps from its target stays as close as it reaches, and is reported ``limited``.
    Each member (``members``: each shell's, and their count) takes the Illinois steps its
    own solve would: its shells stop at their own tolerance, and a member the limit does not
    reach keeps the cubic's scales.

    Returns the displacement (3, V), shell volumes, normals, zone volumes, each member's
    iterations and the (shells,) bool mask of shells the limit kept from their target.
    """
    n = len(target)
    member, count = members
    move, vols_out, normals_out, zones_out, iterations, scale = _solve_scales(
        view, target, active, vols, normals, zones, field, options, members)
    if move is None:
        return move, vols_out, normals_out, zones_out, iterations, np.zeros(n, bool)
    length = np.sqrt(np.einsum("ij,ij->j", move, move))
    vertex_member = np.append(member, count)[view.vertex_shell]  # count: of no shell
    going = (_any_each(length > KNEE * limit, vertex_member, count + 1)[:count]
             | _any_each(np.abs(scale) > bound, member, count)) & (iterations > 0)
    if not going.any():
        return move, vols_out, normals_out, zones_out, iterations, np.zeros(n, bool)
    reached = going.copy()
    # Only the members the limit reached are saturated (the others keep the cubic's move,
    # whatever the last bit of the knee test would say).
    limit = np.where(np.append(reached, False)[vertex_member], limit, np.inf)

    def at(x):
        moved = _saturate(_with_none(x)[view.vertex_shell][None, :] * field, limit)
        held, normals_x, zones_x = view.at(moved, keep=normals)
        return moved, held, normals_x, zones_x

    lo, f_lo = np.zeros(n), vols - target
    hi = np.clip(scale, -bound, bound)
    best = at(hi)
    f_hi = best[1] - target
    size = np.where(np.abs(target) > 0, np.abs(target), 1.0)
    for _ in range(MAX_LIMITED_STEPS):
        going &= _any_each(active & ~(np.abs(f_hi) / size <= options.tolerance), member, count)
        if not going.any():
            break
        bracket = np.sign(f_hi) != np.sign(f_lo)
        denom = np.where(f_hi != f_lo, f_hi - f_lo, 1.0)
        secant = np.where(f_hi != f_lo, hi - f_hi * (hi - lo) / denom, hi)
        # Without a sign change the target lies beyond hi: step on while it helps.
        step = np.where(bracket | (np.abs(f_hi) < np.abs(f_lo)), secant, hi)
        step = np.clip(np.where(active & np.isfinite(step), step, hi), -bound, bound)
        going &= _any_each(going[member] & (step != hi), member, count)
        if not going.any():
            break
        step = np.where(going[member], step, hi)
        trial = at(step)
        f_new = trial[1] - target
        iterations += going
        same = np.sign(f_new) == np.sign(f_hi)
        f_lo = np.where(same, np.where(bracket, 0.5 * f_lo, f_lo), f_hi)
        lo = np.where(same, lo, hi)
        hi, f_hi, best = step, f_new, trial
    moved, held, normals_x, zones_x = best
    if zones_x is None:
        zones_x = view.zones_at(moved)
    error = np.abs(f_hi) / size
    return (moved, held, normals_x, zones_x, iterations,
            active & (error > options.tolerance) & reached[member])


class _ShellView:
    """Shell volumes, their normals buffers and the zones' volumes at ``points + λ field``.

    Closed shells need no caps, so one pass over the zones' units gives both the zones' and
    (grouped by shell) the shells' volumes, and every vertex's shell gradient is its normal sum
    over 6. Shells with holes are capped in passes of their own, and the zones' volumes are
    taken once more at the end.
    """

    def __init__(self, pre: Precomputed, points: np.ndarray):
        self.shells = shells = pre.shells
        blocks = pre.blocks.welded
        self.zone_frame = _Frame(pre.local_volumes, points, blocks)
        self.frame = self.zone_frame if shells.closed else _Frame(shells.volumes, points,
                                                                   blocks)
        self.caps = self.frame.caps
        n = shells.count
        self.vertex_shell = np.where(shells.vertex_shell >= 0, shells.vertex_shell, n)
        self.zone_normals = None

    def evaluate(self, step: np.ndarray | None, field: np.ndarray | None = None,
                 keep: np.ndarray | None = None):
        """(shell volumes, normals buffer, zone volumes or None) at ``λ[shell] field``."""
        frame, shells = self.frame, self.shells
        beta = None if step is None else _with_none(step)[self.vertex_shell]
        if shells.closed:
            (zones, held), normals = frame.evaluate(
                frame.base, field, beta, keep=keep,
                groups=(shells.unit_shell, shells.count + 1))
            return held[:shells.count], normals, zones
        if step is None:
            zones, self.zone_normals = self.zone_frame.evaluate(self.zone_frame.base)
            held, normals = frame.evaluate(frame.base)
            return held, normals, zones
        held, normals = frame.evaluate(frame.base, field, beta, keep=keep)
        return held, normals, None

    def cubics(self, field: np.ndarray) -> np.ndarray:
        """(4, shells): shell c's volume at ``λ_c field`` is ``Σ_k out[k, c] λ_c^k``."""
        frame, shells = self.frame, self.shells
        caps, n = frame.caps, frame.caps.num_points
        ext = frame.ext
        ext[:, :n] = frame.base
        caps.extend(ext[:, :n], ext)
        moving = np.empty_like(ext)
        moving[:, :n] = field
        caps.extend(field, moving)
        if shells.closed:
            return caps.cubics(ext, moving, (shells.unit_shell, shells.count + 1))[:, :-1]
        return caps.cubics(ext, moving)

    def first_order(self, sums: np.ndarray, field: np.ndarray) -> np.ndarray:
        """(shells,) Σ_i ∇V_c,i · field_i at the skinned pose, from the (3, W) sums of the
        triangle normals around each vertex (6 ∇V_c of a closed shell; caps left out)."""
        per = np.einsum("ij,ij->j", sums, field) / 6.0
        return np.bincount(self.vertex_shell, weights=per,
                           minlength=self.shells.count + 1)[:self.shells.count]

    def at(self, move: np.ndarray, keep=None):
        """(shell volumes, normals, zone volumes or None) at ``points + move``."""
        frame, shells = self.frame, self.shells
        ones = np.ones(move.shape[1])
        if shells.closed:
            (zones, held), normals = frame.evaluate(
                frame.base, move, ones, keep=keep, groups=(shells.unit_shell, shells.count + 1))
            return held[:shells.count], normals, zones
        held, normals = frame.evaluate(frame.base, move, ones, keep=keep)
        return held, normals, None

    def zones_at(self, move: np.ndarray) -> np.ndarray:
        zones, _ = self.zone_frame.evaluate(self.zone_frame.base, move,
                                            np.ones(move.shape[1]))
        return zones


def _bend_squeeze(pre: Precomputed, joint_bends: np.ndarray | None) -> np.ndarray:
    """(W,) ``1 − S(INSIDE_GAIN × how far each vertex sits inside its zone's bend)``, in
    [0, 1], with ``S`` the smoothstep ``3x² − 2x³`` on [0, 1].

    The inside of a bend is squeezed flesh, and its skinned normals may already have folded
    over: pushing it out along them would fold it into itself. The smoothstep has no kink
    where the inside begins or where it stops taking volume, so the share it gives up moves
    smoothly to the outside as the bend grows.
    """
    squeeze = np.ones(pre.num_welded)
    if joint_bends is None:
        return squeeze
    has, towards, row = pre.zone_sides
    joints = int(pre.constraint_joint_index.max()) + 1 if len(row) else 0
    if joint_bends.ndim != 3 or joint_bends.shape[1:] != (2, 3) or len(joint_bends) < joints:
        raise ValueError(f"joint_bends: expected (J, 2, 3) with J >= {joints}, got "
                         f"{joint_bends.shape}")
    _kernels.bend_squeeze(_kernels.frozen(towards), _kernels.frozen(joint_bends).reshape(-1, 3),
                          unsigned(row), unsigned(has), INSIDE_GAIN, squeeze)
    return squeeze


def _contact_hold(pre: Precomputed, base: np.ndarray, root_rotations: list | None
                  ) -> np.ndarray:
    """(W,) ``1 − (1 − CROWDED_KEEPS) S((crowding − CROWDED_FROM) / (CROWDED_FULL −
    CROWDED_FROM))``, with ``S`` the smoothstep: 1 where no skin has come against other skin,
    ``CROWDED_KEEPS`` where it has.

    Pushing skin out where another part of the body (or a fold of the same part) already lies
    against it makes the two intersect; plain skinning's own contacts are left as they are.
    The shell's scale puts what is held back elsewhere, so the volume stays exact. The grid
    is laid along the root frame's axes (``root_rotations``, one per member of ``pre``), so
    the result turns with the character; each member has its own grid (skin of two meshes
    is not held against each other).
    """
    rest, cells = pre.crowding_references
    welded = pre.blocks.welded
    turned = np.empty_like(base)
    rotations = [None] * len(pre.members) if root_rotations is None else root_rotations
    keys = [b"" if rotation is None else np.asarray(rotation, np.float64).tobytes()
            for rotation in rotations]
    # The meshes of one skeleton share its root: each run of members with one root turns in
    # one product (each column's sum is the same alone or in a run).
    axes_of: dict[bytes, np.ndarray] = {}
    start = 0
    for k in range(1, len(keys) + 1):
        if k < len(keys) and keys[k] == keys[start]:
            continue
        if keys[start] not in axes_of:
            axes_of[keys[start]] = _root_axes(rotations[start])
        # einsum, not ``axes @ base``: OpenBLAS spreads that product over every core and
        # leaves its threads spinning there, on the core the bake's other frame thread needs.
        columns = slice(welded[start], welded[k])
        turned[:, columns] = np.einsum("ij,jw->iw", axes_of[keys[start]], base[:, columns])
        start = k
    crowded = crowding_blocks(rest, turned, pre.vertex_area, welded, cells)
    crowded = blend_with_neighbours(pre.close_average, crowded, CROWD_PASSES)
    x = np.clip((crowded - CROWDED_FROM) / (CROWDED_FULL - CROWDED_FROM), 0.0, 1.0)
    return 1.0 - (1.0 - CROWDED_KEEPS) * x * x * (3.0 - 2.0 * x)


def _solve_scales(view, target, active, vols, normals, zones, field, options, members):
    """One scale per shell along the fixed (3, V) ``field``; see :func:`_correct_shells`.

    V is trilinear, so each shell's volume along its field is a cubic in its scale: one pass
    gathers the cubics (:meth:`_ShellView.cubics`), Newton finds each cubic's root, and a pass
    measures the volumes there. Should rounding leave them outside the tolerance, the cubics
    are shifted by what was measured and solved again (an iteration per measuring pass). Each
    member (``members``) stops on its own: at its tolerance, or when a pass improves its
    worst shell no more (it keeps its last scales).

    Returns the displacement (3, V) (None if no member took a step), shell volumes, normals,
    zone volumes, each member's iterations and the scales.
    """
    member, count = members
    n = len(target)
    scale = np.zeros(n)
    error = _worst_each(vols, target, active, members)
    iterations = np.zeros(count, np.int64)
    alive = (error > options.tolerance) & (iterations < options.max_iterations)
    cubics = None
    while alive.any():
        if cubics is None:
            cubics = view.cubics(field)
        shift = vols - _cubic(cubics, scale)  # measured minus the cubic: rounding
        trial, started = _cubic_roots(cubics, target - shift, scale, active & alive[member])
        alive &= _any_each(started, member, count)
        if not alive.any():
            break
        trial = np.where(alive[member], trial, scale)
        vols_trial, normals_trial, zones_trial = view.evaluate(trial, field, keep=normals)
        error_trial = _worst_each(vols_trial, target, active, members)
        better = alive & (error_trial < error)  # else at the rounding floor: it stops
        if not better.any():
            break
        if not np.array_equal(better, alive):
            # Some members stop where they were: measure them there again, not at the trial.
            trial = np.where(better[member], trial, scale)
            vols_trial, normals_trial, zones_trial = view.evaluate(trial, field, keep=normals)
        scale, error = trial, np.where(better, error_trial, error)
        vols, normals, zones = vols_trial, normals_trial, zones_trial
        iterations += better
        alive = better & (error > options.tolerance) & (iterations < options.max_iterations)
    if not iterations.any():
        return None, vols, normals, zones, iterations, scale
    move = _with_none(scale)[view.vertex_shell][None, :] * field
    if zones is None:
        zones = view.zones_at(move)
    return move, vols, normals, zones, iterations, scale


def _cubic(cubics: np.ndarray, x: np.ndarray) -> np.ndarray:
    return ((cubics[3] * x + cubics[2]) * x + cubics[1]) * x + cubics[0]


def _slope(cubics: np.ndarray, x: np.ndarray) -> np.ndarray:
    return (3.0 * cubics[3] * x + 2.0 * cubics[2]) * x + cubics[1]


def _cubic_roots(cubics: np.ndarray, goal: np.ndarray, start: np.ndarray, active: np.ndarray,
                 steps: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Each active shell's root of ``cubic(x) = goal`` reached by damped Newton from ``start``
    (the root the volume moves to continuously along the field), and which shells started
    (active, with a slope there); the others keep ``start``. A shell stops at the cubic's
    rounding floor, or when no step shortened by halving improves it."""
    x = start.copy()
    residual = _cubic(cubics, x) - goal
    solving = active & np.isfinite(residual) & (_slope(cubics, x) != 0)
    started = solving.copy()
    if not solving.any():
        return x, started
    for _ in range(steps):
        size = np.abs(goal) + sum(np.abs(cubics[k] * x**k) for k in range(4))
        solving &= np.abs(residual) > 8.0 * np.finfo(float).eps * size
        if not solving.any():
            break
        slope = _slope(cubics, x)
        step = np.divide(-residual, slope, out=np.zeros_like(x), where=solving & (slope != 0))
        for _ in range(30):
            trial = x + step
            new = _cubic(cubics, trial) - goal
            worse = solving & ~(np.abs(new) < np.abs(residual))
            if not worse.any():
                break
            step = np.where(worse, 0.5 * step, step)
        solving &= np.abs(new) < np.abs(residual)
        x = np.where(solving, trial, x)
        residual = np.where(solving, new, residual)
    return x, started

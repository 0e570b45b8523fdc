"""Per-frame correction: exactness, invariances (hypothesis), diagnostics, resolution."""

from __future__ import annotations

import dataclasses
import json
import sys

import meshgen
import numpy as np
import pytest
from conftest import REPO
from hypothesis import given, settings
from hypothesis import strategies as st

from volskin_cli.options import GammaMix, JointOverride, RegionOptions, SolveOptions
from volskin_cli.regions import prepare_mesh
from volskin_cli.solver import INSIDE_GAIN, LIMIT_EDGES, LIMIT_THICKNESS, correct_frame

PROPERTY = settings(max_examples=25, deadline=None)
EACH = SolveOptions(hold="each")  # every constraint (region or zone) keeps its own volume


def whole_volume(points, mesh):
    """The (one-shell) mesh's volume, by the independent reference."""
    return meshgen.reference_region_volumes(points, mesh, np.zeros(len(mesh.counts), int), 1)


@dataclasses.dataclass(frozen=True)
class Case:
    mesh: meshgen.PolyMesh
    skinned: np.ndarray
    root: np.ndarray  # (4, 4) the root joint's world transform

    def prepare(self, **options):
        return prepare_mesh(**self.mesh.prepare_args(), options=RegionOptions(**options))


@st.composite
def cases(draw, seam=False, blend_min=0.0):
    """A jittered capped tube with random blend weights, bent by random joint rotations."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    blend = draw(st.floats(blend_min, 1.0))
    mesh = meshgen.cylinder(
        draw(st.integers(6, 12)), draw(st.integers(6, 12)), n_joints=draw(st.integers(2, 4)),
        blend=blend if blend > 0.05 else 0.0, jitter=draw(st.floats(0.0, 0.15)), seam=seam,
        rng=rng)
    w = mesh.joint_weights * rng.uniform(0.7, 1.3, size=mesh.joint_weights.shape)
    mesh = dataclasses.replace(mesh, joint_weights=w)  # random, not normalised
    n = len(mesh.joint_names)
    angles = rng.uniform(-1.0, 1.0, size=n)
    rots = [meshgen.rotation(rng.normal(size=3), a) for a in angles]
    root = meshgen.xform(meshgen.rotation(rng.normal(size=3), rng.uniform(0, 3)),
                         rng.normal(scale=5.0, size=3))
    xforms = meshgen.chain_skinning_xforms(mesh.bind_xforms, mesh.parents, rots, root)
    total = w.sum(axis=1, keepdims=True)
    skinned = meshgen.skin(mesh.points, mesh.joint_indices, w / total, xforms)
    return Case(mesh, skinned, root)


def size(mesh):
    return float(np.linalg.norm(np.ptp(mesh.points, axis=0)))


@PROPERTY
@given(cases(), st.sampled_from(["zones", "regions"]))
def test_every_constraint_volume_is_restored_when_each_is_held(case, constraints):
    pre = case.prepare(constraints=constraints)
    for options in (EACH, SolveOptions(hold="each", metric="uniform", smoothing=2)):
        out, diag = correct_frame(pre, case.skinned, options=options)
        volumes = meshgen.reference_region_volumes(out, case.mesh, pre.face_constraints,
                                                   pre.num_constraints)
        np.testing.assert_allclose(volumes, pre.rest_volumes, rtol=1e-9)
        assert diag.converged and not diag.uncorrected
        assert diag.iterations <= 10


@PROPERTY
@given(cases())
def test_the_shell_volume_is_restored_by_default(case):
    pre = case.prepare()
    rest = whole_volume(case.mesh.points, case.mesh)
    np.testing.assert_allclose(pre.shells.rest_volumes, rest, rtol=1e-12)
    for options in (SolveOptions(), SolveOptions(metric="uniform", smoothing=2)):
        out, diag = correct_frame(pre, case.skinned, options=options)
        np.testing.assert_allclose(whole_volume(out, case.mesh), rest, rtol=1e-9)
        assert diag.converged and not diag.uncorrected
        assert diag.iterations <= 10
        assert [z.joint for z in diag.zones] == list(pre.constraint_joints)


@PROPERTY
@given(cases(), st.sampled_from(["normal", "axes"]))
def test_rest_pose_and_rigid_motion_do_not_move_anything(case, direction):
    pre = case.prepare()
    options = SolveOptions(direction=direction)
    out, diag = correct_frame(pre, case.mesh.points, options=options)
    np.testing.assert_allclose(out, case.mesh.points, rtol=0, atol=1e-9 * size(case.mesh))
    rigid = case.mesh.points @ case.root[:3, :3] + case.root[3, :3]
    out, diag = correct_frame(pre, rigid, options=options, root_rotation=case.root[:3, :3])
    np.testing.assert_allclose(out, rigid, rtol=0, atol=1e-9 * size(case.mesh))
    assert diag.iterations == 0


@PROPERTY
@given(cases(), st.sampled_from(["normal", "axes"]), st.sampled_from(["local", "global"]))
def test_rotating_and_translating_the_input_commutes(case, direction, scope):
    pre = case.prepare()
    options = SolveOptions(direction=direction, scope=scope)
    rot = meshgen.rotation((0.3, -1.0, 2.0), 2.1)
    shift = np.array([40.0, -7.0, 3.0])
    root = case.root[:3, :3]
    out, _ = correct_frame(pre, case.skinned, options=options, root_rotation=root)
    moved, _ = correct_frame(pre, case.skinned @ rot + shift, options=options,
                             root_rotation=root @ rot)
    np.testing.assert_allclose(moved, out @ rot + shift, rtol=0, atol=1e-9 * size(case.mesh))


@PROPERTY
@given(cases(), st.integers(0, 2**32 - 1))
def test_permuting_vertices_and_faces_permutes_the_output(case, seed):
    rng = np.random.default_rng(seed)
    mesh = case.mesh
    perm = rng.permutation(len(mesh.points))
    inverse = np.argsort(perm)
    polys = mesh.polygons()
    order = rng.permutation(len(polys))
    polys = [[int(inverse[i]) for i in polys[f]] for f in order]
    shuffled = dataclasses.replace(
        mesh, points=mesh.points[perm], counts=np.array([len(p) for p in polys]),
        indices=np.array([i for p in polys for i in p]),
        joint_indices=mesh.joint_indices[perm], joint_weights=mesh.joint_weights[perm])
    pre = case.prepare()
    pre_shuffled = prepare_mesh(**shuffled.prepare_args())
    np.testing.assert_array_equal(pre_shuffled.face_regions, pre.face_regions[order])
    np.testing.assert_array_equal(pre_shuffled.gamma, pre.gamma[perm])
    out, diag = correct_frame(pre, case.skinned)
    out_shuffled, diag_shuffled = correct_frame(pre_shuffled, case.skinned[perm])
    np.testing.assert_allclose(out_shuffled, out[perm], rtol=0, atol=1e-9 * size(mesh))
    assert diag_shuffled.flipped_faces == diag.flipped_faces


@PROPERTY
@given(cases(), st.sampled_from(["normal", "axes"]))
def test_correcting_a_corrected_frame_is_a_no_op(case, direction):
    pre = case.prepare()
    options = SolveOptions(direction=direction)
    once, _ = correct_frame(pre, case.skinned, options=options)
    twice, diag = correct_frame(pre, once, options=options)
    np.testing.assert_array_equal(twice, once)
    assert diag.iterations == 0


@PROPERTY
@given(cases(blend_min=0.3))
def test_vertices_with_zero_gamma_never_move(case):
    pre = case.prepare(mix=GammaMix(0, 1, 0), overrides={"j0": JointOverride(pin=True)})
    assert (pre.gamma == 0).any() and (pre.gamma > 0).any()
    for options in (SolveOptions(), SolveOptions(direction="axes", smoothing=3)):
        out, _ = correct_frame(pre, case.skinned, options=options)
        still = pre.gamma == 0
        np.testing.assert_array_equal(out[still], case.skinned[still])


@PROPERTY
@given(cases(seam=True))
def test_welded_duplicates_stay_coincident(case):
    pre = case.prepare()
    assert pre.num_welded < pre.num_points
    out, diag = correct_frame(pre, case.skinned)
    first = np.zeros(pre.num_welded, int)
    first[pre.weld_map[::-1]] = np.arange(pre.num_points)[::-1]
    # Duplicates of a vertex that moved share its corrected position; a vertex the correction
    # leaves alone (γ = 0 where two zones meet) keeps each duplicate's own input point.
    moved = np.zeros(pre.num_welded, bool)
    np.logical_or.at(moved, pre.weld_map, np.any(out != case.skinned, axis=1))
    shared = moved[pre.weld_map]
    np.testing.assert_array_equal(out[shared], out[first[pre.weld_map]][shared])
    np.testing.assert_array_equal(out[~shared], case.skinned[~shared])
    assert moved.any() and diag.converged


def bent(n_seg, n_rings, angle=1.2, blend=1.0, n_joints=2, grade=0.0):
    mesh = meshgen.cylinder(n_seg, n_rings, length=4.0, n_joints=n_joints, blend=blend,
                            grade=grade)
    rots = [meshgen.rotation((0, 0, 1), a) for a in [0.0] + [angle] * (n_joints - 1)]
    xforms = meshgen.chain_skinning_xforms(mesh.bind_xforms, mesh.parents, rots)
    return Case(mesh, meshgen.skin(mesh.points, mesh.joint_indices, mesh.joint_weights, xforms),
                np.eye(4))


def test_axes_solve_is_exact_after_one_pass_in_the_root_frame():
    case = bent(12, 16, n_joints=3)
    pre = case.prepare(constraints="regions")
    root = meshgen.rotation((1, 1, 0), 0.8)
    out, diag = correct_frame(pre, case.skinned, options=SolveOptions(direction="axes"),
                              root_rotation=root)
    assert diag.iterations == 3
    volumes = meshgen.reference_region_volumes(out, case.mesh, pre.face_regions, 3)
    np.testing.assert_allclose(volumes, pre.rest_volumes, rtol=1e-12)
    # Each step moves points along one root axis only: the total displacement is a sum of
    # three fields, and none is along the world axes when the root is rotated.
    assert np.abs((out - case.skinned) @ root.T).max() > 0


def test_hard_skinned_rig_is_corrected_by_the_defaults():
    case = bent(12, 16, blend=0.0, n_joints=3)
    assert case.mesh.joint_weights[:, 1].max() == 0  # one influence per point
    for mix in (RegionOptions().mix, GammaMix(0, 1, 0)):
        pre = case.prepare(mix=mix)
        out, diag = correct_frame(pre, case.skinned)
        assert abs(diag.constraints[0].rel_error_before) > 1e-3
        np.testing.assert_allclose(whole_volume(out, case.mesh),
                                   whole_volume(case.mesh.points, case.mesh), rtol=1e-9)
        assert not diag.uncorrected
        pre = case.prepare(mix=mix, constraints="regions")
        out, diag = correct_frame(pre, case.skinned, options=EACH)
        before = np.array([abs(r.rel_error_before) for r in diag.constraints])
        assert before.max() > 1e-3
        volumes = meshgen.reference_region_volumes(out, case.mesh, pre.face_regions, 3)
        np.testing.assert_allclose(volumes, pre.rest_volumes, rtol=1e-9)
        assert not diag.uncorrected


def test_diagnostics_match_an_independent_recomputation():
    case = bent(10, 12, angle=1.5, n_joints=3)
    pre = case.prepare()
    out, diag = correct_frame(pre, case.skinned)
    (shell,) = diag.constraints
    assert shell.volume_before == pytest.approx(whole_volume(case.skinned, case.mesh), rel=1e-12)
    assert shell.volume_after == pytest.approx(whole_volume(out, case.mesh), rel=1e-12)
    zones = meshgen.reference_region_volumes(case.skinned, case.mesh, pre.face_constraints,
                                             pre.num_constraints)
    zones_after = meshgen.reference_region_volumes(out, case.mesh, pre.face_constraints,
                                                   pre.num_constraints)
    for z, zone in enumerate(diag.zones):
        assert zone.volume_before == pytest.approx(zones[z], rel=1e-12)
        assert zone.volume_after == pytest.approx(zones_after[z], rel=1e-12)

    pre = case.prepare(constraints="regions")
    out, diag = correct_frame(pre, case.skinned, options=EACH)
    volumes = meshgen.reference_region_volumes(case.skinned, case.mesh, pre.face_regions, 3)
    for r, region in enumerate(diag.constraints):
        assert region.joint == pre.region_joints[r]
        assert region.volume_before == pytest.approx(volumes[r], rel=1e-12)
        assert region.rel_error_before == pytest.approx(volumes[r] / pre.rest_volumes[r] - 1)
        assert abs(region.rel_error_after) < 1e-12 and region.corrected
    lengths: dict[int, list[float]] = {}
    for poly in case.mesh.polygons():
        for a, b in zip(poly, poly[1:] + poly[:1]):
            for v in (a, b):
                lengths.setdefault(v, []).append(np.linalg.norm(case.mesh.points[a]
                                                                - case.mesh.points[b]))
    moved = np.linalg.norm(out - case.skinned, axis=1)
    # Every polygon edge is seen twice (once per side), so the mean is unchanged.
    ratio = max(moved[v] / np.mean(ls) for v, ls in lengths.items())
    assert diag.max_displacement_ratio == pytest.approx(ratio, rel=1e-12)
    assert 0 < diag.max_displacement_ratio < 1
    flips = 0
    for _, a, b, c in meshgen.fan_triangles(case.mesh):
        n0 = np.cross(case.skinned[b] - case.skinned[a], case.skinned[c] - case.skinned[a])
        n1 = np.cross(out[b] - out[a], out[c] - out[a])
        flips += n0 @ n1 < 0
    assert diag.flipped_faces == flips
    json.dumps(diag.to_dict())
    assert diag.to_dict()["constraints"][0]["joint"] == "j0"


def test_crushing_a_region_flips_faces_and_reports_them():
    """Crushed nearly flat, a tube needs moves far beyond any safe limit to get its volume
    back: each constraint held (``each``) moves points a lot and turns faces over, which the
    diagnostics count; the default stops at its limits and says the volume was held back."""
    case = bent(10, 12, n_joints=2)
    pre = case.prepare(mix=GammaMix(1, 0, 0))
    squashed = case.skinned.copy()
    squashed[:, 0] *= 0.05  # nearly flat: restoring the volume moves points a lot
    out, diag = correct_frame(pre, squashed, options=EACH)
    flips = sum(
        np.cross(squashed[b] - squashed[a], squashed[c] - squashed[a])
        @ np.cross(out[b] - out[a], out[c] - out[a]) < 0
        for _, a, b, c in meshgen.fan_triangles(case.mesh))
    assert diag.flipped_faces == flips > 0
    assert diag.max_displacement_ratio > 1
    out, diag = correct_frame(pre, squashed)
    shell = diag.constraints[0]
    assert shell.limited and shell.corrected
    assert shell.rel_error_before < shell.rel_error_after < -0.01  # closer, not there
    has, edge = pre.has_edge
    reach = np.maximum(LIMIT_EDGES, LIMIT_THICKNESS * pre.even_thickness[has] / edge).max()
    assert diag.max_displacement_ratio <= reach + 1e-9


def test_no_point_may_move_past_the_room_its_triangles_leave():
    """The displacement limit is never more than, for every triangle of the point, the
    triangle's height at it over the sine between the point's direction and the triangle's
    normal (sines under MIN_SINE count as MIN_SINE): the distance along that direction at which
    it would cross the opposite edge. Computed here from the geometry, triangle by triangle,
    on a bent tube squashed and shaken, with random directions, for the vertices that move
    (the others keep still whatever their limit)."""
    from volskin_cli.solver import MIN_SINE, _displacement_limit

    case = bent(10, 12, n_joints=2)
    pre = case.prepare()
    rng = np.random.default_rng(4)
    base = pre.welded_points.T * np.array([[0.3], [1.0], [1.0]])
    base = base + 0.02 * rng.normal(size=base.shape)
    a, b, c = pre.triangles[0]
    base[:, c] = 0.5 * (base[:, a] + base[:, b])  # (nearly) no area: nearly no room
    u = rng.normal(size=base.shape)
    u /= np.linalg.norm(u, axis=0)
    room = np.full(pre.num_welded, np.inf)
    for tri in pre.triangles:
        corners = base[:, tri].T
        normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        doubled = np.linalg.norm(normal)
        for k, v in enumerate(tri):
            opposite = np.linalg.norm(corners[(k + 2) % 3] - corners[(k + 1) % 3])
            sine = np.sqrt(max(1.0 - (u[:, v] @ normal / doubled) ** 2, 0.0))
            room[v] = min(room[v], doubled / opposite / max(sine, MIN_SINE))
    has, edge = pre.has_edge
    reach = np.zeros(pre.num_welded)
    reach[has] = LIMIT_EDGES * edge
    reach = np.maximum(reach, LIMIT_THICKNESS * pre.even_thickness)
    moving = rng.random(pre.num_welded) < 0.7
    limit = _displacement_limit(pre, base, u, moving)
    np.testing.assert_allclose(limit[moving], np.minimum(reach, room)[moving], rtol=1e-12)
    assert (room[moving] < reach[moving]).any() and (room[moving] > reach[moving]).any()


def test_a_limit_of_zero_keeps_the_point_still():
    """A point whose limit is 0 (on a triangle of no area: no room at all) stays where it is,
    as one whose limit goes to 0 nearly does; below the knee a move is kept as it is."""
    from volskin_cli.solver import KNEE, _saturate

    move = np.array([[1.0, 0.3 * KNEE, 0.0, 2.0], [0.5, 0.0, 0.0, 0.0], [0.0] * 4])
    limit = np.array([0.0, 1.0, 0.0, 1e-9])
    out = _saturate(move, limit)
    assert np.array_equal(out[:, 0], np.zeros(3))
    assert np.array_equal(out[:, 1], move[:, 1])
    assert np.array_equal(out[:, 2], np.zeros(3))
    assert np.linalg.norm(out[:, 3]) <= 1e-9  # never past its limit


def test_unsolvable_regions_are_left_as_skinned_with_a_reason():
    case = bent(8, 8, n_joints=3)
    pinned = case.prepare(overrides={"j2": JointOverride(pin=True)}, constraints="regions")
    out, diag = correct_frame(pinned, case.skinned, options=EACH)
    assert diag.uncorrected == {"j2": "pinned"}
    assert diag.constraints[2].rel_error_after != 0
    assert all(abs(r.rel_error_after) < 1e-12 for r in diag.constraints[:2])

    # j0 dominates nothing but receives j1, which is pinned: region j0 has no free vertex.
    mesh = case.mesh
    hard = dataclasses.replace(mesh, joint_indices=np.ones((len(mesh.points), 1), int),
                               joint_weights=np.ones((len(mesh.points), 1)))
    captive = prepare_mesh(**hard.prepare_args(), options=RegionOptions(
        overrides={"j1": JointOverride(pin=True, merge_into="j0")}))
    assert captive.region_joints == ("j0",) and not captive.region_pinned.any()
    out, diag = correct_frame(captive, mesh.points * 0.9, options=EACH)
    assert "γ = 0" in diag.uncorrected["j0"]
    np.testing.assert_array_equal(out, mesh.points * 0.9)
    out, diag = correct_frame(captive, mesh.points * 0.9)
    assert "γ = 0" in diag.uncorrected["(shell 0)"]
    np.testing.assert_array_equal(out, mesh.points * 0.9)

    flat = meshgen.PolyMesh(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]),
                            np.array([4]), np.arange(4), np.zeros((4, 1), int), np.ones((4, 1)),
                            ("root",), np.eye(4)[None], np.array([-1]))
    pre = prepare_mesh(**flat.prepare_args())
    for options, why in ((SolveOptions(), "ill-posed: flat"), (EACH, "zero rest volume"),
                         (SolveOptions(scope="global"), "zero rest volume")):
        out, diag = correct_frame(pre, flat.points + [0, 0, 0.1] * flat.points[:, :1],
                                  options=options)
        assert [r.split(" (")[0] for r in diag.uncorrected.values()] == [why]
        assert diag.to_dict()["constraints"][0]["rel_error_after"] is None

    empty = prepare_mesh(np.zeros((2, 3)), np.zeros(0, int), np.zeros(0, int),
                         np.zeros((2, 1), int), np.ones((2, 1)), joint_names=("a",),
                         joint_bind_xforms=np.eye(4)[None], joint_parents=[-1])
    out, diag = correct_frame(empty, np.ones((2, 3)))
    np.testing.assert_array_equal(out, np.ones((2, 3)))
    assert diag.constraints == () and diag.converged


def test_inputs_are_not_mutated_and_shapes_are_checked():
    case = bent(8, 8)
    pre = case.prepare()
    skinned = case.skinned.copy()
    skinned.flags.writeable = False
    out, _ = correct_frame(pre, skinned)
    np.testing.assert_array_equal(skinned, case.skinned)
    assert out.dtype == np.float64 and out.flags.writeable
    with pytest.raises(ValueError, match="skinned_points"):
        correct_frame(pre, skinned[:-1])
    with pytest.raises(ValueError, match="not one of"):
        SolveOptions(direction="sideways")


def blend_loss(case, angle):
    """``bent``'s blend loss, Σ 2 w_a w_b (1 − cos φ_ab) over a point's influence pairs, φ_ab
    the angle between the two joints (each joint turns ``angle`` on its parent, about one
    axis), weights normalised (method.md §6.3)."""
    w = case.mesh.joint_weights / case.mesh.joint_weights.sum(axis=1, keepdims=True)
    joint = case.mesh.joint_indices
    out = np.zeros(len(w))
    for a in range(w.shape[1]):
        for b in range(a + 1, w.shape[1]):
            out += 2 * w[:, a] * w[:, b] * (1 - np.cos((joint[:, b] - joint[:, a]) * angle))
    return out


def ring_profile(case, options, angle):
    """Rest height of every side ring of the tube and its mean displacement magnitude."""
    pre = case.prepare(constraints="zones" if options.hold == "shells" else "regions")
    out, diag = correct_frame(pre, case.skinned, options=options,
                              blend_loss=blend_loss(case, angle))
    assert diag.converged
    moved = np.linalg.norm(out - case.skinned, axis=1)
    y = case.mesh.points[:, 1]
    side = np.abs(np.hypot(case.mesh.points[:, 0], case.mesh.points[:, 2]) - 1) < 1e-9
    heights = np.unique(np.round(y[side], 12))
    return heights, np.array([moved[side & (np.abs(y - h) < 1e-9)].mean() for h in heights])


@pytest.mark.parametrize(("metric", "grade", "hold", "agrees"), [
    ("area", 0.0, "each", True), ("area", 0.5, "each", True), ("uniform", 0.5, "each", False),
    ("area", 0.0, "shells", True), ("area", 0.5, "shells", True)])
def test_area_metric_makes_the_displacement_resolution_independent(metric, grade, hold, agrees):
    """Default γ; the fine tube has 4× the points, optionally with unevenly spaced rings."""
    coarse, fine = bent(24, 40, angle=1.3), bent(48, 80, angle=1.3, grade=grade)
    assert len(fine.mesh.points) / len(coarse.mesh.points) == pytest.approx(4, rel=0.05)
    options = SolveOptions(metric=metric, hold=hold)
    heights, reference = ring_profile(coarse, options, 1.3)
    fine_heights, profile = ring_profile(fine, options, 1.3)
    gap = np.abs(np.interp(heights, fine_heights, profile) - reference).max() / reference.max()
    assert (gap < 0.05) == agrees, gap


@pytest.mark.parametrize("direction", ["normal", "axes"])
def test_a_singular_system_leaves_the_frame_as_skinned_and_says_why(direction, monkeypatch):
    case = bent(12, 16, n_joints=3)
    pre = case.prepare(constraints="regions")

    def singular(*args):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(np.linalg, "solve", singular)
    out, diag = correct_frame(pre, case.skinned, options=SolveOptions(direction=direction,
                                                                     hold="each"))
    np.testing.assert_array_equal(out, case.skinned)
    assert all(reason.startswith("singular system") for reason in diag.uncorrected.values())
    assert len(diag.uncorrected) == 3


@pytest.mark.parametrize("shape", [(1, 2, 3), (2, 3), (2, 3, 3)])
def test_joint_bends_of_the_wrong_shape_are_refused(shape):
    """The bend squeeze's compiled loop reads no bounds: a bends array that does not cover
    every zone's joint and side is a ValueError, not a read past its end."""
    case = bent(16, 24, angle=2.0)
    with pytest.raises(ValueError, match="joint_bends"):
        correct_frame(case.prepare(), case.skinned, joint_bends=np.zeros(shape))


def test_the_inside_of_a_bend_takes_no_volume():
    """A 2-bone tube along +y bends by 2 rad about +z at its joint (y = 2): the bend's inside
    is the sum of the two unit bones leaving the joint, brought back to bind time on each side.
    Points that far inside it stay exactly as skinned; the shell still gets its volume back."""
    case = bent(16, 24, angle=2.0)
    pre = case.prepare()
    rot = meshgen.rotation((0, 0, 1), 2.0)
    back, on = np.array([0.0, -1.0, 0.0]), np.array([0.0, 1.0, 0.0]) @ rot
    bends = np.zeros((2, 2, 3))
    bends[1] = [back + on, (back + on) @ rot.T]
    out, diag = correct_frame(pre, case.skinned, joint_bends=bends)
    np.testing.assert_allclose(whole_volume(out, case.mesh),
                               whole_volume(case.mesh.points, case.mesh), rtol=1e-9)
    offset = case.mesh.points - [0.0, 2.0, 0.0]
    unit = offset / np.linalg.norm(offset, axis=1, keepdims=True)
    inside = np.einsum("ij,ij->i", unit, np.where(offset[:, 1:2] >= 0, bends[1, 1], bends[1, 0]))
    zone = pre.welded_constraint[pre.weld_map] == pre.constraint_joints.index("j1")
    deep = zone & (inside >= 1 / INSIDE_GAIN)
    assert deep.sum() > 10
    np.testing.assert_array_equal(out[deep], case.skinned[deep])
    assert np.linalg.norm(out - case.skinned, axis=1).max() > 0 and diag.converged
    plain, _ = correct_frame(pre, case.skinned)
    assert np.linalg.norm(plain - case.skinned, axis=1)[deep].max() > 0  # without: it moves


def _with_ball(case, centre, radius, travel):
    """``case``'s tube plus a ball on a third, free joint: at rest ``travel`` away from
    ``centre``, skinned onto it. Returns the combined mesh, its skinned points and the ball's
    point slice."""
    ball = meshgen.uv_sphere(8, 16, radius)
    tube = case.mesh
    n = len(tube.points)
    points = np.vstack([tube.points, ball.points + centre + travel])
    indices = np.r_[tube.indices, ball.indices + n]
    joint_indices = np.vstack([tube.joint_indices, np.full((len(ball.points), 2), 2)])
    joint_weights = np.vstack([tube.joint_weights, np.tile([1.0, 0.0], (len(ball.points), 1))])
    binds = np.concatenate([tube.bind_xforms, np.eye(4)[None]])
    mesh = meshgen.PolyMesh(points, np.r_[tube.counts, ball.counts], indices, joint_indices,
                            joint_weights, (*tube.joint_names, "ball"), binds,
                            np.r_[tube.parents, -1])
    skinned = np.vstack([case.skinned, ball.points + centre])
    return mesh, skinned, slice(n, None)


def _ball_contacts(points, mesh, ball):
    """Intersecting triangle pairs with one triangle on the tube and one on the ball (the
    quality benchmark's broadphase and triangle-pair test)."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    import quality_measures as qm

    tris = np.array([t[1:] for t in meshgen.fan_triangles(mesh)])
    pairs = qm.candidate_pairs(points, tris)
    on_ball = tris[:, 0] >= ball.start
    pairs = pairs[on_ball[pairs[:, 0]] != on_ball[pairs[:, 1]]]
    return int(qm.triangles_intersect(points[tris[pairs[:, 0]]],
                                      points[tris[pairs[:, 1]]]).sum())


def test_the_bulge_is_held_back_where_another_part_lies_against_it():
    """A ball arrives (on its own joint) just outside the elbow's outer bulge, half as far out
    as the bulge reaches. Skinning leaves them apart; the tube corrected alone would push into
    the ball. Corrected with the ball there, no triangle of the tube meets one of the ball, and
    each shell still gets its volume back exactly."""
    case = bent(16, 24, angle=1.2)
    rot = meshgen.rotation((0, 0, 1), 1.2)
    back, on = np.array([0.0, -1.0, 0.0]), np.array([0.0, 1.0, 0.0]) @ rot
    bends = np.zeros((3, 2, 3))
    bends[1] = [back + on, (back + on) @ rot.T]
    alone, _ = correct_frame(case.prepare(), case.skinned, joint_bends=bends)
    move = alone - case.skinned
    v = int(np.argmax(np.linalg.norm(move, axis=1)))
    reach = float(np.linalg.norm(move[v]))
    out = move[v] / reach
    radius = 0.5
    centre = case.skinned[v] + out * (0.5 * reach + radius)
    mesh, skinned, ball = _with_ball(case, centre, radius, travel=4.0 * out)
    pre = prepare_mesh(**mesh.prepare_args())
    corrected, diag = correct_frame(pre, skinned, joint_bends=bends)

    pushed = np.vstack([alone, skinned[ball]])
    assert _ball_contacts(skinned, mesh, ball) == 0
    assert _ball_contacts(pushed, mesh, ball) > 0  # what the bulge did without its neighbour
    assert _ball_contacts(corrected, mesh, ball) == 0
    assert np.linalg.norm(corrected[v] - skinned[v]) < 0.25 * reach
    np.testing.assert_allclose(corrected[ball], skinned[ball], atol=1e-12)  # rigid: no loss
    tube_faces = np.r_[np.zeros(len(case.mesh.counts), int),
                       np.ones(len(mesh.counts) - len(case.mesh.counts), int)]
    np.testing.assert_allclose(
        meshgen.reference_region_volumes(corrected, mesh, tube_faces, 2),
        meshgen.reference_region_volumes(mesh.points, mesh, tube_faces, 2), rtol=1e-9)
    assert diag.converged


def test_crowding_is_zero_under_rigid_motion_and_grows_where_far_points_meet():
    """The crowding measure against hand-made cases: a rigidly moved sheet has none, whatever
    the grid; two sheets far apart at rest laid onto each other have much."""
    from volskin_cli.proximity import crowding

    u, v = np.meshgrid(np.linspace(0, 1, 11), np.linspace(0, 1, 11))
    sheet = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)])
    sheet[:2] += np.random.default_rng(1).uniform(-0.03, 0.03, size=(2, u.size))
    rest = np.hstack([sheet, sheet + [[0.0], [0.0], [5.0]]])
    weight = np.ones(rest.shape[1])
    rot = meshgen.rotation((1, 2, 3), 0.7)
    moved = rot.T @ rest + [[3.0], [-1.0], [2.0]]
    assert np.abs(crowding(rest - rest.mean(1, keepdims=True), moved, weight, 0.2)).max() < 1e-9
    pressed = np.hstack([sheet, sheet + [[0.0], [0.0], [0.02]]])
    crowded = crowding(rest - rest.mean(1, keepdims=True), pressed, weight, 0.2)
    assert crowded.min() > 1.0  # (5 / 2)² / 0.2² ≈ 156 where both sheets share a cube fully


def _crowding_by_the_formula(rest, points, weight, cell):
    """method.md §6.3's crowding, straight from its words with numpy: per shifted grid, every
    occupied cube's weighted rest spread minus its current spread, read back by nearness."""
    place = (points - points.min(axis=1)[:, None]) / cell
    total = np.zeros(points.shape[1])
    share = np.zeros(points.shape[1])
    for shift in (0.0, 1 / 3, 2 / 3):
        grid = np.floor(place + shift)
        near = 1.0 - np.abs(2.0 * (place + shift - grid) - 1.0).max(axis=0)
        _, cube = np.unique(grid.T, axis=0, return_inverse=True)
        cube = cube.ravel()
        excess = np.zeros(cube.max() + 1)
        for c in range(len(excess)):
            members = cube == c
            w = weight[members] * near[members]
            if w.sum() <= 0:
                continue

            def spread(x, w=w, members=members):
                centre = (x[:, members] * w).sum(axis=1) / w.sum()
                return (w * ((x[:, members] - centre[:, None]) ** 2).sum(axis=0)).sum() / w.sum()
            excess[c] = max(spread(rest) - spread(points), 0.0)
        total += (near + 0.01) * excess[cube]
        share += near + 0.01
    return total / (share * cell**2)


def test_crowding_matches_its_formula_on_random_points():
    """The compiled grid (hashed cube numbering, moment sums) against the formula written out
    per cube, on points spread over many cubes, some crowded, some not."""
    from volskin_cli.proximity import crowding

    rng = np.random.default_rng(7)
    rest = rng.uniform(-1, 1, size=(3, 400))
    points = rest.copy()
    points[:, :200] *= 0.3  # half the points pressed together
    weight = rng.uniform(0.5, 1.5, size=400)
    for cell in (0.15, 0.4):
        want = _crowding_by_the_formula(rest, points, weight, cell)
        assert want.max() > 0.01 and (want == 0).any()
        np.testing.assert_allclose(crowding(rest, points, weight, cell), want,
                                   rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("axis", [1, 2])
def test_crowding_of_near_points_ignores_one_vastly_far(axis):
    """A point 1e20 away puts its cube index past the integers: the grid's extent must not
    wrap then (the other points' cubes would merge). They read what the formula gives."""
    from volskin_cli.proximity import crowding

    rng = np.random.default_rng(11)
    rest = rng.uniform(-1, 1, size=(3, 300))
    points = rest.copy()
    points[:, :150] *= 0.3
    points[axis, -1] = rest[axis, -1] = 1e20
    weight = rng.uniform(0.5, 1.5, size=300)
    want = _crowding_by_the_formula(rest, points, weight, 0.2)
    np.testing.assert_allclose(crowding(rest, points, weight, 0.2)[:-1], want[:-1],
                               rtol=1e-9, atol=1e-12)

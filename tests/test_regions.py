"""Precompute: welding, segmentation and its tie/merge rules, overrides, γ fields, save/load."""

from __future__ import annotations

import dataclasses
import io
import json

import meshgen
import numpy as np
import pytest

from volskin_cli.options import GammaMix, JointOverride, RegionOptions
from volskin_cli.regions import Precomputed, compute_fingerprint, degenerate_reason, prepare_mesh
from volskin_cli.volume import compute_volume


def prepare(mesh: meshgen.PolyMesh, **options) -> Precomputed:
    return prepare_mesh(**mesh.prepare_args(), options=RegionOptions(**options))


def one_hot(mesh: meshgen.PolyMesh, joint: np.ndarray, n_joints: int) -> meshgen.PolyMesh:
    """The same mesh hard-skinned to ``joint`` per point."""
    binds = np.tile(np.eye(4), (n_joints, 1, 1))
    binds[:, 3, 1] = np.arange(n_joints)
    return dataclasses.replace(
        mesh, joint_indices=joint[:, None], joint_weights=np.ones((len(joint), 1)),
        joint_names=tuple(f"j{j}" for j in range(n_joints)), bind_xforms=binds,
        parents=np.arange(n_joints) - 1)


@pytest.mark.parametrize("constraints", ["zones", "regions"])
def test_constraint_volumes_are_capped_and_add_up_to_the_mesh(constraints):
    mesh = meshgen.cylinder(10, 12, n_joints=3, blend=0.8, jitter=0.2)
    pre = prepare(mesh, constraints=constraints)
    assert pre.region_joints == ("j0", "j1", "j2")
    if constraints == "regions":
        np.testing.assert_array_equal(pre.face_constraints, pre.face_regions)
    reference = meshgen.reference_region_volumes(mesh.points, mesh, pre.face_constraints,
                                                 pre.num_constraints)
    np.testing.assert_allclose(pre.rest_volumes, reference, rtol=1e-12)
    tris = np.array([t[1:] for t in meshgen.fan_triangles(mesh)])
    whole = compute_volume(mesh.points, tris)
    assert pre.total_rest_volume == pytest.approx(whole, rel=1e-12)
    assert pre.rest_volumes.sum() == pytest.approx(whole, rel=1e-12)
    assert pre.shells.count == 1
    assert pre.shells.rest_volumes[0] == pytest.approx(whole, rel=1e-12)


def test_joint_zones_are_centred_on_joints_and_bounded_half_way_along_the_bones():
    """A point of bone k (from joint k at y = 2k) lies at t = y/2 − k along it: zone k while
    t < ½ with s = 2|t|, zone k + 1 beyond with s = 2|1 − t|; the leaf's s grows by 2/L per unit
    past its joint along the parent bone (L = 2). Checked through ``bulge = (4 s (1 − s))²``,
    on a tube as thick as its bones are long (projections, not distances)."""
    mesh = meshgen.cylinder(8, 32, n_joints=3, length=6.0, blend=0.0)
    pre = prepare(mesh, mix=GammaMix(0, 0, 1), min_region_faces=1)
    assert pre.constraint_joints == ("j0", "j1", "j2")
    y = mesh.points[:, 1]
    bone = np.minimum(np.floor(y / 2.0 + 1e-9).astype(int), 2)  # the dominant joint
    t = y / 2.0 - bone
    beyond = (bone < 2) & (t >= 0.5)
    zone = np.where(beyond, bone + 1, bone)
    s = np.where(beyond, 2 * np.abs(1 - t), 2 * np.abs(t))
    s[bone == 2] = 2 * np.abs(y[bone == 2] - 4.0) / 2.0
    s = np.clip(s, 0, 1)
    np.testing.assert_allclose(pre.gamma, (4 * s * (1 - s)) ** 2, atol=1e-12)
    # A face takes the zone most of its corners have; a 2/2 tie goes to the lower joint.
    expected = [min(set(zone[f]), key=lambda z: (-list(zone[f]).count(z), z))
                for f in mesh.polygons()]
    np.testing.assert_array_equal(pre.face_constraints, expected)


def test_seam_duplicates_are_welded_and_share_gamma():
    plain = prepare(meshgen.cylinder(8, 6, n_joints=2))
    seamed_mesh = meshgen.cylinder(8, 6, n_joints=2, seam=True)
    seamed = prepare(seamed_mesh)
    assert seamed.num_welded == plain.num_welded == seamed.num_points - 7
    np.testing.assert_allclose(seamed.rest_volumes, plain.rest_volumes, rtol=1e-12)
    seam = np.flatnonzero(np.isclose(seamed_mesh.points[:, 2], 0)
                          & (seamed_mesh.points[:, 0] > 0))
    assert len(seam) == 14  # 7 rings, original and duplicate
    partner = {tuple(np.round(seamed_mesh.points[i], 9)): [] for i in seam}
    for i in seam:
        partner[tuple(np.round(seamed_mesh.points[i], 9))].append(i)
    for a, b in partner.values():
        assert seamed.weld_map[a] == seamed.weld_map[b]
        assert seamed.gamma[a] == seamed.gamma[b]


def test_vertex_tie_goes_to_the_lowest_joint_index():
    mesh = meshgen.box()
    binds = np.tile(np.eye(4), (3, 1, 1))
    idx = np.tile([2, 0], (8, 1))
    w = np.full((8, 2), 0.5)
    mesh = dataclasses.replace(mesh, joint_indices=idx, joint_weights=w,
                               joint_names=("a", "b", "c"), bind_xforms=binds,
                               parents=np.array([-1, 0, 1]))
    pre = prepare(mesh, min_region_faces=1)
    assert pre.region_joints == ("a",)
    assert np.all(pre.face_regions == 0)


def test_face_tie_goes_to_the_lowest_joint_and_ignores_vertex_order():
    mesh = meshgen.cylinder(8, 16, length=4.0)
    y = mesh.points[:, 1]
    # Rings are 0.25 apart; the faces between y = 1.5 and 1.75 split 2/2 between j1 and j2.
    joint = np.where(y < 1.5 - 1e-9, 0, np.where(y < 1.75 - 1e-9, 1, 2))
    hard = one_hot(mesh, joint, 3)
    pre = prepare(hard, min_region_faces=1)
    centre = np.array([y[p].mean() for p in hard.polygons()])
    expected = np.where(centre < 1.5, 0, np.where(centre < 1.75, 1, 2))
    np.testing.assert_array_equal(pre.face_regions, expected)
    perm = np.random.default_rng(4).permutation(len(y))
    inverse = np.argsort(perm)
    shuffled = dataclasses.replace(hard, points=hard.points[perm], indices=inverse[hard.indices],
                                   joint_indices=hard.joint_indices[perm],
                                   joint_weights=hard.joint_weights[perm])
    np.testing.assert_array_equal(prepare(shuffled, min_region_faces=1).face_regions, expected)

    # j1 owns one ring of 8 faces and shares 8 edges with each neighbour: merges into j0.
    merged = prepare(hard, min_region_faces=9)
    assert merged.region_joints == ("j0", "j2")
    np.testing.assert_array_equal(merged.face_regions, np.where(centre < 1.75, 0, 1))


def test_small_region_merges_into_the_neighbour_it_shares_most_edges_with():
    mesh = meshgen.cylinder(8, 16, length=4.0)
    y, x = mesh.points[:, 1], mesh.points[:, 0]
    # j2 is a 2 × 2 patch on the j0/j1 border: 2 edges shared with j0, 6 with j1.
    joint = np.where(y < 2.0 - 1e-9, 0, 1)
    joint[(np.abs(y - 2.25) < 0.3) & (x > 0.5)] = 2
    pre = prepare(one_hot(mesh, joint, 3), min_region_faces=5)  # j2 owns 4 faces
    assert pre.region_joints == ("j0", "j1")
    raw = prepare(one_hot(mesh, joint, 3), min_region_faces=1)
    assert raw.region_joints == ("j0", "j1", "j2")
    assert np.all(pre.face_regions[raw.face_regions == 2] == 1)


def test_overrides_pin_exclude_merge_and_mix():
    mesh = meshgen.cylinder(8, 12, n_joints=3, blend=0.8)
    dominant = mesh.joint_indices[np.arange(len(mesh.points)),
                                  np.argmax(mesh.joint_weights, axis=1)]
    pinned = prepare(mesh, overrides={"j2": JointOverride(pin=True)}, constraints="regions")
    assert np.all(pinned.gamma[dominant == 2] == 0)
    assert np.all(pinned.gamma[dominant != 2] > 0)
    np.testing.assert_array_equal(pinned.region_pinned, [False, False, True])
    zones = prepare(mesh, overrides={"j2": JointOverride(pin=True)})
    assert np.all(zones.gamma[dominant == 2] == 0) and zones.gamma.max() > 0
    np.testing.assert_array_equal(zones.constraint_pinned,
                                  [j == "j2" for j in zones.constraint_joints])

    excluded = prepare(mesh, overrides={"j0": JointOverride(exclude=True)})
    assert excluded.region_joints == ("j1", "j2")
    base = prepare(mesh)
    np.testing.assert_array_equal(excluded.face_regions == -1, base.face_regions == 0)
    assert np.all(excluded.gamma[dominant == 0] == 0)

    merged = prepare(mesh, overrides={"j1": JointOverride(merge_into="j2")})
    assert merged.region_joints == ("j0", "j2")
    np.testing.assert_allclose(merged.rest_volumes.sum(), base.rest_volumes.sum(), rtol=1e-12)

    uniform = prepare(mesh, overrides={"j0": JointOverride(mix=GammaMix(1, 0, 0))},
                      constraints="regions")
    base_regions = prepare(mesh, constraints="regions")
    np.testing.assert_array_equal(uniform.gamma[dominant == 0], 1.0)
    np.testing.assert_array_equal(uniform.gamma[dominant == 1],
                                  base_regions.gamma[dominant == 1])

    with pytest.raises(ValueError, match="unknown joint"):
        prepare(mesh, overrides={"nope": JointOverride(pin=True)})
    with pytest.raises(ValueError, match="cycle"):
        prepare(mesh, overrides={"j1": JointOverride(merge_into="j2"),
                                 "j2": JointOverride(merge_into="j1")})
    with pytest.raises(ValueError, match="GammaMix"):
        GammaMix(0, 0, 0)


def test_joint_field_is_smooth_in_the_weights_peaking_at_one_per_region():
    """``(1 − Σ w²)²``: zero where one bone owns the skin, peaked at the 50/50 line with no
    kink there (``1 − max w`` creased the surface along it), flat where blending starts."""
    mesh = meshgen.cylinder(8, 24, n_joints=3, blend=0.9)
    pre = prepare(mesh, mix=GammaMix(0, 1, 0), constraints="regions")
    w = mesh.joint_weights / mesh.joint_weights.sum(axis=1, keepdims=True)
    field = (1 - (w**2).sum(axis=1)) ** 2
    dominant = mesh.joint_indices[np.arange(len(field)), np.argmax(mesh.joint_weights, axis=1)]
    for j in range(3):
        faces = [p for p, r in zip(mesh.polygons(), pre.face_regions) if r == j]
        peak = field[sorted({i for p in faces for i in p})].max()  # border included
        np.testing.assert_allclose(pre.gamma[dominant == j], field[dominant == j] / peak)
    assert not pre.constraint_fallback.any()


def test_bulge_follows_the_bone_and_the_leaf_extent():
    mesh = meshgen.cylinder(8, 16, n_joints=2, length=4.0, blend=0.0)
    pre = prepare(mesh, mix=GammaMix(0, 0, 1), constraints="regions")
    y = mesh.points[:, 1]
    lower = y < 2.0 - 1e-9
    t = y[lower] / 2.0  # j0 at y = 0, its child j1 at y = 2
    np.testing.assert_allclose(pre.gamma[lower], (4 * t * (1 - t)) ** 2, atol=1e-12)
    t = (y[~lower] - 2.0) / 2.0  # leaf j1: the region's extent along +y, 2..4
    np.testing.assert_allclose(pre.gamma[~lower], (4 * t * (1 - t)) ** 2, atol=1e-12)


def test_hard_skinned_gamma_is_never_all_zero_on_a_region():
    mesh = meshgen.cylinder(8, 12, n_joints=3, blend=0.0)
    default = prepare(mesh, constraints="regions")
    assert np.all(default.gamma >= 0.1 - 1e-12)
    assert not default.constraint_fallback.any()
    for constraints in ("regions", "zones"):
        joint_only = prepare(mesh, mix=GammaMix(0, 1, 0), constraints=constraints)
        assert joint_only.constraint_fallback.all()
        for r in range(joint_only.num_constraints):
            corners = np.unique(mesh.indices[np.repeat(joint_only.face_constraints,
                                                       mesh.counts) == r])
            assert joint_only.gamma[corners].max() > 0


def test_save_load_round_trip_and_fingerprint():
    mesh = meshgen.cylinder(8, 6, n_joints=2, blend=0.5)
    pre = prepare(mesh)
    loaded = Precomputed.from_bytes(pre.to_bytes())
    assert loaded.fingerprint == pre.fingerprint
    assert loaded.region_joints == pre.region_joints
    for name in ("gamma", "face_regions", "rest_volumes", "weld_map", "vertex_area"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(pre, name))
        assert not getattr(loaded, name).flags.writeable
    assert loaded.total_rest_volume == pre.total_rest_volume

    args = mesh.prepare_args()
    assert compute_fingerprint(**args) == pre.fingerprint
    assert prepare(mesh).fingerprint == pre.fingerprint
    renamed = dict(args, joint_names=("a", "b"))
    assert compute_fingerprint(**renamed) != pre.fingerprint
    flipped = dict(args, face_vertex_indices=args["face_vertex_indices"][::-1].copy())
    assert compute_fingerprint(**flipped) != pre.fingerprint
    assert prepare(mesh, min_region_faces=3).fingerprint != pre.fingerprint

    with np.load(io.BytesIO(pre.to_bytes())) as npz:
        arrays = dict(npz)
    meta = json.loads(arrays["meta"].tobytes())
    meta["format_version"] = 999
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    with pytest.raises(ValueError, match="format version"):
        Precomputed.from_bytes(buffer.getvalue())


def test_inputs_are_not_mutated_and_outputs_are_read_only():
    mesh = meshgen.cylinder(8, 6, n_joints=2, blend=0.5)
    args = {k: (v.copy() if isinstance(v, np.ndarray) else v)
            for k, v in mesh.prepare_args().items()}
    for v in args.values():
        if isinstance(v, np.ndarray):
            v.flags.writeable = False
    pre = prepare_mesh(**args)
    assert not pre.gamma.flags.writeable and not pre.face_regions.flags.writeable
    assert pre.face_regions.dtype == np.int32


def test_a_mesh_with_area_only_past_its_first_faces_is_not_degenerate():
    """The check looks at the first faces before all of them: area found only far along the
    face list still counts, and a mesh without any is still named."""
    sphere = meshgen.uv_sphere(40, 80)
    counts, indices = np.asarray(sphere.counts), np.asarray(sphere.indices)
    starts = np.cumsum(counts) - counts
    flat = indices.copy()
    flat[:starts[-1]] = indices[starts[:-1]].repeat(counts[:-1])  # all but the last: one point
    assert len(counts) > 3000
    assert degenerate_reason(sphere.points, counts, flat) is None
    flat[starts[-1]:] = indices[starts[-1]]
    assert "no face has area" in degenerate_reason(sphere.points, counts, flat)


def test_open_degenerate_and_unreferenced_input():
    box = meshgen.box((1.0, 2.0, 3.0))
    counts = np.r_[box.counts[1:], 3, 2]  # drop a quad (hole), add a degenerate and a 2-gon
    indices = np.r_[box.indices[4:], 0, 0, 1, 2, 3]
    points = np.vstack([box.points, [[9.0, 9.0, 9.0]]])  # one unreferenced point
    mesh = meshgen.PolyMesh(points, counts, indices, np.zeros((9, 1), int), np.ones((9, 1)),
                            ("root",), np.eye(4)[None], np.array([-1]))
    pre = prepare(mesh)
    assert pre.face_regions.shape == (7,)
    np.testing.assert_array_equal(pre.face_regions[-1], -1)
    np.testing.assert_allclose(pre.rest_volumes, [6.0], rtol=1e-12)
    assert pre.gamma[8] == 0

    empty = prepare_mesh(np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int),
                         np.zeros((0, 1), int), np.zeros((0, 1)), joint_names=("a",),
                         joint_bind_xforms=np.eye(4)[None], joint_parents=[-1])
    assert empty.region_joints == () and empty.total_rest_volume == 0.0


def test_invalid_input_is_refused():
    mesh = meshgen.cylinder(8, 4)
    args = mesh.prepare_args()
    with pytest.raises(ValueError, match="add up"):
        prepare_mesh(**dict(args, face_vertex_counts=args["face_vertex_counts"] + 1))
    with pytest.raises(ValueError, match="missing points"):
        prepare_mesh(**dict(args, face_vertex_indices=args["face_vertex_indices"] + 1000))
    with pytest.raises(ValueError, match="missing joint"):
        prepare_mesh(**dict(args, joint_indices=args["joint_indices"] + 5))


@pytest.mark.parametrize("tolerance", [0.0, 1e-6, 1e-3, 0.05])
def test_close_pairs_match_a_kd_tree(tolerance):
    """The weld's projection sweep finds exactly the pairs a k-d tree does (dense or stacked)."""
    from scipy.spatial import cKDTree

    from volskin_cli.regions import _close_pairs

    rng = np.random.default_rng(3)
    seeds = rng.random((200, 3))
    for points in (rng.random((3000, 3)), np.repeat(seeds, 3, axis=0) + 1e-9 * rng.random(
            (600, 3)), np.zeros((40, 3)), np.stack([np.zeros(500), rng.random(500),
                                                   np.zeros(500)], axis=1)):
        want = {tuple(sorted(p)) for p in cKDTree(points).query_pairs(tolerance)}
        assert {tuple(p) for p in _close_pairs(points, tolerance).tolist()} == want


def test_close_average_weights_edge_neighbours_by_inverse_rest_length():
    """The steering field's average (solver, method.md §6.3): each vertex's edge neighbours,
    weighted by one over their rest distance, summing to one; a sliver's short edge dominates."""
    mesh = meshgen.cylinder(8, 6, n_joints=2, blend=0.8, jitter=0.3)
    pre = prepare(mesh)
    points = pre.welded_points
    neighbours = {v: set() for v in range(pre.num_welded)}
    for a, b, c in pre.triangles:
        for u, v in ((a, b), (b, c), (c, a)):
            neighbours[u].add(v)
            neighbours[v].add(u)
    want = np.zeros((pre.num_welded, pre.num_welded))
    for v, around in neighbours.items():
        weights = {u: 1.0 / np.linalg.norm(points[u] - points[v]) for u in around}
        total = sum(weights.values())
        for u, w in weights.items():
            want[v, u] = w / total
    np.testing.assert_allclose(pre.close_average.toarray(), want, rtol=1e-12, atol=0)
    lengths = [np.linalg.norm(points[u] - points[v]) for v in neighbours for u in neighbours[v]]
    assert max(lengths) > 1.5 * min(lengths)  # the jitter makes the weights differ

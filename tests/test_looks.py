"""The default bake looks right (issue 8): the hybrid kernel, a round twist, an outward bulge
that leaves the inside of a bend alone, and normals that follow the corrected surface.

Every check recomputes what it asserts from the written files with plain numpy, so none of
it trusts volskin's own measures.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import KHRONOS, SAMPLES, USD_WG
from pxr import Usd, UsdGeom
from scipy.spatial import cKDTree

from volskin_cli.formats import ReadOptions, read_scene
from volskin_cli.model import DUAL_QUATERNION, HYBRID, LINEAR
from volskin_cli.skinning import JointPairs, NativeSkinner


def baked(path, prim_path=None):
    """(T, V, 3) points, (T, N, 3) normals or None, counts and indices of one written mesh."""
    stage = Usd.Stage.Open(str(path))
    mesh = (UsdGeom.Mesh.Get(stage, prim_path) if prim_path else
            next(UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)))
    times = mesh.GetPointsAttr().GetTimeSamples()
    points = np.array([np.array(mesh.GetPointsAttr().Get(t), np.float64) for t in times])
    attr = mesh.GetNormalsAttr()
    normals = (np.array([np.array(attr.Get(t), np.float64) for t in times])
               if attr.HasAuthoredValue() else None)
    return (points, normals, np.array(mesh.GetFaceVertexCountsAttr().Get()),
            np.array(mesh.GetFaceVertexIndicesAttr().Get()))


def bake_pair(cli, source, tmp_path, *extra):
    out, plain = tmp_path / "default.usdc", tmp_path / "plain.usdc"
    assert cli("bake", source, out, "-q", *extra).returncode == 0
    assert cli("bake", source, plain, "-q", "--method", "none").returncode == 0
    return out, plain


def mesh_of(source):
    return read_scene(source, ReadOptions()).meshes[0]


def test_twist_weight_is_one_for_a_twist_and_zero_for_a_bend():
    twist = JointPairs(mesh_of(SAMPLES / "candy_wrapper.usda"))
    blended = mesh_of(SAMPLES / "candy_wrapper.usda").joint_weights.min(axis=1) > 0
    weights = twist.twist(len(mesh_of(SAMPLES / "candy_wrapper.usda").times) - 1)
    assert blended.any() and weights[blended].min() > 0.99
    assert np.all(weights[~blended] == 0)  # one influence: nothing to blend
    assert np.all(twist.twist(0) == 0)  # the rest pose
    elbow = mesh_of(SAMPLES / "elbow.usda")
    assert np.abs(JointPairs(elbow).twist(len(elbow.times) - 1)).max() < 1e-6


def test_twist_is_float_zero_where_no_pair_of_influences_has_weight():
    """Every point skinned to one joint, though two slots are listed: no weighted pair, so
    no twist anywhere (and floats, as the hybrid blend needs)."""
    elbow = mesh_of(SAMPLES / "elbow.usda")
    weights = elbow.joint_weights.copy()
    weights[:, 1:] = 0.0
    weights[:, 0] = 1.0
    single = dataclasses.replace(elbow, joint_weights=weights)
    twist = JointPairs(single).twist(len(single.times) - 1)
    assert twist.dtype == np.float64 and not twist.any()


def test_hybrid_is_linear_blending_bit_for_bit_where_nothing_twists():
    elbow = mesh_of(SAMPLES / "elbow.usda")
    hybrid, linear = NativeSkinner(elbow, HYBRID), NativeSkinner(elbow, LINEAR)
    for frame in range(len(elbow.times)):
        np.testing.assert_array_equal(hybrid.skin_points(frame), linear.skin_points(frame))


@pytest.mark.parametrize("source, shapes", [(SAMPLES / "candy_wrapper.usda", False),
                                            (SAMPLES / "candy_wrapper.usda", True),
                                            (KHRONOS / "CesiumMan.gltf", False)])
def test_hybrid_is_the_twist_weighted_blend_of_usdskels_two_kernels(source, shapes):
    """Where points twist the hybrid is ``l + β (d − l)`` of UsdSkel's linear and dual-quaternion
    kernels run over the whole mesh, bit for bit, whether few points twist (the candy wrapper:
    a fifth, skinned on their own) or most (CesiumMan), and when blend shapes move the points
    before skinning (``posed_rest_points``, a different rest shape every frame)."""
    mesh = mesh_of(source)
    if shapes:
        wave = np.sin(np.arange(len(mesh.times))[:, None, None] * 0.3
                      + mesh.rest_points[None] * 2.0).astype(np.float32)
        mesh = dataclasses.replace(mesh, posed_rest_points=mesh.rest_points[None] + 0.05 * wave)
    hybrid, pairs = NativeSkinner(mesh, HYBRID), JointPairs(mesh)
    linear, dual = NativeSkinner(mesh, LINEAR), NativeSkinner(mesh, DUAL_QUATERNION)
    shares = []
    for frame in range(0, len(mesh.times), 5):
        beta = pairs.twist(frame)
        plain, twisted = linear.skin_points(frame), dual.skin_points(frame)
        want = plain.copy()
        on = beta > 0
        want[on] = plain[on] + beta[on, None] * (twisted[on].astype(np.float64) - plain[on])
        np.testing.assert_array_equal(hybrid.skin_points(frame), want)
        shares.append(on.mean())
    assert max(shares) > 0.1


def test_joint_bends_point_into_the_bend_on_both_sides_of_the_joint():
    """The elbow bends 120° about +Z, its forearm (+X at rest) swinging towards +Y: the inside
    of the bend is +Y at bind time on both sides of the joint."""
    elbow = mesh_of(SAMPLES / "elbow.usda")
    bends = JointPairs(elbow).bends(len(elbow.times) - 1)
    np.testing.assert_allclose(bends[0], 0.0)  # the root joint has no parent
    parent_side, child_side = bends[1]
    # Two unit bones at 60° to each other: the sum is 2 cos 30° long.
    for side in (parent_side, child_side):
        assert np.linalg.norm(side) == pytest.approx(np.sqrt(3), rel=1e-6)
        assert side[1] > 0.45 and abs(side[2]) < 1e-9
    np.testing.assert_allclose(parent_side, [-1.5, np.sqrt(3) / 2, 0.0], atol=1e-6)
    np.testing.assert_allclose(child_side, [1.5, np.sqrt(3) / 2, 0.0], atol=1e-6)


def ring_areas(points, sides, rings):
    """Shoelace area of every ring of the generated tube, across its axis (+X)."""
    ring = points[:(rings + 1) * sides].reshape(rings + 1, sides, 3)
    y, z = ring[..., 1], ring[..., 2]
    return 0.5 * np.abs(np.sum(y * np.roll(z, -1, 1) - np.roll(y, -1, 1) * z, axis=1))


def test_the_candy_wrapper_stays_round(cli, tmp_path):
    source = SAMPLES / "candy_wrapper.usda"
    out, plain = bake_pair(cli, source, tmp_path)
    stage = Usd.Stage.Open(str(source))
    rest = np.array(UsdGeom.Mesh.Get(stage, "/Character/Arm").GetPointsAttr().Get(), np.float64)
    at_rest = ring_areas(rest, 16, 32)
    ours, _, _, _ = baked(out)
    skinned, _, _, _ = baked(plain)
    assert (ring_areas(skinned[-1], 16, 32) / at_rest).min() < 0.05  # linear blending pinches
    ratio = ring_areas(ours[-1], 16, 32) / at_rest
    assert ratio.min() >= 0.9 and ratio.max() <= 1.1, ratio


def test_the_elbow_bulges_outward_and_leaves_the_inside_of_the_bend(cli, tmp_path):
    out, plain = bake_pair(cli, SAMPLES / "elbow.usda", tmp_path)
    ours, _, counts, indices = baked(out)
    skinned, _, _, _ = baked(plain)
    rest = skinned[0]
    x, d = skinned[-1], ours[-1] - skinned[-1]
    quads = indices.reshape(-1)[:4 * np.sum(counts == 4)].reshape(-1, 4)
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    face = np.cross(x[tris[:, 1]] - x[tris[:, 0]], x[tris[:, 2]] - x[tris[:, 0]])
    normal = np.zeros_like(x)
    for k in range(3):
        np.add.at(normal, tris[:, k], face)
    along = np.einsum("ij,ij->i", d, normal)  # × twice the vertex area, by construction
    assert along[along > 0].sum() >= 0.9 * np.abs(along).sum()
    near = np.abs(rest[:, 0] - 1.0) < 0.25  # the elbow joint sits at x = 1
    inside, outside = near & (rest[:, 1] > 0.2), near & (rest[:, 1] < -0.2)
    moved = np.linalg.norm(d, axis=1)
    assert moved[outside].max() > 0
    assert moved[inside].max() < 0.25 * moved[outside].max()


def smooth_vertices(rest_points, rest_normals):
    """Each point's smooth vertex, as a list of points: those at its rest place (1e-6 of the
    size) whose authored rest normal agrees with its own to 1e-3 (copies of one normal)."""
    size = np.linalg.norm(np.ptp(rest_points, axis=0))
    unit = rest_normals / np.linalg.norm(rest_normals, axis=1, keepdims=True)
    tree = cKDTree(rest_points)
    return [[j for j in tree.query_ball_point(p, 1e-6 * size)
             if np.linalg.norm(unit[j] - unit[i]) <= 1e-3] for i, p in enumerate(rest_points)]


def smooth_normals(points, counts, indices, groups):
    """Area-weighted normal of every point over the fan triangles of its smooth vertex."""
    fans = [(polygon[0], polygon[k], polygon[k + 1])
            for polygon in np.split(np.asarray(indices), np.cumsum(counts)[:-1])
            for k in range(1, len(polygon) - 1)]
    a, b, c = np.array(fans).T
    n = np.cross(points[b] - points[a], points[c] - points[a])
    per_point = np.zeros_like(points)
    for corner in (a, b, c):
        np.add.at(per_point, corner, n)
    out = np.array([per_point[group].sum(axis=0) for group in groups])
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)


def angles(a, b):
    cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


@pytest.mark.parametrize("asset", ["CesiumMan", "RiggedFigure"])
def test_authored_normals_follow_the_corrected_surface(asset, cli, tmp_path):
    """How far each written normal leans from its surface is what plain skinning wrote, at
    every smooth vertex (one place, one authored normal: RiggedFigure is faceted, so each
    place has copies of one normal on its flat patches, and CesiumMan has UV seams)."""
    source = KHRONOS / f"{asset}.gltf"
    out, plain = bake_pair(cli, source, tmp_path)
    ours, normals, counts, indices = baked(out)
    skinned, plain_normals, _, _ = baked(plain)
    assert normals is not None and normals.shape == ours.shape
    rest = mesh_of(source)
    groups = smooth_vertices(rest.rest_points.astype(np.float64),
                             np.asarray(rest.normals, np.float64))
    copies = [(i, j) for i, group in enumerate(groups) for j in group if j > i]
    assert copies  # both assets have copies of one normal at one place
    first, second = np.array(copies).T
    worst_shift, worst_lean = 0.0, 0.0
    for frame in range(0, len(ours), 5):
        lean = angles(normals[frame], smooth_normals(ours[frame], counts, indices, groups))
        plain_lean = angles(plain_normals[frame],
                            smooth_normals(skinned[frame], counts, indices, groups))
        worst_lean = max(worst_lean, np.percentile(np.abs(lean - plain_lean), 99))
        worst_shift = max(worst_shift, angles(normals[frame], plain_normals[frame]).max())
        # Copies of one normal stay one normal: a smooth surface gets one shading direction.
        assert angles(normals[frame, first], normals[frame, second]).max() < 0.01
    assert worst_lean < 0.05
    assert worst_shift > 1.0  # the correction did tilt the surface, and the normals with it
    if asset != "CesiumMan":
        return
    skinned_out = tmp_path / "skinned.usdc"
    assert cli("bake", KHRONOS / "CesiumMan.gltf", skinned_out, "-q", "--normals",
               "skinned").returncode == 0
    _, kept, _, _ = baked(skinned_out)
    np.testing.assert_allclose(kept, plain_normals, rtol=0, atol=1e-6)


def triangle_normals(points, counts, indices):
    """(T, F, 3) unit normals of every polygon's fan triangles and (T, F) their areas."""
    tris = []
    offset = 0
    for count in counts:
        polygon = indices[offset:offset + count]
        offset += count
        tris += [(polygon[0], polygon[k], polygon[k + 1]) for k in range(1, count - 1)]
    a, b, c = (points[:, np.array(tris)[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    area = np.linalg.norm(n, axis=-1, keepdims=True)
    return n / np.maximum(area, 1e-300), area[..., 0] / 2


@pytest.mark.parametrize("path", [USD_WG / "RiggedFigure.usdz", KHRONOS / "CesiumMan.gltf"],
                         ids=["RiggedFigureUSD", "CesiumMan"])
def test_slivers_are_not_turned_over(path, cli, tmp_path):
    """No triangle turns by more than 75° against the skinned surface the correction starts
    from (RiggedFigure's shoulder has slivers 0.012 wide between 0.1-long edges; before
    neighbours were weighted by closeness they turned by 88°). Triangles that skinning itself
    crushed (below a quarter of their median area over the frames) have no direction to keep."""
    out, base = tmp_path / "default.usdc", tmp_path / "base.usdc"
    assert cli("bake", path, out, "-q").returncode == 0
    assert cli("bake", path, base, "-q", "--method", "none", "--skinning", "hybrid").returncode == 0
    ours, _, counts, indices = baked(out)
    skinned, _, _, _ = baked(base)
    assert np.abs(ours - skinned).max() > 0
    (normal, _), (base_normal, area) = (triangle_normals(p, counts, indices)
                                        for p in (ours, skinned))
    kept = area >= 0.25 * np.median(area, axis=0)
    cos = np.einsum("tij,tij->ti", normal, base_normal)[kept]
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 75.0


def test_a_round_twist_must_change_by_half_an_edge_per_frame(cli, tmp_path):
    """Why issue 8's 0.30-edge limit on the frame-to-frame change of D = X − X_plain cannot hold
    on its twist tube (48 × 60, 180° in 24 frames): plain skinning puts the 50/50 ring at radius
    r cos(θ/2), a round ring keeps r, so the radial gap alone grows by r (cos(θ_t/2) −
    cos(θ_t+1/2)), about 0.52 local edge lengths at the last frame, and the default bake, which
    keeps the ring round, changes at least that much."""
    from make_samples import Character, write_character

    source = write_character(tmp_path / "twist.usda", Character(
        bones=2, bend_degrees=0.0, twist_degrees=180.0, rings=60, sides=48, blend=0.5, frames=24,
        length=2.0))
    out, plain = bake_pair(cli, source, tmp_path)
    ours, _, counts, indices = baked(out)
    skinned, _, _, _ = baked(plain)
    stage = Usd.Stage.Open(str(source))
    rest = np.array(UsdGeom.Mesh.Get(stage, "/Character/Arm").GetPointsAttr().Get(), np.float64)
    edges = set()
    offset = 0
    for count in counts:
        polygon = indices[offset:offset + count]
        offset += count
        edges |= {tuple(sorted((polygon[k], polygon[(k + 1) % count]))) for k in range(count)}
    edges = np.array(sorted(edges))
    length = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    edge = (np.bincount(edges.ravel(), np.repeat(length, 2), len(rest))
            / np.maximum(np.bincount(edges.ravel(), minlength=len(rest)), 1))
    radius = np.hypot(rest[:, 1], rest[:, 2])
    ring = np.abs(rest[:, 0] - 1.0) < 1e-6  # the 50/50 ring at the twisting joint
    assert ring.sum() == 48 and np.allclose(radius[ring], 0.25)
    gap = radius - np.hypot(skinned[..., 1], skinned[..., 2])
    theta = np.radians(180.0) * np.arange(24) / 23
    analytic = 0.25 * np.abs(np.diff(np.cos(theta / 2)))
    measured = np.abs(np.diff(gap[:, ring], axis=0)).max(axis=1)
    np.testing.assert_allclose(measured, analytic, rtol=0.02, atol=1e-4)
    bound = (analytic / edge[ring].mean()).max()
    assert 0.5 < bound < 0.55
    change = np.linalg.norm(np.diff(ours - skinned, axis=0), axis=2) / edge
    assert change[:, ring].max() >= 0.99 * bound


def test_smooth_vertices_join_copies_of_one_normal_and_keep_hard_edges():
    """Two faceted triangles meet along an edge whose points are split (0 ≡ 3, 2 ≡ 4). With one
    authored normal on both sides (to float noise), the split points are one smooth vertex and
    get the normal of both faces; with a hard edge (two normals), each side keeps its own."""
    from volskin_cli.normals import smooth_fans

    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [0, 1, 0], [-1, 0, 1]], float)
    counts, indices = np.array([3, 3]), np.array([0, 1, 2, 3, 4, 5])
    place = np.array([0, 1, 2, 0, 2, 3])
    face_a = np.cross(points[1] - points[0], points[2] - points[0])
    face_b = np.cross(points[4] - points[3], points[5] - points[3])

    def unit(v):
        return v / np.linalg.norm(v)

    one = np.tile([0.0, 0.0, 1.0], (6, 1)) + 1e-7 * np.arange(18).reshape(6, 3)
    normals = smooth_fans(counts, indices, place, one, face_varying=False).normals(points)
    for k in (0, 2, 3, 4):
        np.testing.assert_allclose(normals[k], unit(face_a + face_b), atol=1e-12)
    hard = np.array([[0, 0, 1]] * 3 + [[1, 0, 0]] * 3, float)
    normals = smooth_fans(counts, indices, place, hard, face_varying=False).normals(points)
    for k in (0, 2):
        np.testing.assert_allclose(normals[k], unit(face_a), atol=1e-12)
    for k in (3, 4):
        np.testing.assert_allclose(normals[k], unit(face_b), atol=1e-12)
    # Face-varying: one normal per corner (here the corners are the points, in order).
    corners = smooth_fans(counts, indices, place, hard, face_varying=True).normals(points)
    np.testing.assert_allclose(corners[[0, 3]], [unit(face_a), unit(face_b)], atol=1e-12)


def test_smooth_vertex_normals_sum_every_corner_in_triangle_order():
    """The smooth vertices' normals against the plain sum (each fan triangle's doubled-area
    normal added to its corners' smooth vertex, triangle by triangle), bit for bit, so the
    bake's turned normals do not depend on how the sum is taken. Random polygons of 3 to 6
    sides with repeated points, so some triangles have two corners in one smooth vertex
    (counted twice); the smooth vertices are known by construction (points of one label share
    a place and an authored normal, other labels' normals differ); vertex and face-varying."""
    from volskin_cli.normals import fan_triangles, smooth_fans

    rng = np.random.default_rng(8)
    points = rng.standard_normal((40, 3))
    counts = rng.integers(3, 7, 60)
    indices = rng.integers(0, 40, counts.sum())
    label = rng.integers(0, 25, 40)  # a point's smooth vertex
    place = rng.integers(0, 12, 25)[label]  # labels share places, never their normals
    for face_varying in (False, True):
        group = label[indices] if face_varying else label
        authored = rng.standard_normal((25, 3))[group]
        normals = smooth_fans(counts, indices, place, authored, face_varying).normals(points)
        triangles = fan_triangles(counts, np.arange(counts.sum()))
        corners = group[triangles] if face_varying else group[indices[triangles]]
        a, b, c = (points[indices[triangles[:, k]]] for k in range(3))
        e, f = b - a, c - a
        sums = np.zeros((25, 3))
        for t in range(len(triangles)):
            face = np.array([e[t, 1] * f[t, 2] - e[t, 2] * f[t, 1],
                             e[t, 2] * f[t, 0] - e[t, 0] * f[t, 2],
                             e[t, 0] * f[t, 1] - e[t, 1] * f[t, 0]])
            for corner in corners[t]:
                sums[corner] += face
        length = np.sqrt(np.einsum("ij,ij->i", sums, sums))
        inverse = np.divide(1.0, length, out=np.zeros_like(length), where=length > 0)
        np.testing.assert_array_equal(normals, (sums * inverse[:, None])[group])

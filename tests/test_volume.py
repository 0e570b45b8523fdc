"""Closed-mesh and capped-region volumes against closed forms and finite differences."""

from __future__ import annotations

import meshgen
import numpy as np
import pytest

from volskin_cli.volume import CappedVolumes, compute_volume, compute_volume_gradient


def triangles(mesh: meshgen.PolyMesh) -> np.ndarray:
    return np.array([t[1:] for t in meshgen.fan_triangles(mesh)])


def central_difference(points, tris, i, axis, h):
    plus, minus = points.copy(), points.copy()
    plus[i, axis] += h
    minus[i, axis] -= h
    return (compute_volume(plus, tris) - compute_volume(minus, tris)) / (2 * h)


def test_box_volume_and_face_gradient():
    size = (2.0, 3.0, 0.5)
    mesh = meshgen.box(size, origin=(10.0, -4.0, 7.0))
    tris = triangles(mesh)
    assert compute_volume(mesh.points, tris) == pytest.approx(np.prod(size), rel=1e-13)
    grad = compute_volume_gradient(mesh.points, tris)
    # Pushing the whole +x face out by h adds h * sy * sz, whatever the triangulation.
    plus_x = mesh.points[:, 0] > 11.0
    np.testing.assert_allclose(grad[plus_x, 0].sum(), size[1] * size[2], rtol=1e-13)
    np.testing.assert_allclose(grad[~plus_x, 0].sum(), -size[1] * size[2], rtol=1e-13)
    np.testing.assert_allclose(grad.sum(axis=0), 0.0, atol=1e-12)


def test_tetrahedron_gradient_is_a_third_of_the_opposite_face_area():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(4, 3))
    if np.linalg.det(pts[1:] - pts[0]) < 0:
        pts[[1, 2]] = pts[[2, 1]]
    mesh = meshgen.tetrahedron(pts)
    tris = triangles(mesh)
    assert compute_volume(pts, tris) == pytest.approx(np.linalg.det(pts[1:] - pts[0]) / 6)
    grad = compute_volume_gradient(pts, tris)
    for i in range(4):
        a, b, c = pts[[j for j in range(4) if j != i]]
        normal = np.cross(b - a, c - a)
        to_vertex = pts[i] - a
        inward = normal if normal @ to_vertex > 0 else -normal  # towards vertex i
        area = np.linalg.norm(normal) / 2
        np.testing.assert_allclose(grad[i], area / 3 * inward / np.linalg.norm(inward),
                                   rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize(("n_lat", "n_lon"), [(3, 4), (8, 12), (64, 128)])
def test_uv_sphere_volume_closed_form(n_lat, n_lon):
    mesh = meshgen.uv_sphere(n_lat, n_lon, radius=1.7)
    tris = triangles(mesh)
    vol = compute_volume(mesh.points, tris)
    assert vol == pytest.approx(meshgen.uv_sphere_volume(n_lat, n_lon, 1.7), rel=1e-12)
    if n_lat >= 64:
        assert vol == pytest.approx(4 / 3 * np.pi * 1.7**3, rel=2e-3)
    # Euler's relation for a degree-3 homogeneous function: Σ p·∇V = 3V.
    grad = compute_volume_gradient(mesh.points, tris)
    assert np.einsum("ij,ij->", mesh.points, grad) == pytest.approx(3 * vol, rel=1e-12)


@pytest.mark.parametrize("make", [lambda: meshgen.box((1, 2, 3)),
                                  lambda: meshgen.uv_sphere(5, 7),
                                  lambda: meshgen.cylinder(7, 5, jitter=0.3)])
def test_gradient_matches_finite_differences_exactly(make):
    """V is affine in each coordinate, so even a large central difference is exact."""
    mesh = make()
    rng = np.random.default_rng(2)
    pts = mesh.points + rng.normal(scale=0.1, size=mesh.points.shape)
    tris = triangles(mesh)
    grad = compute_volume_gradient(pts, tris)
    for i in range(len(pts)):
        for axis in range(3):
            fd = central_difference(pts, tris, i, axis, h=0.5)
            assert fd == pytest.approx(grad[i, axis], rel=1e-9, abs=1e-12)
    # Trilinearity over all x at once: V(x + u, y, z) = V + <∇x V, u>.
    u = np.zeros_like(pts)
    u[:, 0] = rng.normal(size=len(pts))
    assert compute_volume(pts + u, tris) == pytest.approx(
        compute_volume(pts, tris) + grad[:, 0] @ u[:, 0], rel=1e-12)


def split_cylinder(n_regions=3):
    mesh = meshgen.cylinder(9, 6, length=3.0, jitter=0.2)
    tris = triangles(mesh)
    face_centre_y = np.array([mesh.points[p, 1].mean() for p in mesh.polygons()])
    face_regions = np.minimum((face_centre_y / 3.0 * n_regions).astype(int), n_regions - 1)
    tri_face = np.array([t[0] for t in meshgen.fan_triangles(mesh)])
    return mesh, tris, face_regions, tri_face


def assert_capped_volumes_exact_additive_intrinsic(mesh, tris, face_regions, tri_face, pts):
    """Against the loop reference; summing to the closed volume; unchanged by a far
    translation and a rotation."""
    caps = CappedVolumes.build(tris, face_regions[tri_face], 3, len(pts))
    vols = caps.volumes(pts)
    np.testing.assert_allclose(
        vols, meshgen.reference_region_volumes(pts, mesh, face_regions, 3), rtol=1e-12)
    assert vols.sum() == pytest.approx(compute_volume(pts, tris), rel=1e-12)
    rot = meshgen.rotation((1, 2, 3), 0.7)
    np.testing.assert_allclose(caps.volumes(pts @ rot + 1e4), vols, rtol=1e-9)


def test_capped_region_volumes_match_reference_and_add_up():
    mesh, tris, face_regions, tri_face = split_cylinder()
    rng = np.random.default_rng(3)
    pts = mesh.points + rng.normal(scale=0.05, size=mesh.points.shape)
    assert_capped_volumes_exact_additive_intrinsic(mesh, tris, face_regions, tri_face, pts)


def test_capped_region_gradients_match_finite_differences():
    mesh, tris, face_regions, tri_face = split_cylinder()
    caps = CappedVolumes.build(tris, face_regions[tri_face], 3, len(mesh.points))
    pts = mesh.points
    vols, grads = caps.volumes_and_gradients(pts)
    np.testing.assert_allclose(vols, caps.volumes(pts), rtol=1e-14)
    for r in range(3):
        dense = caps.dense_gradient(grads, r)
        for i in range(0, len(pts), 3):
            for axis in range(3):
                plus, minus = pts.copy(), pts.copy()
                plus[i, axis] += 0.3
                minus[i, axis] -= 0.3
                fd = (caps.volumes(plus)[r] - caps.volumes(minus)[r]) / 0.6
                assert fd == pytest.approx(dense[i, axis], rel=1e-9, abs=1e-12)


def test_holes_are_capped_and_empty_input_is_harmless():
    mesh = meshgen.box((1.0, 2.0, 3.0))
    tris = triangles(mesh)[2:]  # drop the x = 0 quad: a square hole, capped flat
    caps = CappedVolumes.build(tris, np.zeros(len(tris), int), 1, 8)
    assert caps.volumes(mesh.points)[0] == pytest.approx(6.0, rel=1e-13)
    empty = CappedVolumes.build(np.zeros((0, 3), int), np.zeros(0, int), 2, 5)
    vols, grads = empty.volumes_and_gradients(np.ones((5, 3)))
    np.testing.assert_array_equal(vols, [0.0, 0.0])
    assert grads.shape == (0, 3)


def test_region_volumes_add_up_where_three_regions_meet():
    """Longitude sectors of a sphere meet at both poles: the caps must still cancel."""
    mesh = meshgen.uv_sphere(8, 12)
    tris = np.array([t[1:] for t in meshgen.fan_triangles(mesh)])
    tri_face = np.array([t[0] for t in meshgen.fan_triangles(mesh)])
    offsets = np.concatenate([[0], np.cumsum(mesh.counts)[:-1]])
    centres = np.array([mesh.points[mesh.indices[o:o + c]].mean(axis=0)
                        for o, c in zip(offsets, mesh.counts)])
    face_regions = (((np.arctan2(centres[:, 1], centres[:, 0]) + np.pi) / (2 * np.pi / 3))
                    .astype(int) % 3)
    rng = np.random.default_rng(5)
    pts = mesh.points + rng.normal(scale=0.02, size=mesh.points.shape)
    assert_capped_volumes_exact_additive_intrinsic(mesh, tris, face_regions, tri_face, pts)


def test_paired_units_give_every_triangle_normal_and_vertex_sum():
    """Quads pair into one unit; the unit normals still give each input triangle its own."""
    mesh, tris, face_regions, tri_face = split_cylinder()
    caps = CappedVolumes.build(tris, face_regions[tri_face], 3, len(mesh.points))
    assert caps.num_input_units < len(tris)
    rng = np.random.default_rng(7)
    pts = mesh.points + rng.normal(scale=0.05, size=mesh.points.shape)
    _, normals = caps.volumes_and_normals(pts)
    a, b, c = (pts[tris[:, k]] for k in range(3))
    want = np.cross(b - a, c - a)
    n_units, n_in = caps.num_units, caps.num_input_units
    got = np.zeros_like(want)
    for slot, start in enumerate((n_units, 2 * n_units)):
        real = caps.unit_triangles[slot] >= 0
        got[caps.unit_triangles[slot][real]] = normals[:, start:start + n_in][:, real].T
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)
    sums = np.zeros_like(pts)
    np.add.at(sums, tris.ravel(), np.repeat(want, 3, axis=0))
    np.testing.assert_allclose(caps.normal_sums(normals).T, sums, rtol=1e-12, atol=1e-13)
    moved = pts.copy()
    moved[tris[0, 0]] = b[0] + c[0] - a[0]  # across the opposite edge: triangle 0 flips
    a2, b2, c2 = (moved[tris[:, k]] for k in range(3))
    reference = np.flatnonzero(np.einsum("ij,ij->i", want, np.cross(b2 - a2, c2 - a2)) < 0)
    got = caps.flipped_triangles(normals, caps.volumes_and_normals(moved)[1])
    assert 0 in reference
    np.testing.assert_array_equal(np.sort(got), reference)


def test_region_volumes_along_a_field_are_the_cubics():
    """A box scaled about its centre by 1 + λ holds (1 + λ)³ V: coefficients V (1, 3, 3, 1);
    along any field each capped region's cubic is the loop reference's volume at the step."""
    size = (2.0, 3.0, 0.5)
    box = meshgen.box(size, origin=(10.0, -4.0, 7.0))
    caps = CappedVolumes.build(triangles(box), np.zeros(len(triangles(box)), int), 1,
                               len(box.points))
    ext = caps.centred(box.points)
    np.testing.assert_allclose(caps.cubics(ext, ext)[:, 0], np.prod(size) * np.array(
        [1.0, 3.0, 3.0, 1.0]), rtol=1e-13)

    mesh, tris, face_regions, tri_face = split_cylinder()
    caps = CappedVolumes.build(tris, face_regions[tri_face], 3, len(mesh.points))
    field = np.random.default_rng(5).normal(scale=0.2, size=mesh.points.shape)
    ext = caps.centred(mesh.points)
    moving = np.empty_like(ext)
    moving[:, :len(field)] = field.T
    caps.extend(field.T, moving)
    cubics = caps.cubics(ext, moving)
    for step in (-1.5, 0.4, 2.0):
        want = meshgen.reference_region_volumes(mesh.points + step * field, mesh, face_regions, 3)
        np.testing.assert_allclose(np.polyval(cubics[::-1], step), want, rtol=1e-12)


@pytest.mark.parametrize("labels, count", [([0, 1, 2, 0], 2), ([0, -1], 2), (list(range(13)), 2)])
def test_group_labels_a_compiled_sum_cannot_hold_are_refused(labels, count):
    """Sums by shell are taken in the compiled passes, which read no bounds: a label outside
    ``[0, count)`` or more labels than units is a ValueError, for volumes and cubics alike.
    The box's shell volume by one valid label is its closed-form volume."""
    mesh = meshgen.box((2.0, 3.0, 4.0))
    tris = triangles(mesh)
    caps = CappedVolumes.build(tris, np.zeros(len(tris), np.int64), 1, len(mesh.points))
    ext = caps.centred(np.asarray(mesh.points, np.float64))
    for pass_ in (lambda g: caps.pass_volumes(ext, None, g),
                  lambda g: caps.cubics(ext, np.zeros_like(ext), g)):
        with pytest.raises(ValueError, match="groups"):
            pass_((np.array(labels, np.int64), count))
    _, held = caps.pass_volumes(ext, None, (np.zeros(caps.num_input_units, np.int64), 1))
    assert held[0] == pytest.approx(24.0, rel=1e-12)

"""correctives.py on its own: the inverse skin and the shells it keeps, against plain formulas."""

from __future__ import annotations

import numpy as np

from volskin_cli.correctives import Part, bind_space_corrections, compress

TETRAHEDRON = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])


def linear_blend(points: np.ndarray, xforms: np.ndarray, joints: np.ndarray,
                 weights: np.ndarray) -> np.ndarray:
    """glTF's skin, one point and one influence at a time (Gf row form: [p, 1] · M)."""
    result = np.zeros_like(points)
    for v, point in enumerate(points):
        for joint, weight in zip(joints[v], weights[v], strict=True):
            result[v] += weight * (np.append(point, 1.0) @ xforms[joint])[:3]
    return result


def random_part(rng, frames: int = 3, points: int = 4, triangles=TETRAHEDRON):
    xforms = np.tile(np.eye(4), (frames, 3, 1, 1))
    xforms[:, :, :3, :3] += 0.3 * rng.standard_normal((frames, 3, 3, 3))
    xforms[:, :, 3, :3] = rng.standard_normal((frames, 3, 3))
    joints = rng.integers(0, 3, (points, 2))
    weights = rng.random((points, 2))
    weights /= weights.sum(axis=1, keepdims=True)
    pre = rng.standard_normal((points, 3))
    wanted = 0.1 * rng.standard_normal((frames, points, 3))
    corrected = np.array([linear_blend(pre + wanted[t], xforms[t], joints, weights)
                          for t in range(frames)])
    return Part(corrected, pre, xforms, joints, weights, triangles), wanted


def test_the_corrections_undo_the_linear_skin():
    part, wanted = random_part(np.random.default_rng(7))
    np.testing.assert_allclose(bind_space_corrections(part), wanted, atol=1e-9)


def test_a_zero_tolerance_keeps_every_frame_and_only_closed_pieces_are_shells():
    part, _ = random_part(np.random.default_rng(3))
    assert [len(s) for s in part.shells()] == [4]
    result = compress([part], 0.0)
    assert result.count == 3 and result.error < 1e-6
    open_part, _ = random_part(np.random.default_rng(3), triangles=TETRAHEDRON[:3])
    assert open_part.shells() == []


def test_points_with_a_negligible_correction_get_none_and_the_bound_holds():
    """Points whose correction is 0 get exactly zero in every target (the file stores only the
    others); the rest still land within the tolerance under the plain skin formula."""
    part, wanted = random_part(np.random.default_rng(5), frames=4, points=8,
                               triangles=np.zeros((0, 3), np.int64))
    wanted[:, 4:] = 0.0
    corrected = np.array([linear_blend(part.pre_skin + wanted[t], part.skinning_xforms[t],
                                       part.joint_indices, part.joint_weights)
                          for t in range(4)])
    part = Part(corrected, part.pre_skin, part.skinning_xforms, part.joint_indices,
                part.joint_weights, part.triangles)
    result = compress([part], 1e-3)
    np.testing.assert_array_equal(result.rows[0], np.arange(4))
    (targets,) = result.targets
    assert result.count > 0 and np.all(targets[:, 4:] == 0.0)
    for t in range(4):
        morphed = part.pre_skin + np.einsum("k,kvi->vi", result.weights[t].astype(np.float64),
                                            targets.astype(np.float64))
        shown = linear_blend(morphed, part.skinning_xforms[t], part.joint_indices,
                             part.joint_weights)
        diagonal = np.linalg.norm(np.ptp(corrected[t], axis=0))
        assert np.linalg.norm(shown - corrected[t], axis=1).max() <= 1e-3 * diagonal


def test_a_shells_volume_gradient_is_the_derivative_summed_as_add_at_sums_it():
    """The refit's gradient: central differences of the volume, and the per-corner
    ``np.add.at`` sum (triangle order, corner by corner) bit for bit, on a closed box of
    twelve triangles and on random triangles."""
    from volskin_cli.correctives import _volume, _volume_and_gradient

    rng = np.random.default_rng(11)
    box = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                    [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float) * [2.0, 3.0, 5.0]
    quads = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    triangles = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    volume, _ = _volume_and_gradient(box, triangles)
    assert abs(volume - 30.0) < 1e-12
    for points, tris in ((box + 0.1 * rng.standard_normal(box.shape), triangles),
                         (rng.standard_normal((50, 3)), rng.integers(0, 50, (400, 3)))):
        volume, gradient = _volume_and_gradient(points, tris)
        assert volume == _volume(points, tris)
        summed = np.zeros_like(points)
        a, b, c = (points[tris[:, i]] for i in range(3))
        for corner, (p, q) in enumerate(((b, c), (c, a), (a, b))):
            np.add.at(summed, tris[:, corner], np.cross(p, q) / 6.0)
        np.testing.assert_array_equal(gradient, summed)
        step = 1e-6
        for v, axis in ((0, 0), (3, 1), (7, 2)):
            up, down = points.copy(), points.copy()
            up[v, axis] += step
            down[v, axis] -= step
            slope = (_volume(up, tris) - _volume(down, tris)) / (2 * step)
            assert abs(slope - gradient[v, axis]) < 1e-6 * max(1.0, abs(slope))

"""The compiled per-frame loops: numpy's and scipy's own results bit for bit, and a cache that
works from a read-only install (issue 12)."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from volskin_cli import _kernels
from volskin_cli.volume import unsigned

PACKAGE = Path(__file__).resolve().parents[1] / "volskin_cli"


@pytest.mark.parametrize("n", [1, 5, 8, 9, 127, 128, 129, 1000, 4099])
def test_pairwise_sum_is_numpys(n):
    values = np.random.default_rng(n).normal(size=n + 3) * 10.0 ** np.arange(-4, 4).repeat(
        (n + 3) // 8 + 1)[:n + 3]
    assert _kernels.pairwise_sum(values, 3, n + 3) == np.add.reduce(values[3:])
    out = np.zeros(2)
    _kernels.bin_sums(values, np.array([1]), np.array([2]), n + 3, out)
    assert out[1] == np.add.reduceat(values[2:], [0])[0] and out[0] == 0.0


def test_csr_rows_are_scipys_products():
    rng = np.random.default_rng(1)
    matrix = sp.random(300, 500, density=0.02, random_state=2, format="csr")
    x = rng.normal(size=(3, 500))
    out = np.empty((3, 300))
    _kernels.csr_rows(unsigned(matrix.indptr), unsigned(matrix.indices), matrix.data, *x, *out)
    for k in range(3):
        assert np.array_equal(out[k], matrix @ x[k])


@pytest.mark.parametrize("passes", [0, 1, 2, 5])
@pytest.mark.parametrize("shape", [(400,), (2, 400), (3, 400), (6, 400)])
def test_neighbour_blends_are_numpys_over_scipys_products(passes, shape):
    """``x ← ½ x + ½ A x`` repeated, as the solver wrote it with scipy, through unsigned
    index views (the kernels' fast path), for a row, a field (3 rows), two fields at once (6)
    and any other count of rows."""
    from volskin_cli.volume import blend_with_neighbours

    matrix = sp.random(400, 400, density=0.015, random_state=4, format="csr")
    rng = np.random.default_rng(5)
    x = rng.normal(size=shape)
    x[rng.random(shape) < 0.1] = -0.0  # signed zeros must come out as numpy's
    want = x.copy()
    for _ in range(passes):
        want = 0.5 * want + 0.5 * (matrix @ want.T).T
    got = blend_with_neighbours(matrix, x, passes)
    assert got.shape == shape and got.tobytes() == want.tobytes()
    with pytest.raises(TypeError):
        blend_with_neighbours(matrix.tocsc(), x, passes)


def test_unit_pass_is_the_cross_product_formula():
    """``a · ((c − a) × (d − b))`` and the two triangles' doubled normals, against np.cross,
    through the unsigned views the callers pass (the signature a bake compiles)."""
    rng = np.random.default_rng(3)
    ext = rng.normal(size=(3, 40))
    units = np.ascontiguousarray(rng.integers(0, 40, size=(4, 25)), dtype=np.intp)
    det, normals = np.empty(25), np.empty((3, 75))
    labels, held = rng.integers(0, 3, size=20), np.zeros(3)
    _kernels.unit_pass(ext, unsigned(units), det, normals, True, unsigned(labels), held)
    assert np.array_equal(held, np.bincount(labels, weights=det[:20], minlength=3))
    a, b, c, d = (ext[:, units[k]].T for k in range(4))
    total = np.cross(c - a, d - b)
    np.testing.assert_allclose(det, np.einsum("ij,ij->i", a, total), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(normals[:, :25].T, total, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(normals[:, 25:50].T, np.cross(b - a, c - a), rtol=1e-13,
                               atol=1e-13)
    np.testing.assert_allclose(normals[:, 50:].T, np.cross(c - a, d - a), rtol=1e-13,
                               atol=1e-13)


def test_grouped_cubics_are_the_bincount_of_the_units_cubics():
    """The shells' cubics summed in the loop equal the per-unit cubics summed by np.bincount,
    and each unit's cubic is its volume share along the field at three other scales."""
    rng = np.random.default_rng(6)
    ext, field = rng.normal(size=(3, 40)), rng.normal(size=(3, 40))
    units = unsigned(np.ascontiguousarray(rng.integers(0, 40, size=(4, 25)), dtype=np.intp))
    coef = np.empty((4, 25))
    none = unsigned(np.empty(0, np.int64))
    _kernels.unit_cubic(ext, field, units, coef, none, np.empty((4, 0)))
    for scale in (-0.7, 0.3, 1.9):
        det = np.empty(25)
        _kernels.unit_pass(ext + scale * field, units, det, np.empty((3, 0)), False, none,
                           np.empty(0))
        np.testing.assert_allclose(coef.T @ scale ** np.arange(4), det, rtol=1e-12, atol=1e-12)
    labels, grouped = rng.integers(0, 3, size=20), np.zeros((4, 3))
    _kernels.unit_cubic(ext, field, units, np.empty((4, 0)), unsigned(labels), grouped)
    for k in range(4):
        assert np.array_equal(grouped[k], np.bincount(labels, weights=coef[k, :20], minlength=3))


def test_bend_squeeze_is_one_minus_the_smoothstep_of_the_inside():
    """Vertices well inside a bend give 0, outside 1, between the smoothstep of the dot; the
    vertices not listed keep what was there."""
    rng = np.random.default_rng(7)
    towards, bends = rng.normal(size=(50, 3)), rng.normal(size=(8, 3))
    row, where = rng.integers(0, 8, size=50), rng.permutation(60)[:50]
    out = np.full(60, 7.0)
    _kernels.bend_squeeze(_kernels.frozen(towards), _kernels.frozen(bends), unsigned(row),
                          unsigned(where), 0.65, out)
    x = np.clip(0.65 * np.einsum("ij,ij->i", towards, bends[row]), 0.0, 1.0)
    np.testing.assert_allclose(out[where], 1.0 - x * x * (3.0 - 2.0 * x), rtol=0, atol=1e-15)
    assert np.all(np.delete(out, where) == 7.0)
    assert {0.0, 1.0} <= set(out[where])  # both ends of the clip are reached


def test_tilt_room_is_the_height_over_the_sine_at_each_corner():
    """Two right triangles sharing the hypotenuse's ends, in the z = 0 plane: the room at a
    corner is its height over the sine between its direction and the normal (the plane's
    z), the least over its triangles; along the normal the sine counts as ``min_sine``. A
    triangle of no area leaves its corners no room (vertices 5 and 7); a vertex on no
    triangle, or not moving (6 and 8, each on a triangle), keeps +inf. The kernel gives the
    squares."""
    points = np.array([[0.0, 0, 0], [2, 0, 0], [0, 1, 0], [2, 1, 0], [5, 5, 5], [4, 0, 0],
                       [1, -1, 0], [5, 0, 0], [6, 0, 0]]).T
    triangles = np.array([[0, 1, 2], [1, 3, 2], [0, 6, 1], [5, 7, 8]], dtype=np.int64)
    tilt = np.radians(30.0)  # direction 30° off the plane: sine to the normal cos 30°
    direction = np.array([[1.0, 0, 0], [0, 0, 1], [np.cos(tilt), 0, np.sin(tilt)],
                          [0, 1, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0],
                          [0, 1, 0]]).T
    out = np.full(9, np.inf)
    moving = np.array([True, True, True, True, False, True, False, True, False])
    moving.flags.writeable = False
    _kernels.tilt_room(_kernels.frozen(points), _kernels.frozen(direction), unsigned(triangles),
                       moving, 0.05, out)
    corner_height = 2.0 / np.hypot(2.0, 1.0)  # the right angle's height over the hypotenuse
    # (0, 6, 1): twice the area 2, legs √2 long, so height √2 at 0 and 1
    expected = [min(corner_height, np.sqrt(2.0)),  # in-plane: sine 1
                min(2.0, 1.0, np.sqrt(2.0)) / 0.05,  # vertex 1: along the normal
                min(1.0, 2.0) / np.cos(tilt),  # vertex 2: heights 1 and 2
                corner_height,
                np.inf,  # on no triangle
                0.0, np.inf, 0.0, np.inf]  # the flat triangle (5, 7, 8), 6 and 8 still
    np.testing.assert_allclose(np.sqrt(out), expected, rtol=1e-14)


ONE_EACH = """
import sys, numba
from volskin_cli import BakeOptions, _kernels, bake
bake(sys.argv[1], sys.argv[2], BakeOptions())
print({name: len(kernel.signatures) for name, kernel in vars(_kernels).items()
       if isinstance(kernel, numba.core.registry.CPUDispatcher)})
"""


def test_a_corrected_bake_compiles_every_kernel_once(tmp_path):
    """numba compiles a kernel (or loads it from the cache) once per dtype, layout and
    read-only flag of its arguments: a bake's callers give each kernel one signature, so a
    first run compiles each once. ``pairwise_sum`` is called only inside ``bin_sums``, and
    ``csr_rows_six`` only inside ``csr_blends``: each has a signature of its own where it was
    compiled, none where its caller was loaded."""
    source = Path(__file__).resolve().parents[1] / "samples" / "elbow.usda"
    result = subprocess.run([sys.executable, "-c", ONE_EACH, source, tmp_path / "out.usdc"],
                            capture_output=True, text=True, check=True)
    counts = ast.literal_eval(result.stdout.strip().splitlines()[-1])
    assert counts.pop("pairwise_sum") <= 1 and counts.pop("csr_rows_six") <= 1
    assert counts == dict.fromkeys(counts, 1) and len(counts) == 11, counts


PROBE = """
import numpy as np, volskin_cli
from volskin_cli import _kernels
assert volskin_cli.__file__.startswith({root!r}), volskin_cli.__file__
assert _kernels.pairwise_sum(np.arange(10.0), 0, 10) == 45.0
stats = _kernels.pairwise_sum.stats
print(sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))
"""


def _read_only_run(package_root: Path, cache_home: Path) -> tuple[int, int]:
    """Run the probe from a copy of the package mounted read-only (a private mount namespace:
    root ignores permission bits, not a read-only mount)."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(package_root), XDG_CACHE_HOME=str(cache_home))
    root = str(package_root)
    script = (f"mount --bind {root} {root} && mount -o remount,ro,bind {root} {root} && "
              f'exec {sys.executable} -c "$0"')
    result = subprocess.run(["unshare", "-m", "sh", "-c", script, PROBE.format(root=root)],
                            env=env, cwd=package_root, capture_output=True, text=True)
    if "mount" in result.stderr or "unshare" in result.stderr:
        pytest.skip(f"no private read-only mount here: {result.stderr.strip()}")
    assert result.returncode == 0, result.stderr
    hits, misses = result.stdout.split()
    return int(hits), int(misses)


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare(1)")
def test_a_read_only_install_caches_in_the_user_cache_folder(tmp_path):
    copy = tmp_path / "site"
    shutil.copytree(PACKAGE, copy / "volskin_cli", ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "cache"
    assert _read_only_run(copy, cache) == (0, 1)  # compiled, and written to the user cache
    assert list((cache / "numba").rglob("_kernels.pairwise_sum-*.nbi"))
    assert not list(copy.rglob("*.nbi"))
    assert _read_only_run(copy, cache) == (1, 0)  # the next process loads it

"""Where skin has come against other skin (method.md §6.3): pure numpy, one pass per frame.

Points are binned into a uniform grid of cubes about ``CELL_EDGES`` rest edge lengths wide,
twice, the second grid shifted by half a cube, so two sheets that touch across one grid's cell
wall share a cell of the other. In every cell the area-weighted spread (mean squared distance
from the centroid) of the points' *rest* positions is compared with that of their current
positions. A rigid motion keeps the spread exactly, whichever points share a cell, and skin
that bends without being squeezed nearly so; it grows where points that were apart at rest
have come together: a hand against a hip, or an armpit's skin pressed into a fold. The
excess, per cube width squared, is each point's *crowding*; the solver holds the bulge back
where it is high. The caller lays the grid along the root frame, so it turns with the body.

One pass costs a few gathers and bincounts over the points: no search for neighbours, no
state carried from frame to frame.
"""

from __future__ import annotations

import numpy as np

# The grid's cube width in rest edge lengths (the median over the mesh).
CELL_EDGES = 2.0
# The occupied cubes are numbered through a dense grid while it has at most this many cubes
# per point, by a sort beyond.
DENSE_CELLS_PER_POINT = 8
# A point reads each of its two cubes by its nearness plus this, so a point on the walls of
# both grids at once still reads a (continuous) value.
READ_FLOOR = 0.01


def crowding(rest: np.ndarray, points: np.ndarray, weight: np.ndarray,
             cell: float) -> np.ndarray:
    """(W,) each point's crowding: the excess of rest over current spread of the points that
    share its cubes, per ``cell²``, blended over the two grids (0 where nothing crowds).

    ``rest`` and ``points`` are (3, W), each centred on any fixed origin; ``weight`` (W,) is
    each point's rest area. A point counts in a cube by how near it is to the cube's centre
    (1 there, 0 on the walls) and reads the two cubes it lies in by the same weights, so the
    result is a continuous function of the points: no popping when a point crosses a wall.
    """
    total = np.zeros(points.shape[1])
    share = np.zeros(points.shape[1])
    if points.shape[1] == 0 or not cell > 0:
        return total
    low = points.min(axis=1)
    for shift in (0.0, 1 / 3, 2 / 3):
        place = (points - low[:, None]) / cell + shift
        grid = np.floor(place)
        near = (1.0 - np.abs(2.0 * (place - grid) - 1.0)).min(axis=0)
        excess = _excess(rest, points, weight * near, _cube_index(grid.astype(np.int64)))
        total += (near + READ_FLOOR) * excess
        share += near + READ_FLOOR
    return total / (share * cell**2)


def _cube_index(grid: np.ndarray) -> np.ndarray:
    """(W,) a compact index of each point's cube from its (3, W) integer grid coordinates."""
    size = grid.max(axis=1) + 1
    key = (grid[0] * size[1] + grid[1]) * size[2] + grid[2]
    if int(np.prod(size)) > DENSE_CELLS_PER_POINT * grid.shape[1]:
        return np.unique(key, return_inverse=True)[1].ravel()
    number = np.cumsum(np.bincount(key, minlength=int(np.prod(size))) > 0) - 1
    return number[key]


def _excess(rest: np.ndarray, points: np.ndarray, weight: np.ndarray,
            cube: np.ndarray) -> np.ndarray:
    """(W,) ``max(0, spread_rest − spread_now)`` of each point's cube."""
    n = int(cube.max()) + 1

    def total(values: np.ndarray) -> np.ndarray:
        return np.bincount(cube, weights=values, minlength=n)

    mass = total(weight)
    inverse = np.divide(1.0, mass, out=np.zeros(n), where=mass > 0)
    squares = total(weight * (np.einsum("ij,ij->j", rest, rest)
                              - np.einsum("ij,ij->j", points, points)))
    spread = squares * inverse
    for k in range(3):
        rest_mean = total(weight * rest[k]) * inverse
        now_mean = total(weight * points[k]) * inverse
        spread -= rest_mean * rest_mean - now_mean * now_mean
    return np.maximum(spread, 0.0)[cube]

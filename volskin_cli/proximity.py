"""Where skin has come against other skin (method.md §6.3): pure numpy, one pass per frame.

Points are binned into a uniform grid of cubes ``CELL_EDGES`` rest edge lengths wide, three
times, each grid shifted by a third of a cube along the diagonal, so two sheets that touch
across one grid's cube wall share a cube of another. In every cube the area-weighted spread
(mean squared distance from the centroid) of the points' *rest* positions is compared with
that of their current positions. A rigid motion keeps the spread exactly, whichever points
share a cube, and skin that bends without being squeezed nearly so; it grows where points
that were apart at rest have come together: a hand against a hip, or an armpit's skin pressed
into a fold. The excess, per cube width squared, is each point's *crowding*; the solver holds
the bulge back where it is high. The caller lays the grid along the root frame, so it turns
with the body.

One pass costs a few gathers and bincounts over the points per grid: no search for
neighbours, no state carried from frame to frame.
"""

from __future__ import annotations

import numpy as np

# The grid's cube width in rest edge lengths (the median over the mesh).
CELL_EDGES = 2.0
GRID_SHIFTS = (0.0, 1 / 3, 2 / 3)  # of a cube, along the diagonal
# The occupied cubes are numbered through a dense grid while it has at most this many cubes
# per point, by a sort beyond.
DENSE_CELLS_PER_POINT = 8
# A point reads each of its cubes by its nearness plus this, so a point on the walls of every
# grid at once still reads a (continuous) value.
READ_FLOOR = 0.01


def crowding(rest: np.ndarray, points: np.ndarray, weight: np.ndarray,
             cell: float) -> np.ndarray:
    """(W,) each point's crowding: the excess of rest over current spread of the points that
    share its cubes, per ``cell²``, blended over the three grids (0 where nothing crowds).

    ``rest`` and ``points`` are (3, W), each centred on any fixed origin; ``weight`` (W,) is
    each point's rest area. A point counts in a cube by how near it is to the cube's centre
    (1 there, 0 on the walls) and reads the three cubes it lies in by the same weights, so the
    result is a continuous function of the points: no popping when a point crosses a wall.
    """
    count = points.shape[1]
    if count == 0 or not cell > 0:
        return np.zeros(count)
    place = (points - points.min(axis=1)[:, None]) * (1.0 / cell)
    squares = np.einsum("ij,ij->j", rest, rest) - np.einsum("ij,ij->j", points, points)
    columns = np.vstack([rest, points])
    total = np.zeros(count)
    share = np.zeros(count)
    for shift in GRID_SHIFTS:
        shifted = place + shift
        grid = np.floor(shifted)
        off = np.abs(2.0 * (shifted - grid) - 1.0)
        near = 1.0 - np.maximum(np.maximum(off[0], off[1]), off[2])
        cube, cubes = _cube_index(grid.astype(np.int64))
        excess = _excess(columns, squares, weight * near, cube, cubes)
        read = near + READ_FLOOR
        total += read * excess
        share += read
    return total / (share * cell**2)


def _cube_index(grid: np.ndarray) -> tuple[np.ndarray, int]:
    """Each point's cube (W,), numbered 0 … M−1 over the occupied cubes only, from its (3, W)
    integer grid coordinates, and M: through a dense table while the grid is small, by a sort
    beyond."""
    size = grid.max(axis=1) + 1
    key = (grid[0] * size[1] + grid[1]) * size[2] + grid[2]
    cubes = int(size[0] * size[1] * size[2])
    if cubes > DENSE_CELLS_PER_POINT * grid.shape[1]:
        numbers, key = np.unique(key, return_inverse=True)
        return key.ravel(), len(numbers)
    # (an int32 running count is ten times faster than the default int64 one over bools)
    number = np.cumsum(np.bincount(key, minlength=cubes) > 0, dtype=np.int32)
    return number[key] - 1, int(number[-1])


def _excess(columns: np.ndarray, squares: np.ndarray, weight: np.ndarray, cube: np.ndarray,
            cubes: int) -> np.ndarray:
    """(W,) ``max(0, spread_rest − spread_now)`` of each point's cube; ``columns`` (6, W) are
    the rest then the current coordinates, ``squares`` (W,) ``|rest|² − |now|²``."""

    def total(values: np.ndarray) -> np.ndarray:
        return np.bincount(cube, weights=weight * values, minlength=cubes)

    mass = np.bincount(cube, weights=weight, minlength=cubes)
    inverse = np.divide(1.0, mass, out=np.zeros(cubes), where=mass > 0)
    spread = total(squares)
    for k in range(3):
        rest_sum, now_sum = total(columns[k]), total(columns[k + 3])
        spread -= (rest_sum - now_sum) * (rest_sum + now_sum) * inverse
    return np.maximum(spread * inverse, 0.0)[cube]

"""Where skin has come against other skin (method.md §6.3): one compiled pass per frame.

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

A pass is a few loops over the points per grid (:func:`volskin_cli._kernels.crowding_grid`):
no search for neighbours, no state carried from frame to frame.
"""

from __future__ import annotations

import numpy as np

from volskin_cli import _kernels
from volskin_cli.volume import unsigned

# The grid's cube width in rest edge lengths (the median over the mesh).
CELL_EDGES = 2.0
GRID_SHIFTS = (0.0, 1 / 3, 2 / 3)  # of a cube, along the diagonal
# A point reads each of its cubes by its nearness plus this, so a point on the walls of every
# grid at once still reads a (continuous) value.
READ_FLOOR = 0.01
_SHIFTS = _kernels.frozen(GRID_SHIFTS)


def crowding(rest: np.ndarray, points: np.ndarray, weight: np.ndarray,
             cell: float) -> np.ndarray:
    """(W,) each point's crowding: the excess of rest over current spread of the points that
    share its cubes, per ``cell²``, blended over the three grids (0 where nothing crowds).

    ``rest`` and ``points`` are (3, W), each centred on any fixed origin; ``weight`` (W,) is
    each point's rest area. A point counts in a cube by how near it is to the cube's centre
    (1 there, 0 on the walls) and reads the three cubes it lies in by the same weights, so the
    result is a continuous function of the points: no popping when a point crosses a wall.
    """
    return crowding_blocks(rest, points, weight, np.array([0, points.shape[1]]),
                           np.array([float(cell)]))


def crowding_blocks(rest: np.ndarray, points: np.ndarray, weight: np.ndarray,
                    starts: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """(W,) :func:`crowding` of each block of columns ``starts[m]:starts[m + 1]`` on its own,
    with cube width ``cells[m]``: the members of a batch, each as alone, in one pass."""
    out = np.empty(points.shape[1])
    _kernels.crowding_grid(_kernels.frozen(rest), _kernels.frozen(points),
                           _kernels.frozen(weight), unsigned(np.asarray(starts, np.int64)),
                           _kernels.frozen(cells), _SHIFTS, READ_FLOOR, out)
    return out

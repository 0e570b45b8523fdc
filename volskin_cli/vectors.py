"""Row-wise vector helpers shared by the numerical modules: plain numpy, so what needs only
these (the normals of a plain bake) loads neither the solver nor the compiled kernels."""

from __future__ import annotations

import numpy as np


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (N, 3) arrays (faster than ``np.cross`` for small rows)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def row_lengths(v: np.ndarray) -> np.ndarray:
    """(N,) Euclidean lengths of the rows of (N, 3) ``v``: ``np.linalg.norm(v, axis=1)`` bit
    for bit (the same three squares summed in order), several times faster."""
    squares = v * v
    return np.sqrt(squares[:, 0] + squares[:, 1] + squares[:, 2])

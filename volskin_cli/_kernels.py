"""Compiled per-frame loops over a mesh (numba): the volume pass (and its sums by shell),
the sparse sums and neighbour blends, the shells' cubics, the room before a triangle turns
over, the flipped-face test and the contact hold's crowding grid.

A corrected frame evaluates the mesh a few times; in numpy each evaluation was some thirty
trips through memory (a gather per corner, a temporary per cross-product term, three sparse
products per sum). Here each evaluation is one loop over the units and one loop per sparse
sum, reading every input once. Where a loop replaced a numpy pass its arithmetic is numpy's,
operation for operation (the same products and differences in the same order, the row sums of
scipy's CSR product, numpy's pairwise sum per bin), so it gives the bits the numpy pass gave;
the cubics, the crowding grid and the tilt room were written here first.

Callers pass index arrays as unsigned views (:func:`volskin_cli.volume.unsigned`): numba
checks every signed index for a negative (from-the-end) value, which made the loops up to
twice as slow. numba compiles a function once per dtype, layout (C, strided) and read-only
flag of each argument, some 0.15 to 1.7 s each, so every caller passes one form: unsigned
read-only index views, read-only contiguous inputs (:func:`frozen`), the sparse sums' rows
one by one. A bake then compiles each function once (``tests/test_kernels.py``).

The functions release the GIL, so frames corrected on several threads run in parallel with
no lock. They are compiled on first use and cached (``cache=True``) where numba finds a
writable place: beside this file when the package folder is writable, else the user's cache
folder (``$XDG_CACHE_HOME/numba``, by default ``~/.cache/numba``); ``NUMBA_CACHE_DIR``
overrides both (README "Performance"). With none writable they compile in every process.
Only the numerical layer imports this module, so a plain bake never loads numba.
"""

from __future__ import annotations

import numba
import numpy as np

_BLOCK = 128  # numpy's PW_BLOCKSIZE: the pairwise sum's unrolled block


def _compiled(function):
    """Compile on first use, cached where numba can write; with no writable place at all
    (read-only package, home and ``NUMBA_CACHE_DIR``) every process compiles afresh."""
    try:
        return numba.njit(cache=True, nogil=True)(function)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return numba.njit(nogil=True)(function)


def frozen(values: np.ndarray) -> np.ndarray:
    """``values`` as a C-contiguous, read-only float64 view (copied only if it is not C-ordered
    float64 already): numba compiles a loop once per dtype, layout and read-only flag of
    every argument, so inputs passed this way share one compiled signature."""
    view = np.ascontiguousarray(values, np.float64).view()
    view.flags.writeable = False
    return view


@_compiled
def pairwise_sum(values: np.ndarray, lo: int, hi: int) -> float:
    """``np.add.reduce(values[lo:hi])`` bit for bit: numpy's pairwise summation."""
    n = hi - lo
    if n < 8:
        total = 0.0
        for i in range(lo, hi):
            total += values[i]
        return total
    if n <= _BLOCK:
        r0, r1, r2, r3 = values[lo], values[lo + 1], values[lo + 2], values[lo + 3]
        r4, r5, r6, r7 = values[lo + 4], values[lo + 5], values[lo + 6], values[lo + 7]
        i = lo + 8
        end = hi - n % 8
        while i < end:
            r0 += values[i]
            r1 += values[i + 1]
            r2 += values[i + 2]
            r3 += values[i + 3]
            r4 += values[i + 4]
            r5 += values[i + 5]
            r6 += values[i + 6]
            r7 += values[i + 7]
            i += 8
        total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < hi:
            total += values[i]
            i += 1
        return total
    half = n // 2
    half -= half % 8
    return pairwise_sum(values, lo, lo + half) + pairwise_sum(values, lo + half, hi)


@_compiled
def unit_pass(ext: np.ndarray, units: np.ndarray, det: np.ndarray, normals: np.ndarray,
              with_normals: bool, labels: np.ndarray, held: np.ndarray) -> None:
    """Every unit's ``6 ×`` volume share ``a · N`` into ``det`` and, ``with_normals``, its
    doubled area normals ``[N | n1 | n2]`` into ``normals`` (3, 3U); the shares of the first
    ``len(labels)`` units are also summed by label into ``held``, in unit order, as
    ``np.bincount`` would.

    ``ext`` (3, P) are the centred points; ``units`` (4, U) the corners ``a, b, c, d``
    (``volume.CappedVolumes``): ``N = (c − a) × (d − b)``, ``n1 = (b − a) × (c − a)``,
    ``n2 = N − n1``.
    """
    n_units = units.shape[1]
    n_labelled = len(labels)
    for u in range(n_units):
        a, b, c, d = units[0, u], units[1, u], units[2, u], units[3, u]
        ax, ay, az = ext[0, a], ext[1, a], ext[2, a]
        cx, cy, cz = ext[0, c] - ax, ext[1, c] - ay, ext[2, c] - az
        bx, by, bz = ext[0, b], ext[1, b], ext[2, b]
        ex, ey, ez = ext[0, d] - bx, ext[1, d] - by, ext[2, d] - bz
        nx = cy * ez - cz * ey
        ny = cz * ex - cx * ez
        nz = cx * ey - cy * ex
        share = ax * nx
        share += ay * ny
        share += az * nz
        det[u] = share
        if u < n_labelled:
            held[labels[u]] += share
        if with_normals:
            fx, fy, fz = bx - ax, by - ay, bz - az
            mx = fy * cz - fz * cy
            my = fz * cx - fx * cz
            mz = fx * cy - fy * cx
            normals[0, u], normals[1, u], normals[2, u] = nx, ny, nz
            normals[0, n_units + u] = mx
            normals[1, n_units + u] = my
            normals[2, n_units + u] = mz
            normals[0, 2 * n_units + u] = nx - mx
            normals[1, 2 * n_units + u] = ny - my
            normals[2, 2 * n_units + u] = nz - mz


@_compiled
def bin_sums(det: np.ndarray, present: np.ndarray, starts: np.ndarray, hi: int,
             out: np.ndarray) -> None:
    """``out[present] += np.add.reduceat(det[lo:hi], starts)`` for runs starting at ``starts``
    (absolute positions in ``det``), bit for bit."""
    for k in range(len(starts)):
        lo = starts[k]
        end = starts[k + 1] if k + 1 < len(starts) else hi
        run = det[lo]  # reduceat starts from a run's first value and adds the rest's sum
        if end - lo > 1:
            run += pairwise_sum(det, lo + 1, end)
        out[present[k]] += run


@_compiled
def csr_rows(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, x0: np.ndarray,
             x1: np.ndarray, x2: np.ndarray, out0: np.ndarray, out1: np.ndarray,
             out2: np.ndarray) -> None:
    """``out_k = A @ x_k`` for three rows, A in CSR form, summed in scipy's order (each row's
    entries in turn, from zero). The rows come one by one: a row of a (3, n) array is
    contiguous even where the array is a column slice, so every caller gives this one
    compiled signature."""
    for i in range(len(indptr) - 1):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for j in range(indptr[i], indptr[i + 1]):
            w, col = data[j], indices[j]
            s0 += w * x0[col]
            s1 += w * x1[col]
            s2 += w * x2[col]
        out0[i], out1[i], out2[i] = s0, s1, s2


@_compiled
def csr_rows_six(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray,
                 x: np.ndarray, out: np.ndarray) -> None:
    """``out[k] = A @ x[k]`` for the six rows of ``x`` (6, n) in one sweep of the matrix (it
    is the matrix that costs), each row summed as :func:`csr_rows` sums it."""
    x0, x1, x2, x3, x4, x5 = x[0], x[1], x[2], x[3], x[4], x[5]
    for i in range(len(indptr) - 1):
        s0 = s1 = s2 = s3 = s4 = s5 = 0.0
        for j in range(indptr[i], indptr[i + 1]):
            w, col = data[j], indices[j]
            s0 += w * x0[col]
            s1 += w * x1[col]
            s2 += w * x2[col]
            s3 += w * x3[col]
            s4 += w * x4[col]
            s5 += w * x5[col]
        out[0, i], out[1, i], out[2, i] = s0, s1, s2
        out[3, i], out[4, i], out[5, i] = s3, s4, s5


@_compiled
def csr_blends(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, x: np.ndarray,
               passes: int, spare: np.ndarray) -> None:
    """``x[k] ← 0.5 x[k] + 0.5 (A @ x[k])``, ``passes`` times, for every row of ``x`` (k, n),
    in place (``spare`` (k, n) is scratch): numpy's blend of scipy's row sums, bit for bit,
    with no temporaries."""
    source, target = x, spare
    for _ in range(passes):
        if x.shape[0] == 3 or x.shape[0] == 6:  # one sweep for a field's rows, or two's
            if x.shape[0] == 3:
                csr_rows(indptr, indices, data, source[0], source[1], source[2], target[0],
                         target[1], target[2])
            else:
                csr_rows_six(indptr, indices, data, source, target)
            for k in range(x.shape[0]):
                for i in range(target.shape[1]):
                    target[k, i] = 0.5 * source[k, i] + 0.5 * target[k, i]
        else:
            for k in range(x.shape[0]):
                row, out = source[k], target[k]
                for i in range(len(indptr) - 1):
                    total = 0.0
                    for j in range(indptr[i], indptr[i + 1]):
                        total += data[j] * row[indices[j]]
                    out[i] = 0.5 * row[i] + 0.5 * total
        source, target = target, source
    if passes % 2:  # element by element: ``x[:] = source`` compiled in 3 s, for its error text
        for k in range(x.shape[0]):
            for i in range(x.shape[1]):
                x[k, i] = source[k, i]


@_compiled
def unit_cubic(ext: np.ndarray, field: np.ndarray, units: np.ndarray, coef: np.ndarray,
               labels: np.ndarray, grouped: np.ndarray) -> None:
    """Every unit's ``6 ×`` volume share at ``ext + λ field`` as a cubic in λ: ``coef`` (4, U)
    gets its coefficients of ``1, λ, λ², λ³``. With ``labels``, only the first ``len(labels)``
    units are taken and their coefficients summed by label into ``grouped`` (4, groups), in
    unit order as ``np.bincount`` would; ``coef`` is then not written.

    With ``C = c − a``, ``D = d − b`` and ``F_C``, ``F_D`` the same differences of the field,
    the share ``(a + λ f_a) · ((C + λ F_C) × (D + λ F_D))`` expands term by term.
    """
    n_labelled = len(labels)
    for u in range(n_labelled if n_labelled else units.shape[1]):
        a, b, c, d = units[0, u], units[1, u], units[2, u], units[3, u]
        ax, ay, az = ext[0, a], ext[1, a], ext[2, a]
        gx, gy, gz = field[0, a], field[1, a], field[2, a]
        cx, cy, cz = ext[0, c] - ax, ext[1, c] - ay, ext[2, c] - az
        hx, hy, hz = field[0, c] - gx, field[1, c] - gy, field[2, c] - gz
        dx, dy, dz = ext[0, d] - ext[0, b], ext[1, d] - ext[1, b], ext[2, d] - ext[2, b]
        kx = field[0, d] - field[0, b]
        ky = field[1, d] - field[1, b]
        kz = field[2, d] - field[2, b]
        n0x, n0y, n0z = cy * dz - cz * dy, cz * dx - cx * dz, cx * dy - cy * dx
        n1x = (cy * kz - cz * ky) + (hy * dz - hz * dy)
        n1y = (cz * kx - cx * kz) + (hz * dx - hx * dz)
        n1z = (cx * ky - cy * kx) + (hx * dy - hy * dx)
        n2x, n2y, n2z = hy * kz - hz * ky, hz * kx - hx * kz, hx * ky - hy * kx
        c0 = ax * n0x + ay * n0y + az * n0z
        c1 = (gx * n0x + gy * n0y + gz * n0z) + (ax * n1x + ay * n1y + az * n1z)
        c2 = (gx * n1x + gy * n1y + gz * n1z) + (ax * n2x + ay * n2y + az * n2z)
        c3 = gx * n2x + gy * n2y + gz * n2z
        if n_labelled:
            g = labels[u]
            grouped[0, g] += c0
            grouped[1, g] += c1
            grouped[2, g] += c2
            grouped[3, g] += c3
        else:
            coef[0, u], coef[1, u], coef[2, u], coef[3, u] = c0, c1, c2, c3


@_compiled
def bend_squeeze(towards: np.ndarray, bends: np.ndarray, row: np.ndarray, where: np.ndarray,
                 gain: float, out: np.ndarray) -> None:
    """``out[where[i]] = 1 − S(clip(gain × towards[i] · bends[row[i]], 0, 1))`` with ``S`` the
    smoothstep ``x² (3 − 2x)`` (:func:`volskin_cli.solver._bend_squeeze`)."""
    for i in range(len(row)):
        r = row[i]
        inside = (towards[i, 0] * bends[r, 0] + towards[i, 1] * bends[r, 1]
                  + towards[i, 2] * bends[r, 2])
        x = min(max(gain * inside, 0.0), 1.0)
        out[where[i]] = 1.0 - x * x * (3.0 - 2.0 * x)


@_compiled
def tilt_room(points: np.ndarray, direction: np.ndarray, triangles: np.ndarray,
              moving: np.ndarray, min_sine: float, out: np.ndarray) -> None:
    """``out`` (W,): per vertex, the least over its triangles of the *square* of the
    triangle's height at it over the sine of the angle between its ``direction`` (3, W, unit
    or zero) and the triangle's normal, sines below ``min_sine`` counting as ``min_sine``: the
    least distance along ``direction`` at which the vertex can cross the opposite edge in the
    triangle's plane (whichever way the in-plane part points). ``out`` holds +inf on entry;
    a vertex on no triangle keeps it, and one on a triangle of no area gets 0 (as the room of
    a triangle whose area goes to 0 does). Squares, so a triangle costs one division per
    corner and no root: with ``n`` twice the area and ``o`` the opposite edge, height² /
    sine² is ``n⁴ / (o² (n² − (d · n⃗)²))``. Only the vertices ``moving`` marks get a room
    (a still one keeps +inf), and a triangle with none costs nothing."""
    floor = min_sine * min_sine
    for t in range(triangles.shape[0]):
        corner = (triangles[t, 0], triangles[t, 1], triangles[t, 2])
        i0, i1, i2 = corner
        if not (moving[i0] or moving[i1] or moving[i2]):
            continue
        e1x = points[0, i1] - points[0, i0]
        e1y = points[1, i1] - points[1, i0]
        e1z = points[2, i1] - points[2, i0]
        e2x = points[0, i2] - points[0, i0]
        e2y = points[1, i2] - points[1, i0]
        e2z = points[2, i2] - points[2, i0]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        doubled2 = nx * nx + ny * ny + nz * nz
        # the squared edges opposite corners 0, 1 and 2
        fx, fy, fz = e2x - e1x, e2y - e1y, e2z - e1z
        opposite = (fx * fx + fy * fy + fz * fz, e2x * e2x + e2y * e2y + e2z * e2z,
                    e1x * e1x + e1y * e1y + e1z * e1z)
        for k in range(3):
            v = corner[k]
            if not moving[v]:
                continue
            along = direction[0, v] * nx + direction[1, v] * ny + direction[2, v] * nz
            denominator = opposite[k] * max(doubled2 - along * along, floor * doubled2)
            room = doubled2 * doubled2 / denominator if denominator > 0.0 else 0.0
            if room < out[v]:
                out[v] = room


@_compiled
def turned_over(before: np.ndarray, after: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """(hi − lo,) bool: columns ``lo:hi`` of two (3, n) normals buffers whose dot is negative."""
    out = np.empty(hi - lo, np.bool_)
    for j in range(lo, hi):
        dot = before[0, j] * after[0, j] + before[1, j] * after[1, j]
        out[j - lo] = dot + before[2, j] * after[2, j] < 0.0
    return out


@_compiled
def crowding_grid(rest: np.ndarray, points: np.ndarray, weight: np.ndarray,
                  starts: np.ndarray, cells: np.ndarray, shifts: np.ndarray, read_floor: float,
                  out: np.ndarray) -> None:
    """:func:`volskin_cli.proximity.crowding` into ``out`` (W,), for each block of columns
    ``starts[m]:starts[m + 1]`` on its own with its cube width ``cells[m]`` (a batch's members:
    one call for all of them). Per block and grid, one loop numbers the occupied cubes, one
    sums each cube's weighted moments, one reads them back."""
    for m in range(len(cells)):
        lo, count, cell = starts[m], starts[m + 1] - starts[m], cells[m]
        if count == 0 or not cell > 0:
            for i in range(count):
                out[lo + i] = 0.0
            continue
        inv_cell = 1.0 / cell
        low = np.empty(3)
        high = np.empty(3)
        for k in range(3):
            low[k] = points[k, lo:lo + count].min()
            high[k] = points[k, lo:lo + count].max()
        squares = np.empty(count)
        for i in range(count):
            j = lo + i
            r = rest[0, j] * rest[0, j] + rest[1, j] * rest[1, j] + rest[2, j] * rest[2, j]
            p = points[0, j] * points[0, j] + points[1, j] * points[1, j]
            squares[i] = r - (p + points[2, j] * points[2, j])
        total = np.zeros(count)
        share = np.zeros(count)
        near = np.empty(count)
        key = np.empty(count, np.int64)
        cube = np.empty(count, np.int64)
        size = np.empty(3, np.int64)
        for shift in shifts:
            # The grid's extent, each axis's largest cube index + 1. Every step of a cube
            # index is monotone in the coordinate, so with finite cube indices that fit the
            # integers the largest coordinate has it; else (a non-finite or vast coordinate)
            # it is the largest over the points.
            fits = True
            for k in range(3):
                reach = (high[k] - low[k]) * inv_cell + shift
                if reach < 2.0 ** 62:  # (false for NaN)
                    size[k] = np.int64(reach) + 1
                else:
                    fits = False
            if not fits:
                size[:] = 0
                for i in range(count):
                    for k in range(3):
                        g = np.int64((points[k, lo + i] - low[k]) * inv_cell + shift)
                        size[k] = max(size[k], g + 1)
            for i in range(count):
                worst = 0.0
                code = np.int64(0)
                for k in range(3):
                    shifted = (points[k, lo + i] - low[k]) * inv_cell + shift
                    # shifted >= 0, so truncation is the floor (far cheaper than a floor call)
                    g = np.int64(shifted)
                    worst = max(worst, abs(2.0 * (shifted - g) - 1.0))
                    code = code * size[k] + g
                near[i] = 1.0 - worst
                key[i] = code
            # Number the occupied cubes through an open-addressing hash of their keys: O(W),
            # and the numbering does not change any cube's sums (each is summed in point
            # order).
            bits = 1
            while (1 << bits) < 2 * count:
                bits += 1
            slots = 1 << bits
            slot_key = np.full(slots, -1, np.int64)
            slot_cube = np.empty(slots, np.int64)
            occupied = 0
            for i in range(count):
                # Fibonacci hashing: the product's top bits, which depend on every bit of the
                # key (keys are multiples of the grid's row sizes, often powers of two).
                h = np.int64((np.uint64(key[i]) * np.uint64(11400714819323198485))
                             >> np.uint64(64 - bits))
                while slot_key[h] != -1 and slot_key[h] != key[i]:
                    h = (h + 1) & (slots - 1)
                if slot_key[h] == -1:
                    slot_key[h] = key[i]
                    slot_cube[h] = occupied
                    occupied += 1
                cube[i] = slot_cube[h]
            moments = np.zeros((8, occupied))  # mass, Σ squares, Σ rest xyz, Σ now xyz
            for i in range(count):
                c = cube[i]
                j = lo + i
                w = weight[j] * near[i]
                moments[0, c] += w
                moments[1, c] += w * squares[i]
                for k in range(3):
                    moments[2 + k, c] += w * rest[k, j]
                    moments[5 + k, c] += w * points[k, j]
            excess = np.empty(occupied)
            for c in range(occupied):
                inverse = 1.0 / moments[0, c] if moments[0, c] > 0 else 0.0
                spread = moments[1, c]
                for k in range(3):
                    rest_sum, now_sum = moments[2 + k, c], moments[5 + k, c]
                    spread -= (rest_sum - now_sum) * (rest_sum + now_sum) * inverse
                excess[c] = max(spread * inverse, 0.0)
            for i in range(count):
                read = near[i] + read_floor
                total[i] += read * excess[cube[i]]
                share[i] += read
        for i in range(count):
            out[lo + i] = total[i] / (share[i] * cell * cell)


@_compiled
def harm_frame(points: np.ndarray, plain: np.ndarray, kernel: np.ndarray, edges: np.ndarray,
               count: np.ndarray, triangles: np.ndarray, vertex_starts: np.ndarray,
               edge_starts: np.ndarray, triangle_starts: np.ndarray, with_kernel: bool,
               bake_edges: np.ndarray, plain_edges: np.ndarray, spikes: np.ndarray,
               turned: np.ndarray, kernel_spikes: np.ndarray, kernel_turned: np.ndarray
               ) -> None:
    """One frame of :class:`volskin_cli.harm.HarmChecks` for every mesh ``m`` (its welded
    vertices, edges and triangles the rows from ``*_starts[m]`` to ``*_starts[m + 1]``, all
    indexing the joined points), in one pass over the edges and one over the triangles: into
    ``spikes[m]`` the largest |bake − plain| over a vertex's mean plain edge length, into
    ``turned[m]`` the triangles whose normal turns against plain's, and both frames' edge
    vectors (E, 3) into ``bake_edges`` and ``plain_edges``; ``with_kernel``: the same two
    figures of the ``kernel`` points into ``kernel_spikes`` and ``kernel_turned`` (else 0)."""
    local = np.zeros(points.shape[0])
    for k in range(edges.shape[0]):
        a, b = edges[k, 0], edges[k, 1]
        square = 0.0
        for d in range(3):
            bake_edges[k, d] = points[b, d] - points[a, d]
            plain_edges[k, d] = plain[b, d] - plain[a, d]
            square += plain_edges[k, d] * plain_edges[k, d]
        length = np.sqrt(square)
        local[a] += length
        local[b] += length
    for m in range(vertex_starts.shape[0] - 1):
        spike, kernel_spike = 0.0, 0.0
        for i in range(vertex_starts[m], vertex_starts[m + 1]):
            if count[i] > 0 and local[i] > 0.0:
                mean = local[i] / count[i]
                square = 0.0
                for d in range(3):
                    square += (points[i, d] - plain[i, d]) ** 2
                spike = max(spike, np.sqrt(square) / mean)
                if with_kernel:
                    square = 0.0
                    for d in range(3):
                        square += (kernel[i, d] - plain[i, d]) ** 2
                    kernel_spike = max(kernel_spike, np.sqrt(square) / mean)
        spikes[m], kernel_spikes[m] = spike, kernel_spike
        flipped, kernel_flipped = 0, 0
        for t in range(triangle_starts[m], triangle_starts[m + 1]):
            a, b, c = triangles[t, 0], triangles[t, 1], triangles[t, 2]
            dot, kernel_dot = 0.0, 0.0
            for d in range(3):
                e, f = (d + 1) % 3, (d + 2) % 3
                was = ((plain[b, e] - plain[a, e]) * (plain[c, f] - plain[a, f])
                       - (plain[b, f] - plain[a, f]) * (plain[c, e] - plain[a, e]))
                now = ((points[b, e] - points[a, e]) * (points[c, f] - points[a, f])
                       - (points[b, f] - points[a, f]) * (points[c, e] - points[a, e]))
                dot += now * was
                if with_kernel:
                    own = ((kernel[b, e] - kernel[a, e]) * (kernel[c, f] - kernel[a, f])
                           - (kernel[b, f] - kernel[a, f]) * (kernel[c, e] - kernel[a, e]))
                    kernel_dot += own * was
            if dot < 0.0:
                flipped += 1
            if kernel_dot < 0.0:
                kernel_flipped += 1
        turned[m], kernel_turned[m] = flipped, kernel_flipped


@_compiled
def edge_jitter(before: np.ndarray, now: np.ndarray, after: np.ndarray,
                plain_now: np.ndarray, edge_starts: np.ndarray, worst: np.ndarray) -> None:
    """Into ``worst[m]`` the largest |e(t+1) − 2 e(t) + e(t−1)| / |e_plain(t)| over the
    (E, 3) edge vectors of mesh ``m`` (the rows from ``edge_starts[m]`` to the next)."""
    for m in range(edge_starts.shape[0] - 1):
        largest = 0.0
        for k in range(edge_starts[m], edge_starts[m + 1]):
            square, length = 0.0, 0.0
            for d in range(3):
                square += (after[k, d] - 2.0 * now[k, d] + before[k, d]) ** 2
                length += plain_now[k, d] * plain_now[k, d]
            if length > 0.0:  # two norms, then their ratio: the bits of the numpy form
                largest = max(largest, np.sqrt(square) / np.sqrt(length))
        worst[m] = largest

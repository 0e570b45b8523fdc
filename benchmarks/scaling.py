"""How a corrected frame's cost scales with points and threads, its physical floor, and a plot.

For each point count, builds bench_solver.py's 20-joint tube, runs the precompute, then per
frame times one native ``UsdSkel.SkinPoints`` pass and the default correction (best of
``--repeat``), and the wall time per frame when frames are corrected on one and on two
threads, as the bake does. Then measures this machine's memory bandwidth (a numpy copy of a
256 MB array, best of 5) and estimates the floor of one corrected frame: the bytes the frame's
passes (over the units, and the contact hold's crowding grid) and sparse products touch at
least (counted by wrapping them; the numpy array operations between them are left out), over
that bandwidth. The frames are corrected with their joints' bends and blend loss, as a bake
does.

Run: ``python benchmarks/scaling.py [--points 25000,50000,100000,200000] [--out docs/scaling.png]``.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from bench_solver import pose, pose_inputs, skin_native, tube  # noqa: E402

from volskin_cli import solver, volume  # noqa: E402
from volskin_cli._memory import keep_freed_memory  # noqa: E402
from volskin_cli.options import SolveOptions  # noqa: E402
from volskin_cli.regions import prepare_mesh  # noqa: E402
from volskin_cli.solver import correct_frame  # noqa: E402


def bandwidth() -> float:
    """Bytes per second of a large numpy copy (read + write counted), best of 5."""
    source = np.ones(2**25)  # 256 MB
    target = np.empty_like(source)
    best = min(_timed(lambda: np.copyto(target, source)) for _ in range(5))
    return 2 * source.nbytes / best


def _timed(work) -> float:
    start = time.perf_counter()
    work()
    return time.perf_counter() - start


def count_passes(pre, points: np.ndarray, inputs: dict, options: SolveOptions
                 ) -> tuple[int, int, int]:
    """Passes over the units (volumes, cubics, the crowding grid) and sparse products (one per
    row and blend pass) one correction makes, and the bytes they touch at least: every
    operand and result read or written once (float64, intp corner indices, int32 matrix
    indices)."""
    counts = [0, 0, 0]
    caps_class = volume.CappedVolumes
    passes, cubics = caps_class.pass_volumes, caps_class.cubics
    rows, blends = volume.sparse_rows, solver.blend_with_neighbours
    crowding = solver.crowding_blocks

    def counted_pass(self, *args, **kwargs):
        counts[0] += 1
        counts[2] += pass_bytes(self, normals=len(args) > 1 and args[1] is not None)
        return passes(self, *args, **kwargs)

    def counted_cubics(self, *args, **kwargs):
        counts[0] += 1
        counts[2] += pass_bytes(self, normals=False) + 3 * self.num_units * 8 + _ext_bytes(self)
        return cubics(self, *args, **kwargs)

    def counted_rows(matrix, x, out=None):
        counts[1] += 1
        counts[2] += _product_bytes(matrix, x.nbytes, 3 * matrix.shape[0] * 8)
        return rows(matrix, x, out)

    def counted_blends(matrix, x, times):
        counts[1] += times * (x.shape[0] if x.ndim == 2 else 1)
        counts[2] += times * _product_bytes(matrix, x.nbytes, x.nbytes)
        return blends(matrix, x, times)

    def counted_crowding(rest, now, weight, starts, cells):
        counts[0] += 1
        counts[2] += rest.nbytes + now.nbytes + 2 * weight.nbytes  # read, and the result
        return crowding(rest, now, weight, starts, cells)

    caps_class.pass_volumes, caps_class.cubics = counted_pass, counted_cubics
    volume.sparse_rows = counted_rows
    solver.blend_with_neighbours, solver.crowding_blocks = counted_blends, counted_crowding
    try:
        correct_frame(pre, points, options=options, **inputs)
    finally:
        caps_class.pass_volumes, caps_class.cubics = passes, cubics
        volume.sparse_rows = rows
        solver.blend_with_neighbours, solver.crowding_blocks = blends, crowding
    return counts[0], counts[1], counts[2]


def _product_bytes(matrix, read: int, written: int) -> int:
    return matrix.nnz * (8 + 4) + matrix.shape[0] * 4 + read + written


def _ext_bytes(caps: volume.CappedVolumes) -> int:
    return 3 * (caps.num_points + caps.cap_centres.shape[0]) * 8


def pass_bytes(caps: volume.CappedVolumes, normals: bool = True) -> int:
    """Bytes one pass over the units touches at least: the points read, the corner indices,
    the determinants and (when asked for) the normals buffer written."""
    units = caps.num_units
    return _ext_bytes(caps) + 4 * units * 8 + units * 8 + (9 * units * 8 if normals else 0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", default="25000,50000,100000,200000")
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("docs/scaling.png"))
    args = parser.parse_args()
    keep_freed_memory()  # as the command line does: frames reuse freed memory
    options = SolveOptions()
    rows = []
    for count in (int(x) for x in args.points.split(",")):
        points, counts, indices, idx, w, binds, parents = tube(100, max(1, count // 100 - 1), 20)
        start = time.perf_counter()
        pre = prepare_mesh(points, counts, indices, idx, w,
                           joint_names=tuple(f"joint{j}" for j in range(20)),
                           joint_bind_xforms=binds, joint_parents=parents)
        precompute = time.perf_counter() - start
        poses = np.stack([pose(binds, parents, 0.15 + 0.1 * frame)
                          for frame in range(args.frames)])
        inputs = pose_inputs((points, counts, indices, idx, w, binds, parents), poses)
        frames, native, single = [], [], []

        def correct(frame, m=pre):
            return correct_frame(m, frame[0], options=options, **frame[1])

        for frame in range(args.frames):
            skinned, seconds = min((skin_native(points, idx, w, poses[frame])
                                    for _ in range(args.repeat)), key=lambda r: r[1])
            frames.append((skinned, inputs[frame]))
            native.append(seconds)
            correct(frames[-1])  # first use builds the shells
            single.append(min(_timed(lambda f=frames[-1]: correct(f))
                              for _ in range(args.repeat)))
        wall = {}
        for workers in (1, 2):
            with ThreadPoolExecutor(max_workers=workers) as pool:
                start = time.perf_counter()
                list(pool.map(correct, frames * 4))
                wall[workers] = (time.perf_counter() - start) / (4 * len(frames))
        passes, products, touched = count_passes(pre, *frames[-1], options)
        rows.append({"points": len(points), "precompute": precompute,
                     "native": float(np.median(native)), "correction": float(np.median(single)),
                     "wall1": wall[1], "wall2": wall[2], "passes": passes,
                     "products": products, "bytes": touched})
    speed = bandwidth()
    print(f"memory bandwidth (numpy copy of 256 MB, read + write): {speed / 1e9:.1f} GB/s\n")
    print("| points | precompute s | SkinPoints ms | correction ms (1 thread) | × SkinPoints "
          "| wall ms/frame, 1 thread | 2 threads | passes | sparse products "
          "| bytes touched MB | floor ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['points']:,} | {r['precompute']:.2f} | {r['native'] * 1e3:.2f} "
              f"| {r['correction'] * 1e3:.1f} | {r['correction'] / r['native']:.0f} "
              f"| {r['wall1'] * 1e3:.1f} | {r['wall2'] * 1e3:.1f} | {r['passes']} "
              f"| {r['products']} | {r['bytes'] / 1e6:.0f} | {r['bytes'] / speed * 1e3:.1f} |")
    figure, axis = plt.subplots(figsize=(6.4, 4.0))
    x = [r["points"] for r in rows]
    for key, label in (("wall1", "correction, 1 thread (wall per frame)"),
                       ("wall2", "correction, 2 threads (wall per frame)"),
                       ("native", "UsdSkel.SkinPoints")):
        axis.loglog(x, [r[key] * 1e3 for r in rows], "o-", label=label)
    axis.loglog(x, [r["bytes"] / speed * 1e3 for r in rows], "k--",
                label="floor: bytes touched / bandwidth")
    axis.set_xlabel("points")
    axis.set_ylabel("ms per frame")
    axis.set_title("Default correction per frame, 20-joint tube")
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(args.out, dpi=110)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()

"""Where one bake frame's time goes, pass by pass, on the bench_bake.py character.

Reads the 100k-point character through volskin's own reader, runs the per-mesh precompute,
then times every pass of ``bake.bake_together``'s frame function on one thread (native skinning,
the correction, the normal fans, the write-back to mesh space, the extent, the normals), and
the correction's own functions with ``cProfile``. Prints a median per pass over ``--frames``
frames and the share of a frame.

With ``--startup`` it prints instead what a fresh process imports for a plain and for a
corrected bake (``python -X importtime`` over the modules ``volskin bake`` loads, since the
command line keeps its own stderr), grouped by package, median of five processes, and the
floor that numba itself sets on a corrected bake: what a fresh process pays to import it and
to load one cached, trivial kernel (time and resident memory, over numpy, scipy.sparse and
usd-core).

Run: ``python benchmarks/profile_frame.py [--frames 12] [--top 15] [--startup]``.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
from make_samples import Character, write_character  # noqa: E402

from volskin_cli._memory import keep_freed_memory  # noqa: E402
from volskin_cli.bake import BakeOptions, prepare_scene_mesh, read_input  # noqa: E402
from volskin_cli.normals import rotate_between, smooth_fans  # noqa: E402
from volskin_cli.skinning import NativeSkinner, compute_extent  # noqa: E402
from volskin_cli.solver import correct_frame  # noqa: E402

PLAIN = ("volskin_cli.cli", "volskin_cli.skinning", "volskin_cli.formats.usd.read",
         "volskin_cli.formats.usd.write")
CORRECTED = (*PLAIN, "volskin_cli.solver", "volskin_cli.normals")
GROUPS = ("click", "numpy", "pxr", "scipy", "numba", "llvmlite")


def import_costs(modules: tuple[str, ...]) -> dict[str, float]:
    """Seconds of import per package (self times summed) for one fresh process."""
    code = "import " + ", ".join(modules)
    result = subprocess.run([sys.executable, "-X", "importtime", "-c", code],
                            capture_output=True, text=True, check=True)
    costs = dict.fromkeys((*GROUPS, "volskin_cli", "other"), 0.0)
    for line in result.stderr.splitlines():
        match = re.match(r"import time:\s+(\d+) \|\s+\d+ \|\s*(\S+)", line)
        if match:
            top = match.group(2).split(".")[0]
            costs[top if top in costs else "other"] += int(match.group(1)) / 1e6
    return costs


FLOOR = """
import os, sys, time
def resident():
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
marks = [("python", time.perf_counter(), resident())]
def mark(name):
    marks.append((name, time.perf_counter(), resident()))
import numpy; import scipy.sparse; from pxr import Usd, UsdSkel; mark("numpy, scipy, usd-core")
import numba; mark("import numba")
sys.path.insert(0, sys.argv[1]); import trivial_kernel
trivial_kernel.total(numpy.ones(3)); mark("first call of a cached kernel")
print(";".join(f"{name}|{seconds}|{mb}" for name, seconds, mb in marks))
"""
KERNEL = """
import numba
@numba.njit(cache=True, nogil=True)
def total(values):
    sum = 0.0
    for value in values:
        sum += value
    return sum
"""


def numba_floor() -> None:
    """numba's own start on a warm cache, in fresh processes: the part of a corrected bake's
    fixed start and memory that no volskin code can remove (Linux: resident from /proc)."""
    if not Path("/proc/self/statm").exists():
        print("\n(numba's floor: needs /proc, skipped)")
        return
    with tempfile.TemporaryDirectory() as folder:
        (Path(folder) / "trivial_kernel.py").write_text(KERNEL)
        env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(folder) / "cache")}
        command = [sys.executable, "-c", FLOOR, folder]
        subprocess.run(command, check=True, env=env, capture_output=True)  # compile, cache
        runs = [[row.split("|") for row in subprocess.run(
            command, check=True, env=env, capture_output=True, text=True).stdout.split(";")]
            for _ in range(5)]
    print("\nnumba's floor (fresh processes on a warm cache, median of 5):\n")
    print("| step | ms | resident MB after | MB added |")
    print("|---|---|---|---|")
    for k in range(1, len(runs[0])):
        ms = statistics.median((float(r[k][1]) - float(r[k - 1][1])) * 1e3 for r in runs)
        after = statistics.median(float(r[k][2]) for r in runs)
        added = statistics.median(float(r[k][2]) - float(r[k - 1][2]) for r in runs)
        print(f"| {runs[0][k][0]} | {ms:.0f} | {after:.0f} | {added:.0f} |")


def startup() -> None:
    bare = statistics.median(_seconds([sys.executable, "-c", "pass"]) for _ in range(5))
    print(f"python -c pass: {bare * 1e3:.0f} ms\n")
    print("| import | plain bake ms | corrected bake ms |")
    print("|---|---|---|")
    runs = {name: [import_costs(modules) for _ in range(5)]
            for name, modules in (("plain", PLAIN), ("corrected", CORRECTED))}
    for key in (*GROUPS, "volskin_cli", "other"):
        plain, corrected = (statistics.median(r[key] for r in runs[n]) * 1e3 for n in runs)
        print(f"| {key} | {plain:.0f} | {corrected:.0f} |")
    plain, corrected = (statistics.median(sum(r.values()) for r in runs[n]) * 1e3 for n in runs)
    print(f"| **all** | {plain:.0f} | {corrected:.0f} |")
    numba_floor()


def _seconds(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--top", type=int, default=15, help="cProfile rows to print")
    parser.add_argument("--startup", action="store_true", help="import costs instead")
    args = parser.parse_args()
    keep_freed_memory()  # as the command line does: frames reuse freed memory
    if args.startup:
        startup()
        return
    with tempfile.TemporaryDirectory() as folder:
        source = write_character(Path(folder) / "big.usdc", Character(
            bones=4, rings=999, sides=100, influences=4, blend=0.5, frames=48,
            twist_degrees=90.0))
        options = BakeOptions()
        mesh = read_input(source, options).meshes[0]
    settings = options.settings
    start = time.perf_counter()
    pre = prepare_scene_mesh(mesh, settings)
    precompute = time.perf_counter() - start
    skinner = NativeSkinner(mesh, settings.skinning_method(mesh.skinning_method))
    solve = settings.solve_options()
    fans = (None if mesh.normals is None else smooth_fans(
        mesh.face_vertex_counts, mesh.face_vertex_indices, pre.weld_map, mesh.normals,
        mesh.normals_interpolation == "faceVarying"))
    print(f"mesh: {mesh.num_points:,} points, {len(mesh.face_vertex_counts):,} faces, "
          f"normals {'authored' if fans else 'none'}, skinning {skinner.method} "
          f"(the default's hybrid: linear, dual quaternions where a pair twists, blended); "
          f"precompute {precompute:.3f} s")

    passes: dict[str, list[float]] = {}

    def timed(name, work):
        begin = time.perf_counter()
        value = work()
        passes.setdefault(name, []).append(time.perf_counter() - begin)
        return value

    # The first corrected frame also builds what the precompute leaves to first use (the
    # shells, the neighbour averages): time it apart, then profile frames that find it built.
    start = time.perf_counter()
    correct_frame(pre, skinner.skin_with_reference(len(mesh.times) - 1)[0].astype(np.float64),
                  options=solve, root_rotation=mesh.root_motion[-1, :3, :3],
                  joint_bends=skinner.joint_bends(len(mesh.times) - 1))
    print(f"first corrected frame (builds the shells and averages): "
          f"{time.perf_counter() - start:.3f} s")
    profile = cProfile.Profile()
    # Frames across the clip, leaving out the rest pose (nothing to correct there).
    for frame in np.linspace(len(mesh.times) // 4, len(mesh.times) - 1, args.frames).astype(int):
        skinned, reference = timed("skinning (UsdSkel.SkinPoints)",
                                   lambda f=frame: skinner.skin_with_reference(f))
        base = timed("float32 -> float64", lambda s=skinned: s.astype(np.float64))
        bends = timed("joint bends", lambda f=frame: skinner.joint_bends(f))
        profile.enable()
        corrected, _ = timed("correct_frame", lambda b=base, f=frame, j=bends:
                             correct_frame(pre, b, options=solve,
                                           root_rotation=mesh.root_motion[f, :3, :3],
                                           joint_bends=j))
        profile.disable()
        turn = None
        if fans is not None:
            before, after = timed("normal fans before/after", lambda c=corrected, r=reference: (
                fans.normals(np.asarray(r, np.float64)), fans.normals(np.asarray(c, np.float64))))

            def turn(values, before=before, after=after):
                return rotate_between(values, before, after)
        out = timed("to mesh space", lambda c=corrected, f=frame: skinner.mesh_space_frame(c, f))
        timed("extent", lambda o=out: compute_extent(o))
        if mesh.normals is not None:
            timed("skin + turn normals", lambda f=frame, t=turn: skinner.skin_normals(f, t))
        timed("finite checks", lambda o=out: np.isfinite(o).all())

    total = sum(statistics.median(v) for v in passes.values())
    native = statistics.median(passes["skinning (UsdSkel.SkinPoints)"])
    print(f"\n| pass | ms per frame (median of {args.frames}) | share | × skinning |")
    print("|---|---|---|---|")
    for name, values in passes.items():
        ms = statistics.median(values)
        print(f"| {name} | {ms * 1e3:.2f} | {ms / total:.0%} | {ms / native:.1f} |")
    print(f"| **frame** | {total * 1e3:.2f} | 100% | {total / native:.1f} |")
    print(f"\ncorrect_frame, by function (cProfile, {args.frames} frames, own time):")
    stats = pstats.Stats(profile)
    stats.sort_stats("tottime").print_stats(args.top)


if __name__ == "__main__":
    main()

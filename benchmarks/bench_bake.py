"""Whole-process speed of ``volskin bake`` against UsdSkel.BakeSkinning on the same asset.

Generates a 100k-point character (``--frames``, default 48), then times, as fresh processes in
the same run, alternating, ``--repeat`` times each:
- the anchor: open the stage, ``UsdSkel.BakeSkinning``, ``Stage.Export`` to .usdc;
- ``volskin bake IN OUT --method none`` (issue 12: <= 1.4x at 48 frames, <= 1.2x at 480);
- ``volskin bake IN OUT`` with the default correction (<= 2.0x at 48 frames, <= 1.6x at 480).
Prints each median, its ratio to the anchor's and the median peak RSS of each. Before them it
times one corrected bake with an empty compiled-kernel cache (``NUMBA_CACHE_DIR``, a fresh
folder): the cold first run, compiling included; the timed runs then use that cache.
``--only none`` times the anchor and the plain bake alone; ``--normals`` gives the character
authored vertex normals (as most production meshes have: the bake then skins them, and a
corrected bake turns them with its surface). volskin's modules are compiled
first, as an installed package's are (under ``PYTHONDONTWRITEBYTECODE`` every run would
otherwise compile them again, 0.1 s a process that usd-core's own modules never pay).
"""

from __future__ import annotations

import argparse
import compileall
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
import numpy as np  # noqa: E402
from make_samples import Character, write_character  # noqa: E402
from pxr import Usd, UsdGeom, Vt  # noqa: E402

REFERENCE = """
import sys
from pxr import Usd, UsdSkel
stage = Usd.Stage.Open(sys.argv[1])
assert UsdSkel.BakeSkinning(stage.Traverse())
stage.Export(sys.argv[2])
"""


def timed(command: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of one process."""
    start = time.perf_counter()
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, env=env)
    _, status, usage = os.wait4(process.pid, 0)
    elapsed = time.perf_counter() - start
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode:
        raise subprocess.CalledProcessError(process.returncode, command)
    return elapsed, usage.ru_maxrss / 1024.0


def author_normals(source: Path) -> None:
    """Give the character's mesh its rest pose's area-weighted vertex normals."""
    stage = Usd.Stage.Open(str(source))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Arm"))
    points = np.array(mesh.GetPointsAttr().Get(), np.float64)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    starts = np.cumsum(counts) - counts
    normals = np.zeros_like(points)
    for k in range(1, counts.max() - 1):  # fan triangles (0, k, k + 1) of every face
        has = counts > k + 1
        a, b, c = (indices[starts[has] + j] for j in (0, k, k + 1))
        face = np.cross(points[b] - points[a], points[c] - points[a])
        for corner in (a, b, c):
            np.add.at(normals, corner, face)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    stage.Save()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--only", choices=("none",), help="time the anchor and this bake only")
    parser.add_argument("--normals", action="store_true", help="author vertex normals")
    args = parser.parse_args()
    compileall.compile_dir(Path(__file__).resolve().parents[1] / "volskin_cli", quiet=1)
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        source = write_character(folder / "big.usdc", Character(
            bones=4, rings=999, sides=100, influences=4, blend=0.5, frames=args.frames,
            twist_degrees=90.0))
        if args.normals:
            author_normals(source)
        stage = Usd.Stage.Open(str(source))
        points = len(stage.GetPrimAtPath("/Character/Arm").GetAttribute("points").Get())
        print(f"asset: {points:,} points, {args.frames} frames, 4 joints, "
              f"{'vertex normals' if args.normals else 'no normals'} "
              f"({source.stat().st_size:,} B)")
        env = {**os.environ, "NUMBA_CACHE_DIR": str(folder / "kernels")}
        volskin = [sys.executable, "-m", "volskin_cli", "bake", str(source),
                   str(folder / "volskin.usdc"), "-q"]
        cold, cold_rss = timed(volskin, env) if args.only is None else (0.0, 0.0)
        commands = {"reference": [sys.executable, "-c", REFERENCE, str(source),
                                  str(folder / "reference.usdc")],
                    "none": [*volskin, "--method", "none"], "corrected": volskin}
        if args.only is not None:
            del commands["corrected"]
        runs: dict[str, list[tuple[float, float]]] = {k: [] for k in commands}
        for _ in range(args.repeat):
            for name, command in commands.items():
                runs[name].append(timed(command, env))
        (ref, ref_rss), (plain, plain_rss), *rest = (
            (statistics.median(t for t, _ in runs[k]), statistics.median(m for _, m in runs[k]))
            for k in commands)
        print(f"UsdSkel.BakeSkinning + Export:     {ref:.3f} s (median of {args.repeat})  "
              f"peak RSS {ref_rss:.0f} MB")
        print(f"volskin bake --method none:        {plain:.3f} s  ratio {plain / ref:.2f}  "
              f"peak RSS {plain_rss:.0f} MB ({plain_rss / ref_rss:.2f}x)")
        if not rest:
            return
        (corrected, corrected_rss), = rest
        print(f"volskin bake (default, corrected): {corrected:.3f} s  ratio "
              f"{corrected / ref:.2f}  peak RSS {corrected_rss:.0f} MB "
              f"({corrected_rss / ref_rss:.2f}x)")
        print(f"  cold first run (empty kernel cache, compiling): {cold:.3f} s  ratio "
              f"{cold / ref:.2f}  peak RSS {cold_rss:.0f} MB")


if __name__ == "__main__":
    main()

"""Whole-process speed of ``volskin bake`` against UsdSkel.BakeSkinning on the same asset.

Generates a 100k-point, 48-frame character, then times, as fresh processes in the same run:
- the reference: open the stage, ``UsdSkel.BakeSkinning``, ``Stage.Export`` to .usdc;
- ``volskin bake IN OUT --method none`` (goal: <= 1.5x the reference);
- ``volskin bake IN OUT`` with the default correction (product goal: <= 3x).
Prints each median over ``--repeat`` runs and the ratios.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
from make_samples import Character, write_character  # noqa: E402
from pxr import Usd  # noqa: E402

REFERENCE = """
import sys
from pxr import Usd, UsdSkel
stage = Usd.Stage.Open(sys.argv[1])
assert UsdSkel.BakeSkinning(stage.Traverse())
stage.Export(sys.argv[2])
"""


def timed(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--frames", type=int, default=48)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        source = write_character(folder / "big.usdc", Character(
            bones=4, rings=999, sides=100, influences=4, blend=0.5, frames=args.frames,
            twist_degrees=90.0))
        stage = Usd.Stage.Open(str(source))
        points = len(stage.GetPrimAtPath("/Character/Arm").GetAttribute("points").Get())
        print(f"asset: {points:,} points, {args.frames} frames, 4 joints "
              f"({source.stat().st_size:,} B)")
        volskin = [sys.executable, "-m", "volskin_cli", "bake", str(source),
                   str(folder / "volskin.usdc"), "-q"]
        runs: dict[str, list[float]] = {"reference": [], "none": [], "corrected": []}
        for _ in range(args.repeat):
            runs["reference"].append(timed([sys.executable, "-c", REFERENCE, str(source),
                                            str(folder / "reference.usdc")]))
            runs["none"].append(timed([*volskin, "--method", "none"]))
            runs["corrected"].append(timed(volskin))
        ref, plain, corrected = (statistics.median(runs[k]) for k in runs)
        print(f"UsdSkel.BakeSkinning + Export:   {ref:.3f} s (median of {args.repeat})")
        print(f"volskin bake --method none:      {plain:.3f} s  ratio {plain / ref:.2f}")
        print(f"volskin bake (default, corrected): {corrected:.3f} s  ratio "
              f"{corrected / ref:.2f}")


if __name__ == "__main__":
    main()

"""Whole-process speed of ``volskin bake --method none`` against UsdSkel.BakeSkinning.

Generates a 100k-point, 48-frame character, then times, as fresh processes in the same run:
- the reference: open the stage, ``UsdSkel.BakeSkinning``, ``Stage.Export`` to .usdc;
- volskin: ``python -m volskin_cli bake IN OUT --method none -q``.
Prints each median over ``--repeat`` runs and the ratio volskin / reference (goal: <= 1.5).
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
        points = len(Usd.Stage.Open(str(source)).GetPrimAtPath("/Character/Arm")
                     .GetAttribute("points").Get())
        print(f"asset: {points:,} points, {args.frames} frames, 4 joints "
              f"({source.stat().st_size:,} B)")
        reference, ours = [], []
        for _ in range(args.repeat):
            reference.append(timed([sys.executable, "-c", REFERENCE, str(source),
                                    str(folder / "reference.usdc")]))
            ours.append(timed([sys.executable, "-m", "volskin_cli", "bake", str(source),
                               str(folder / "volskin.usdc"), "--method", "none", "-q"]))
        ref, mine = statistics.median(reference), statistics.median(ours)
        print(f"UsdSkel.BakeSkinning + Export: {ref:.3f} s (median of {args.repeat})")
        print(f"volskin bake --method none:    {mine:.3f} s (median of {args.repeat})")
        print(f"ratio volskin / BakeSkinning:  {mine / ref:.2f}")


if __name__ == "__main__":
    main()

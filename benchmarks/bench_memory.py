"""Peak memory and wall time of one-file against ``--chunk`` bakes as the frame count grows.

Generates the bench_bake.py character (100k points, 4 joints) at each frame count, then runs,
each as a fresh process whose peak RSS is read by a wrapper process
(``resource.getrusage(RUSAGE_CHILDREN)``, which then has only that one child):

- the reference: open the stage, ``UsdSkel.BakeSkinning``, ``Stage.Export`` to .usdc;
- ``volskin bake IN OUT.usdc`` (one file) and ``volskin bake IN OUT.usdc --chunk N``.

Prints peak RSS and seconds per run, as ratios to the reference where it ran, and the growth of
the chunked bake's peak RSS from the smallest to the largest frame count (goal: < 10 %). The
reference and the one-file bake hold every frame in memory, so they are skipped above
``--whole-max`` frames (about 1.2 MB per frame each at 100k points).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
from make_samples import Character, write_character  # noqa: E402

REFERENCE = """
import sys
from pxr import Usd, UsdSkel
stage = Usd.Stage.Open(sys.argv[1])
assert UsdSkel.BakeSkinning(stage.Traverse())
stage.Export(sys.argv[2])
"""

MEASURE = """
import json, resource, subprocess, sys, time
start = time.perf_counter()
subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)
seconds = time.perf_counter() - start
peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
print(json.dumps({"seconds": seconds, "peak_rss": peak}))
"""


def measure(command: list[str]) -> dict:
    """Peak RSS (bytes) and wall time (s) of ``command`` as a fresh child process."""
    result = subprocess.run([sys.executable, "-c", MEASURE, *command], check=True,
                            capture_output=True, text=True)
    return json.loads(result.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default="48,480,4800",
                        help="comma-separated frame counts (default 48,480,4800)")
    parser.add_argument("--chunk", type=int, default=48, help="frames per chunk (default 48)")
    parser.add_argument("--method", default="local", help="volskin --method (default local)")
    parser.add_argument("--method-above", type=int, default=480, metavar="N",
                        help="above N frames bake with --method none instead (default 480: "
                             "the corrected 4800-frame bake takes too long on a shared node)")
    parser.add_argument("--whole-max", type=int, default=480, metavar="N",
                        help="run the reference and the one-file bake only up to N frames")
    args = parser.parse_args()
    counts = [int(x) for x in args.frames.split(",")]
    rows = []
    for frames in counts:
        with tempfile.TemporaryDirectory() as folder:
            folder = Path(folder)
            source = write_character(folder / "big.usdc", Character(
                bones=4, rings=999, sides=100, influences=4, blend=0.5, frames=frames,
                twist_degrees=90.0))
            method = args.method if frames <= args.method_above else "none"
            bake = [sys.executable, "-m", "volskin_cli", "bake", str(source)]
            row = {"frames": frames, "method": method}
            if frames <= args.whole_max:
                row["reference"] = measure([sys.executable, "-c", REFERENCE, str(source),
                                            str(folder / "reference.usdc")])
                row["one_file"] = measure([*bake, str(folder / "one.usdc"), "-q",
                                           "--method", method])
            out = folder / "chunked" / "shot.usdc"
            out.parent.mkdir()
            row["chunked"] = measure([*bake, str(out), "-q", "--method", method, "--chunk",
                                      str(args.chunk)])
            shutil.rmtree(out.parent)
            rows.append(row)
            print(_line(row), flush=True)
    chunked = [row["chunked"]["peak_rss"] for row in rows]
    growth = chunked[-1] / chunked[0] - 1
    print(f"chunked peak RSS growth {counts[0]} -> {counts[-1]} frames: {growth:+.1%} "
          f"(goal < 10 %): {'pass' if growth < 0.10 else 'FAIL'}")


def _line(row: dict) -> str:
    parts = [f"{row['frames']:>5} frames ({row['method']}):"]
    reference = row.get("reference")
    for name in ("reference", "one_file", "chunked"):
        if name not in row:
            parts.append(f"{name} not run")
            continue
        run = row[name]
        text = f"{name} {run['peak_rss'] / 2**20:,.0f} MB {run['seconds']:.1f} s"
        if reference and name != "reference":
            text += (f" ({run['peak_rss'] / reference['peak_rss']:.2f}x RSS, "
                     f"{run['seconds'] / reference['seconds']:.2f}x time)")
        parts.append(text)
    return "  ".join(parts)


if __name__ == "__main__":
    main()

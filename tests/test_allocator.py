"""Memory policy of a bake: the command line keeps freed memory for the next frame (glibc's
malloc), so corrected frames on two threads stop faulting their temporaries' pages in afresh,
and the baked frames (in VtArrays) stay under the memory cap (README "Performance")."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

# Two threads allocating and dropping arrays of 1 to 10 MB, as corrected frames do; prints the
# page faults of a second round, after the first has warmed the allocator up.
ROUNDS = """
import resource, sys, threading
import numpy as np
if sys.argv[1] == "keep":
    from volskin_cli._memory import keep_freed_memory
    assert keep_freed_memory()

def frames(seed):
    rng = np.random.default_rng(seed)
    for _ in range(10):
        temporaries = [np.ones(int(n)) for n in rng.integers(100_000, 1_200_000, size=12)]
        del temporaries

def round_():
    threads = [threading.Thread(target=frames, args=(seed,)) for seed in (1, 2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()

round_()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
round_()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def faults(mode: str) -> int:
    result = subprocess.run([sys.executable, "-c", ROUNDS, mode], capture_output=True,
                            text=True, check=True)
    return int(result.stdout)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_kept_memory_is_reused_instead_of_faulted_in_again():
    # Medians of three processes each, as a loaded machine spreads single runs: kept, some
    # hundreds to a few thousand faults; not kept, tens of thousands (2.5x to 3000x seen).
    kept = sorted(faults("keep") for _ in range(3))[1]
    default = sorted(faults("default") for _ in range(3))[1]
    assert kept * 2 < default, (kept, default)



CAPPED = """
import resource
import numpy as np
from volskin_cli._vt import in_vtarray
resource.setrlimit(resource.RLIMIT_DATA, (300 << 20, resource.getrlimit(resource.RLIMIT_DATA)[1]))
frame = np.ones((1_000_000, 3), np.float32)
try:
    frames = [in_vtarray(frame) for _ in range(100)]  # 1.2 GB
    print("allocated")
except MemoryError:
    print("refused")
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux enforces RLIMIT_DATA")
def test_baked_frames_count_against_the_memory_cap():
    """The memory cap (``RLIMIT_DATA``) refuses frames kept past it, as it refuses numpy's own
    arrays: a bake's frames live in VtArrays, which usd-core allocates from the heap, and an
    allocation refused there is a ``MemoryError`` (not an abort)."""
    result = subprocess.run([sys.executable, "-c", CAPPED], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == "refused"


# Runs the command line's entry point (or, as the control, the click command alone) on
# ``--help``, then asks glibc what happens to an 8 MB block: mapped on its own (mallinfo2's
# hblkhd) or taken from the heap, and whether the heap still holds it once it is freed.
ENTRY = """
import ctypes, sys
class Info(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks",
                "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL(None)
libc.mallinfo2.restype = Info
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]
if sys.argv[1] == "entry point":
    from volskin_cli._launch import main
else:
    from volskin_cli.cli import main
sys.argv = ["volskin", "--help"]
try:
    main()
except SystemExit:
    pass
SIZE = 8 << 20
before = libc.mallinfo2()
block = libc.malloc(SIZE)
mapped = libc.mallinfo2().hblkhd - before.hblkhd >= SIZE
libc.free(block)
kept = libc.mallinfo2().fordblks >= SIZE  # the heap's free bytes: the block, not trimmed
print(mapped, kept, file=sys.stderr)
"""


def _block_fate(how: str) -> str:
    result = subprocess.run([sys.executable, "-c", ENTRY, how], capture_output=True,
                            text=True, check=True)
    return result.stderr.strip()


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_the_volskin_entry_point_keeps_freed_memory():
    """``volskin`` (``_launch.main``) sets glibc's thresholds before the command runs: a frame-
    sized block then comes from the heap and stays there once freed, where glibc's defaults
    (the click command run directly, as the control) map it on its own and unmap it."""
    assert _block_fate("entry point") == "False True"
    assert _block_fate("control").startswith("True")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmData is read from /proc")
def test_frames_held_past_the_cap_are_out_of_memory_before_anything_is_written(tmp_path):
    """A bake's frames are made under no cap but count against it once writing starts: past
    it, writing is refused as out of memory at once, where usd-core's first refused
    allocation, reading the source again, would have called the source corrupt."""
    import numpy as np
    from conftest import SAMPLES

    from volskin_cli._memory import data_size
    from volskin_cli.bake import write_baked
    from volskin_cli.formats import ReadOptions, read_scene
    from volskin_cli.model import BakedScene, MeshCache

    scene = read_scene(SAMPLES / "elbow.usda", ReadOptions(frames=(1.0, 2.0)))
    (mesh,) = scene.meshes
    cache = MeshCache(mesh=mesh, points=np.zeros((2, mesh.num_points, 3), np.float32),
                      extents=np.zeros((2, 2, 3), np.float32))
    baked = BakedScene(scene=scene, meshes=(cache,))
    with pytest.raises(MemoryError, match="already take .* leaving nothing to write them"):
        write_baked(baked, tmp_path / "o.usdc", max_memory=data_size() // 2)
    assert list(tmp_path.iterdir()) == []
    write_baked(baked, tmp_path / "o.usdc", max_memory=data_size() + (512 << 20))
    assert [path.name for path in tmp_path.iterdir()] == ["o.usdc"]

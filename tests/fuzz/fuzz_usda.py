"""atheris harness for the USD reader and writer: bytes as a ``.usda`` layer, mutated by tokens.
``python tests/fuzz/fuzz_usda.py CORPUS -max_total_time=900`` (README: Tests)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from harness import main, usda_mutator
from make_samples import Character, write_character

if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as folder:
        path = write_character(Path(folder) / "seed.usda",
                               Character(rings=4, sides=6, frames=3, bones=2))
        seeds = {"small.usda": path.read_bytes()}
    main(seeds, lambda data: ".usda", usda_mutator)

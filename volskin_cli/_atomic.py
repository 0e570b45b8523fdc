"""Publish output files atomically: temporary file in the target folder, then ``os.replace``."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from .errors import OutputError


def temporary_sibling(final: Path, tag: str = "") -> Path:
    """A temporary name beside ``final`` that keeps the real extension last (USD needs it)."""
    return final.with_name(f"{final.stem}{tag}.tmp-{os.getpid()}{final.suffix}")


@contextlib.contextmanager
def atomic_outputs(finals: list[Path]) -> Iterator[list[Path]]:
    """Yield temporary paths for ``finals``; rename all into place only if the block succeeds.

    On any exception every temporary file is removed and previous outputs stay untouched.
    Files are renamed in the given order, so put an anchor/manifest file last.
    """
    for final in finals:
        if not final.parent.is_dir():
            raise OutputError(final, "output folder does not exist")
        if not os.access(final.parent, os.W_OK):
            raise OutputError(final, "output folder is not writable")
    temps = [temporary_sibling(final) for final in finals]
    try:
        yield temps
        for temp, final in zip(temps, finals, strict=True):
            os.replace(temp, final)
    finally:
        for temp in temps:
            with contextlib.suppress(FileNotFoundError):
                temp.unlink()

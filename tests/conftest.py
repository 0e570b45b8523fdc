"""Shared test fixtures: paths into ../shared and a subprocess runner for the real CLI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "samples"))  # make_samples: the generator of bundled assets
SHARED = REPO.parent / "shared"
EXTERNAL = SHARED / "samples-external"
OPENUSD = EXTERNAL / "usd" / "openusd"
USD_WG = EXTERNAL / "usd" / "usd-wg"
KHRONOS = EXTERNAL / "gltf" / "khronos"
ASSET_GENERATOR = EXTERNAL / "gltf" / "asset-generator"
SAMPLES = REPO / "samples"


def run_cli(*args: str | os.PathLike, check: bool = False, **kwargs) -> subprocess.CompletedProcess:
    """Run ``volskin`` as a real subprocess (``python -m volskin_cli``), capturing text output."""
    result = subprocess.run(
        [sys.executable, "-m", "volskin_cli", *map(str, args)],
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        timeout=600,
        **kwargs,
    )
    if check and result.returncode != 0:
        raise AssertionError(
            f"volskin {' '.join(map(str, args))} exited {result.returncode}:\n{result.stderr}"
        )
    return result


@pytest.fixture
def cli():
    return run_cli

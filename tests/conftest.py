"""Test fixtures: paths to the bundled third-party assets and a subprocess runner for the CLI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "samples"))  # make_samples: the generator of bundled assets
DATA = REPO / "tests" / "data"  # third-party assets, byte for byte; see tests/data/SOURCES.md
OPENUSD = DATA / "usd" / "openusd"
USD_WG = DATA / "usd" / "usd-wg"
KHRONOS = DATA / "gltf" / "khronos"
ASSET_GENERATOR = DATA / "gltf" / "asset-generator"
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


def peak_rss_of_cli(*args: str | os.PathLike) -> int:
    """Peak RSS in bytes of one ``volskin`` run in a fresh process (``wait4``), which must
    succeed."""
    process = subprocess.Popen([sys.executable, "-m", "volskin_cli", *map(str, args)],
                               stdin=subprocess.DEVNULL)
    _, status, usage = os.wait4(process.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, args
    return usage.ru_maxrss * (1 if sys.platform == "darwin" else 1024)


@pytest.fixture
def cli():
    return run_cli


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """A test that passed but could not run the glTF validator is reported as skipped, with why."""
    import gltf_reference

    if call.when == "setup":
        gltf_reference.skipped_validations.clear()
    report = yield
    if call.when == "call" and report.passed and gltf_reference.skipped_validations:
        report.outcome = "skipped"
        report.longrepr = (str(item.path), item.location[1] + 1,
                           f"Skipped: {gltf_reference.skipped_validations[0]}")
    return report

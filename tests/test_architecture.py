"""The layering the code promises: readers and writers meet only at the model; the solver
layer is pure numpy; only the CLI prints or exits."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "volskin_cli"
PURE = {"volume.py", "regions.py", "solver.py", "options.py", "model.py", "frames.py", "report.py",
        "errors.py", "normals.py", "correctives.py", "diff.py", "_kernels.py",
        "proximity.py", "vectors.py"}
COMPILED = {"_kernels.py"}  # the per-frame hot path may also use numba (issue 12)
PXR_ALLOWED = {"skinning.py", "_vt.py"}


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_pure_modules_import_only_numpy_and_the_standard_library():
    for name in sorted(PURE):
        path = PACKAGE / name
        if path.exists():
            third_party = imported_modules(path) - set(sys.stdlib_module_names)
            allowed = {"numpy", "scipy", "volskin_cli"} | ({"numba"} if name in COMPILED else set())
            assert third_party <= allowed, f"{name} imports {third_party}"


def test_only_the_kernels_import_numba():
    for path in PACKAGE.rglob("*.py"):
        if path.name not in COMPILED:
            assert "numba" not in imported_modules(path), path.name


def test_only_formats_and_skinning_touch_pxr_or_pygltflib():
    for path in PACKAGE.rglob("*.py"):
        relative = path.relative_to(PACKAGE)
        if relative.parts[0] == "formats" or relative.name in PXR_ALLOWED:
            continue
        assert not imported_modules(path) & {"pxr", "pygltflib"}, relative


def test_only_the_cli_imports_click_or_exits():
    for path in PACKAGE.rglob("*.py"):
        if path.name in ("cli.py", "__main__.py"):
            continue
        source = path.read_text()
        assert "click" not in imported_modules(path), path.name
        assert not re.search(r"\bsys\.exit\b|(?<![\w.])print\(", source), path.name


def test_ruff_clean():
    result = subprocess.run([sys.executable, "-m", "ruff", "check", str(PACKAGE),
                             str(PACKAGE.parent / "tests")], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def _probe(code: str) -> str:
    """What ``code`` prints in a fresh interpreter (what it imported is then its own doing)."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout


def test_the_package_loads_its_api_on_first_use():
    """``import volskin_cli`` is free (the command line handles signals from its first
    moment), and every public name still resolves."""
    probe = ("import sys, volskin_cli as v\n"
             "heavy = sorted({'numpy', 'pxr', 'click', 'pygltflib'} & set(sys.modules))\n"
             "names = [getattr(v, n).__name__ for n in v.__all__]\n"
             "print(heavy, len(names))")
    printed = _probe(probe)
    import volskin_cli

    assert printed.split("]")[0] == "[", printed
    assert printed.split()[-1] == str(len(volskin_cli.__all__))


def test_public_names_survive_their_modules_being_imported():
    """``volskin_cli.bake`` is the function also after the command line imported the module
    of the same name."""
    probe = ("import importlib, volskin_cli\nimportlib.import_module('volskin_cli.cli')\n"
             "from volskin_cli import bake, prepare\n"
             "print(callable(volskin_cli.bake), bake.__module__, prepare.__name__)")
    assert _probe(probe).split() == ["True", "volskin_cli.bake", "prepare"]


def test_help_loads_no_usd_core():
    """``volskin --help`` (and any command that skins nothing) leaves usd-core unloaded: its
    import is about half a second, the cost of a whole small bake."""
    probe = ("import sys\nfrom volskin_cli.cli import cli\n"
             "try:\n    cli.main(['--help'], standalone_mode=False)\n"
             "except SystemExit:\n    pass\n"
             "print(sorted({'pxr', 'scipy', 'pygltflib'} & set(sys.modules)))\n")
    printed = _probe(probe)
    assert printed.splitlines()[-1] == "[]", printed

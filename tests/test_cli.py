"""The CLI contract every command follows: help, progress, quiet, report, exit codes."""

from __future__ import annotations

import json

from conftest import OPENUSD, SAMPLES


def test_help_explains_exit_codes(cli):
    result = cli("bake", "--help")
    assert result.returncode == 0
    for text in ("--frames", "--method", "--report", "ALF_PROGRESS", "Exit codes", "66", "73"):
        assert text in result.stdout


def test_farm_progress_lines_on_stdout_when_not_a_terminal(tmp_path, cli):
    result = cli("bake", SAMPLES / "elbow.usda", tmp_path / "out.usda")
    assert result.returncode == 0
    lines = result.stdout.splitlines()
    assert lines and all(line.startswith("ALF_PROGRESS ") and line.endswith("%")
                         for line in lines)
    assert lines[-1] == "ALF_PROGRESS 100%"
    percents = [int(line.split()[1][:-1]) for line in lines]
    assert percents == sorted(percents)
    assert "volskin: baked 1 mesh(es)" in result.stderr


def test_quiet_prints_nothing(tmp_path, cli):
    result = cli("bake", SAMPLES / "elbow.usda", tmp_path / "out.usda", "--quiet")
    assert result.returncode == 0
    assert result.stdout == ""
    assert result.stderr == ""


def test_report_json(tmp_path, cli):
    report_path = tmp_path / "report.json"
    result = cli("bake", OPENUSD / "bakeSkinning" / "lbs.usda", tmp_path / "out.usdc",
                 "--method", "none", "--report", report_path, "-q")
    assert result.returncode == 0
    report = json.loads(report_path.read_text())
    assert report["method"] == "none"
    assert report["summary"]["meshes"] == 4
    assert report["summary"]["rigid_prims"] == 3
    assert {m["prim_path"] for m in report["meshes"]} == {
        "/Root/Mesh", "/Root/MeshWithNormals", "/Root/MeshWithFaceVaryingNormals", "/Root/Curves"}
    assert all(m["frames"] == 30 for m in report["meshes"])


def test_report_to_stdout_is_pure_json(tmp_path, cli):
    result = cli("bake", SAMPLES / "elbow.usda", tmp_path / "out.usda", "--report", "-")
    assert result.returncode == 0
    assert json.loads(result.stdout)["summary"]["frames"] == 24

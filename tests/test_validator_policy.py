"""No Khronos validator: the glTF tests skip with a reason; under CI's flag they fail instead."""

from __future__ import annotations

import shutil

import gltf_reference
import pytest
from conftest import SAMPLES


@pytest.fixture
def no_validator_package(tmp_path, monkeypatch):
    monkeypatch.setattr(gltf_reference, "VALIDATOR_MODULES", tmp_path / "node_modules")


def test_reason_names_what_is_missing(no_validator_package, tmp_path, monkeypatch):
    if shutil.which("node") is not None:
        assert "npm install --prefix .ci/node" in gltf_reference.validator_missing()
    monkeypatch.setenv("PATH", str(tmp_path))
    assert gltf_reference.validator_missing() == "Node.js is not on PATH"


def test_missing_validator_is_recorded_as_a_skip(no_validator_package, monkeypatch):
    monkeypatch.delenv("VOLSKIN_REQUIRE_VALIDATOR", raising=False)
    assert gltf_reference.validator_errors(SAMPLES / "elbow.usda") == []
    reasons = list(gltf_reference.skipped_validations)
    gltf_reference.skipped_validations.clear()  # this test itself did not skip
    assert len(reasons) == 1 and reasons[0].startswith("Khronos glTF validator not run: ")


def test_required_validator_fails_instead(no_validator_package, monkeypatch):
    monkeypatch.setenv("VOLSKIN_REQUIRE_VALIDATOR", "1")
    with pytest.raises(pytest.fail.Exception, match="VOLSKIN_REQUIRE_VALIDATOR=1 requires it"):
        gltf_reference.validator_errors(SAMPLES / "elbow.usda")
    assert gltf_reference.skipped_validations == []

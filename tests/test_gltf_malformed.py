"""Malformed glTF JSON of every shape gives one clean error line, never an internal error."""

from __future__ import annotations

import json

import pytest
from conftest import KHRONOS, run_cli


def _skin_ibm(doc):
    return doc["accessors"][doc["skins"][0]["inverseBindMatrices"]]


def _joints(doc):
    return doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["JOINTS_0"]]


EDITS = {
    "asset is a string": (lambda d: d.update(asset="2.0"), "malformed glTF"),
    "a node is a number": (lambda d: d["nodes"].append(7), "nodes[5] is not an object"),
    "a scene is a string": (lambda d: d["scenes"].append("x"), "scenes[1] is not an object"),
    "channels is an object": (lambda d: d["animations"][0].update(channels={"a": 1}),
                              "malformed glTF"),
    "translation of strings": (lambda d: d["nodes"][2].update(translation=["a", "b", "c"]),
                               "malformed glTF"),
    "zero inverse bind matrices": (lambda d: _skin_ibm(d).pop("bufferView"),
                                   "inverse bind matrix of joint 0 is singular"),
    "normalized joint indices": (lambda d: _joints(d).update(normalized=True),
                                 "JOINTS_0 is not unnormalized"),
    "a billion zero-filled values": (
        lambda d: d["accessors"].append({"componentType": 5126, "count": 10**9, "type": "VEC3"})
        or d["meshes"][0]["primitives"][0]["attributes"].update(
            POSITION=len(d["accessors"]) - 1), "without a bufferView is beyond"),
}


@pytest.mark.parametrize("name", sorted(EDITS))
def test_malformed_gltf(name, tmp_path):
    edit, needle = EDITS[name]
    doc = json.loads((KHRONOS / "RiggedSimple.gltf").read_text())
    edit(doc)
    source = tmp_path / "bad.gltf"
    source.write_text(json.dumps(doc))
    out = tmp_path / "out.glb"
    result = run_cli("bake", source, out)
    assert result.returncode == 65, result.stderr
    (line,) = [x for x in result.stderr.splitlines() if x.startswith("volskin: error:")]
    assert str(source) in line and needle in line, line
    assert "Traceback" not in result.stderr and not out.exists()

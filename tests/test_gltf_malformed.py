"""Malformed glTF JSON and non-finite data give one clean error line naming the field, exit 65,
before any work; never an internal error, never a non-finite output."""

from __future__ import annotations

import base64
import json
import math
import struct

import pytest
from conftest import KHRONOS, run_cli

ATTRIBUTES = ("meshes", 0, "primitives", 0, "attributes")


def _skin_ibm(doc):
    return doc["accessors"][doc["skins"][0]["inverseBindMatrices"]]


def _joints(doc):
    return doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["JOINTS_0"]]


def set_float(doc: dict, accessor: int, element: int, component: int, value: float) -> None:
    """Overwrite one float32 component of ``accessor`` in a data-URI buffer."""
    acc = doc["accessors"][accessor]
    view = doc["bufferViews"][acc["bufferView"]]
    buffer = doc["buffers"][view["buffer"]]
    head, payload = buffer["uri"].split(",", 1)
    raw = bytearray(base64.b64decode(payload))
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc["type"]]
    stride = view.get("byteStride", 4 * width)
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0) + element * stride
    struct.pack_into("<f", raw, start + 4 * component, value)
    buffer["uri"] = f"{head},{base64.b64encode(bytes(raw)).decode()}"


def nested(depth: int) -> list:
    value: list = []
    for _ in range(depth):
        value = [value]
    return value


def _pure_cycle(doc):
    doc["nodes"][4]["children"] = []  # 2 -> 3 -> 2, no root above them
    doc["nodes"][3]["children"] = [2]


EDITS = {
    # shapes (issue 13 item 8): the writer walks these, so the reader refuses them up front
    "asset is a string": (lambda d: d.update(asset="2.0"), "asset.version 'missing'"),
    "a node is a number": (lambda d: d["nodes"].append(7),
                           "nodes[5]: expected an object, got the number 7"),
    "a scene is a string": (lambda d: d["scenes"].append("x"),
                            "scenes[1]: expected an object, got a string"),
    "channels is an object": (lambda d: d["animations"][0].update(channels={"a": 1}),
                              "animations[0].channels: expected an array of objects"),
    "channels is null": (lambda d: d["animations"][0].update(channels=None),
                         "animations[0].channels: expected an array of objects, got null"),
    "a channel target is null": (lambda d: d["animations"][0]["channels"][0].update(target=None),
                                 "animations[0].channels[0].target: expected an object, got null"),
    "a channel sampler is out of range": (
        lambda d: d["animations"][0]["channels"][1].update(sampler=99),
        "animations[0].channels[1].sampler: 99 is not an index into the 6 samplers"),
    "a scene node is out of range": (lambda d: d["scenes"][0]["nodes"].append(9),
                                     "scenes[0].nodes[1]: 9 is not an index into the 5 nodes"),
    "the default scene is out of range": (lambda d: d.update(scene=3),
                                          "scene: 3 is not an index into the 1 scenes"),
    "a float index": (lambda d: d["nodes"][1].update(mesh=0.0),
                      "nodes[1].mesh: the number 0.0 is not an index"),
    "a boolean index": (lambda d: d["nodes"][1].update(skin=True),
                        "nodes[1].skin: a boolean is not an index"),
    "a string attribute index": (
        lambda d: d["meshes"][0]["primitives"][0]["attributes"].update(POSITION="3"),
        "meshes[0].primitives[0].attributes.POSITION: a string is not an index"),
    "a string count": (lambda d: d["accessors"][3].update(count="96"),
                       "accessors[3].count: a string is not an integer"),
    "a string mode": (lambda d: d["meshes"][0]["primitives"][0].update(mode="4"),
                      "meshes[0].primitives[0].mode: a string is not an integer"),
    "a skin without joints": (lambda d: d["skins"][0].update(joints=[]),
                              "skins[0].joints: a skin needs at least one joint"),
    "extensionsRequired is a string": (lambda d: d.update(extensionsRequired="KHR_x"),
                                       "extensionsRequired: expected an array of str"),
    "translation of strings": (lambda d: d["nodes"][2].update(translation=["a", "b", "c"]),
                               "nodes[2].translation[0]: expected a number, got a string"),
    # numbers (item 3): non-finite anywhere in the JSON, or of the wrong count or type
    "a NaN translation": (lambda d: d["nodes"][2]["translation"].__setitem__(0, math.nan),
                          "nodes[2].translation[0]: nan is not a finite number"),
    "an infinite rotation": (lambda d: d["nodes"][3]["rotation"].__setitem__(1, -math.inf),
                             "nodes[3].rotation[1]: -inf is not a finite number"),
    "a null in a matrix": (lambda d: d["nodes"][0]["matrix"].__setitem__(5, None),
                           "nodes[0].matrix[5]: expected a number, got null"),
    "a short matrix": (lambda d: d["nodes"][0]["matrix"].pop(),
                       "nodes[0].matrix: expected 16 numbers, got an array of 15"),
    "a huge integer": (lambda d: d["nodes"][2]["translation"].__setitem__(0, 10**400),
                       "nodes[2].translation[0]: 1000"),
    "NaN morph weights": (lambda d: d["nodes"][1].update(weights=[math.nan]),
                          "nodes[1].weights[0]: nan is not a finite number"),
    "NaN in extras": (lambda d: d.update(extras={"a": [1, math.inf]}),
                      "extras.a[1]: inf is not a finite number"),
    # binary data (item 3)
    "a NaN animation value": (lambda d: set_float(d, 6, 1, 0, math.nan),
                              "animations[0].samplers[0].output (accessor 6): key values are "
                              "not finite"),
    "a NaN rotation key": (lambda d: set_float(d, 7, 1, 2, math.nan),  # not "zero quaternion"
                           "animations[0].samplers[1].output (accessor 7): key values are not "
                           "finite"),
    "an infinite key time": (lambda d: set_float(d, 5, 2, 0, math.inf),
                             "samplers[0].input (accessor 5): key times are not finite"),
    "a NaN normal": (lambda d: set_float(d, 2, 7, 1, math.nan),
                     "meshes[0].primitives[0]: NORMAL (accessor 2) has non-finite values"),
    "a NaN position": (lambda d: set_float(d, 3, 0, 0, math.nan),
                       "meshes[0].primitives[0]: POSITION (accessor 3) has non-finite values"),
    "a NaN weight": (lambda d: set_float(d, 4, 3, 0, math.nan),
                     "WEIGHTS_0 (accessor 4) has non-finite values"),
    "a NaN inverse bind matrix": (lambda d: set_float(d, 13, 1, 5, math.nan),
                                  "skins[0].inverseBindMatrices (accessor 13): values are not "
                                  "finite"),
    "inverse bind matrices times 3e38": (lambda d: set_float(d, 13, 0, 0, 3e38),
                                         "would overflow float32"),
    "zero inverse bind matrices": (lambda d: _skin_ibm(d).pop("bufferView"),
                                   "skins[0].inverseBindMatrices (accessor 13): the matrix of "
                                   "joint 0 is singular"),
    "normalized joint indices": (lambda d: _joints(d).update(normalized=True),
                                 "JOINTS_0 is not unnormalized"),
    # hierarchy (items 11 and 15): say what is wrong
    "a pure cycle": (_pure_cycle, "node hierarchy has a cycle through node"),
    "a node is its own child": (lambda d: d["nodes"][2]["children"].append(2),
                                "nodes[2].children: node 2 is its own child (a cycle)"),
    "a child listed twice": (lambda d: d["nodes"][2]["children"].append(3),
                             "nodes[2].children: lists node 3 twice"),
    "two parents": (lambda d: d["nodes"][0]["children"].append(3),
                    "node 3 has two parents (nodes 0 and 2)"),
    "nested deeper than the cap": (lambda d: d.update(extras=nested(200)),
                                   "JSON nested deeper than 128"),
    # resource bombs (item 12): the cap counts decoded bytes
    "a billion zero-filled values": (
        lambda d: d["accessors"].append({"componentType": 5126, "count": 10**9, "type": "VEC3"})
        or d["meshes"][0]["primitives"][0]["attributes"].update(
            POSITION=len(d["accessors"]) - 1), "decoded bytes"),
    "12 GB of zero-filled MAT4s in 3 KB": (
        lambda d: d["accessors"].append({"componentType": 5126, "count": 99_999_999,
                                         "type": "MAT4"})
        or d["skins"][0].update(inverseBindMatrices=len(d["accessors"]) - 1), "decoded bytes"),
}


def bake_edited(tmp_path, text: str):
    source = tmp_path / "bad.gltf"
    source.write_text(text)
    out = tmp_path / "out.glb"
    result = run_cli("bake", source, out, "--progress", "none")
    return source, out, result


def assert_one_line_error(result, source, out, needle: str, code: int = 65) -> None:
    assert result.returncode == code, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"volskin: error: {source}: "), lines[0]
    assert needle in lines[0], lines[0]
    assert sorted(p.name for p in out.parent.iterdir()) == [source.name]


@pytest.mark.parametrize("name", sorted(EDITS))
def test_malformed_gltf(name, tmp_path):
    edit, needle = EDITS[name]
    doc = json.loads((KHRONOS / "RiggedSimple.gltf").read_text())
    edit(doc)
    source, out, result = bake_edited(tmp_path, json.dumps(doc))
    assert_one_line_error(result, source, out, needle)


@pytest.mark.parametrize("literal, needle", [
    ("1e400", "translation[0]: inf is not a finite number"),
    ("[" * 100_000 + "]" * 100_000, "the JSON is nested too deeply"),
])
def test_json_text_the_encoder_cannot_write(literal, needle, tmp_path):
    doc = json.loads((KHRONOS / "RiggedSimple.gltf").read_text())
    doc["nodes"][2]["translation"][0] = "@VALUE@"
    source, out, result = bake_edited(tmp_path, json.dumps(doc).replace('"@VALUE@"', literal))
    assert_one_line_error(result, source, out, needle)


def test_a_non_finite_value_the_output_would_carry_is_refused(tmp_path):
    """CesiumMan's TEXCOORD_0 (accessor 4) is copied into a glTF output as it is: a NaN there
    is refused too, naming the accessor."""
    doc = json.loads((KHRONOS / "CesiumMan.gltf").read_text())
    set_float(doc, 4, 10, 1, math.nan)
    source, out, result = bake_edited(tmp_path, json.dumps(doc))
    assert_one_line_error(result, source, out, "accessors[4]: non-finite values")

"""Hypothesis-driven structural fuzzing of the readers and writers (issue 13 §3).

Valid seeds (a Khronos glTF, the same as GLB, a generated usda character) are mutated
structurally and baked through the public ``bake()`` API, plus a few real CLI runs. Each
outcome must be a success with finite output or a documented error (``fuzzing.run_case``).
The normal run has a small fixed budget (derandomized, so CI sees the same cases every time);
``VOLSKIN_FUZZ_EXAMPLES=N`` tries N random cases per target instead. With
``VOLSKIN_FUZZ_LOG=FILE`` every fault is appended to FILE (JSON lines) and the run goes on
instead of stopping at the first one: the mode to survey a long run.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import tempfile
from pathlib import Path

import fuzzing
import pytest
from conftest import KHRONOS, run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from make_samples import Character, write_character

LONG_RUN = int(os.environ.get("VOLSKIN_FUZZ_EXAMPLES", "0"))
FUZZ = settings(max_examples=LONG_RUN or 80, deadline=None, derandomize=not LONG_RUN,
                database=None, suppress_health_check=list(HealthCheck))
SEED_GLTF = fuzzing.gltf_seed(KHRONOS / "SimpleSkin.gltf")
SEED_GLB = fuzzing.glb_from_gltf(fuzzing.gltf_seed(KHRONOS / "RiggedSimple.gltf"))
found: dict[str, str] = {}  # fault signature -> first example, for the summary


@pytest.fixture(scope="module")
def seed_usda(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("seed") / "seed.usda"
    write_character(path, Character(rings=4, sides=6, frames=3, bones=2))
    return path.read_text()


def judge(outcome: fuzzing.Outcome, example: str) -> None:
    """Fail on a new fault; a known one (fuzzing.KNOWN_FAULTS) is recorded and tolerated."""
    if outcome.ok:
        return
    found.setdefault(outcome.fault, f"{outcome.detail} | input: {example[:300]}")
    log = os.environ.get("VOLSKIN_FUZZ_LOG")
    if log:
        with open(log, "a") as handle:
            handle.write(json.dumps({"fault": outcome.fault, "detail": outcome.detail,
                                     "input": example[:2000]}) + "\n")
        return
    assert outcome.fault in fuzzing.KNOWN_FAULTS, f"{outcome.fault}: {outcome.detail}"


def bake_text(name: str, data: str | bytes, target_suffix: str, method: str) -> fuzzing.Outcome:
    with tempfile.TemporaryDirectory() as folder:
        source = Path(folder) / name
        if isinstance(data, bytes):
            source.write_bytes(data)
        else:
            source.write_text(data)
        target = Path(folder) / f"out{target_suffix}"
        outcome = fuzzing.run_case(source, target, method)
        leftovers = [p.name for p in Path(folder).iterdir() if ".tmp-" in p.name]
        if outcome.ok and leftovers:
            return fuzzing.Outcome(False, "temporary-left", str(leftovers))
        return outcome


@st.composite
def mutated_json(draw, seed: dict):
    doc = json.loads(json.dumps(seed))
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(fuzzing.json_paths(doc)))
        kind = draw(st.sampled_from(["replace", "replace", "replace", "delete", "deepen",
                                     "duplicate", "grow", "number"]))
        value = draw(st.sampled_from([2, 64, 400, 100_000]) if kind == "deepen"
                     else st.sampled_from(fuzzing.WRONG_VALUES))
        with contextlib.suppress(IndexError, KeyError, TypeError):
            doc = fuzzing.mutate_json(doc, path, kind, value)
    return fuzzing.dump_json(doc)


TARGETS = st.sampled_from([(".usda", "none"), (".glb", "none"), (".usdc", "local")])


@FUZZ
@given(text=mutated_json(SEED_GLTF), target=TARGETS)
def test_mutated_gltf_json(text, target):
    judge(bake_text("in.gltf", text, *target), text)


@st.composite
def mutated_glb(draw):
    edits = draw(st.lists(st.tuples(
        st.sampled_from(["flip", "flip", "set32", "cut", "grow"]),
        st.one_of(st.integers(0, 24), st.integers(0, len(SEED_GLB))),
        st.one_of(st.integers(0, 7), st.sampled_from([0, 1, 3, 2**31, 2**32 - 1, 0x4E4F534A,
                                                      0x004E4942, len(SEED_GLB) * 8]))),
        min_size=1, max_size=4))
    return fuzzing.mutate_glb(SEED_GLB, edits), edits


@FUZZ
@given(case=mutated_glb(), target=TARGETS)
def test_mutated_glb_bytes(case, target):
    data, edits = case
    judge(bake_text("in.glb", data, *target), f"edits {edits}")


@FUZZ
@given(edits=st.lists(st.one_of(
    st.tuples(st.just("number"), st.integers(0, 10_000), st.sampled_from(fuzzing.NUMBER_SWAPS)),
    st.tuples(st.sampled_from(["token", "delete", "repeat"]), st.integers(0, 10_000),
              st.sampled_from(["def", "over", "class", "token", "float3[]", "int[]", "rel",
                               "uniform", "[", "]", "(", ")", "=", "None", "\"\"", "@x.usda@",
                               "SkelRoot", "Mesh", "Skeleton", "SkelAnimation"]))),
    min_size=1, max_size=4), target=TARGETS)
def test_mutated_usda_text(seed_usda, edits, target):
    text = fuzzing.mutate_usda(seed_usda, edits)
    judge(bake_text("in.usda", text, *target), f"edits {edits}")


def test_the_seeds_bake_cleanly(seed_usda):
    """The oracle accepts the unmutated seeds as successes (so mutations are what fails)."""
    for name, data in (("in.gltf", json.dumps(SEED_GLTF)), ("in.glb", SEED_GLB),
                       ("in.usda", seed_usda)):
        outcome = bake_text(name, data, ".usda", "local")
        assert outcome.ok and not outcome.detail, (name, outcome)


def test_the_oracle_catches_non_finite_output(tmp_path):
    doc = json.loads(json.dumps(SEED_GLTF))
    buffer = doc["buffers"][0]
    blob = bytearray(base64.b64decode(buffer["uri"].split(",", 1)[1]))
    target = tmp_path / "out.gltf"
    doc["buffers"][0] = {"uri": "b.bin", "byteLength": len(blob)}
    doc["accessors"][0]["componentType"] = 5126
    blob[0:4] = bytes.fromhex("0000c07f")  # a float32 NaN
    (tmp_path / "b.bin").write_bytes(bytes(blob))
    target.write_text(json.dumps(doc))
    assert fuzzing.non_finite_output(target) == "accessors[0]"


CLI_CASES = {
    "truncated.glb": SEED_GLB[:len(SEED_GLB) // 2],
    "bad-chunk-length.glb": fuzzing.mutate_glb(SEED_GLB, [("set32", 12, 2**31)]),
    "nan-translation.gltf": fuzzing.dump_json(fuzzing.mutate_json(
        json.loads(json.dumps(SEED_GLTF)), ("nodes", 1, "translation"), "replace",
        [float("nan"), 0, 0])),
    "deep.gltf": fuzzing.dump_json(fuzzing.mutate_json(
        json.loads(json.dumps(SEED_GLTF)), ("nodes",), "deepen", 100_000)),
    "not-json.gltf": "{\"asset\": {\"version\": \"2.0\"}, ",
}


@pytest.mark.parametrize("name", sorted(CLI_CASES))
def test_mutated_inputs_through_the_real_cli(name, tmp_path):
    source = tmp_path / name
    data = CLI_CASES[name]
    source.write_bytes(data) if isinstance(data, bytes) else source.write_text(data)
    out = tmp_path / "out.usda"
    result = run_cli("bake", source, out, "-q")
    assert result.returncode in fuzzing.DOCUMENTED_EXIT_CODES, result.stderr
    assert "Traceback" not in result.stderr
    if result.returncode:
        (line,) = result.stderr.splitlines()
        assert line.startswith(f"volskin: error: {source}"), line
        assert not out.exists()
    assert sorted(os.listdir(tmp_path)) == sorted([name] + (["out.usda"] if out.exists() else []))

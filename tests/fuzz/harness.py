"""The shared body of the atheris harnesses: one libFuzzer input -> one in-process bake, judged by
``tests/fuzzing.py``. A fault not in ``fuzzing.KNOWN_FAULTS`` raises (libFuzzer saves the input
as ``crash-*``); with ``VOLSKIN_FUZZ_LOG=FILE`` every fault is appended to FILE instead and the
run goes on, to survey a long run."""

from __future__ import annotations

import json
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(TESTS), str(TESTS.parent / "samples")]

import atheris  # noqa: E402

with atheris.instrument_imports(include=["volskin_cli"]):
    import fuzzing  # noqa: E402


class UnacceptedOutcomeError(Exception):
    """An outcome the oracle does not accept."""


def one_input(suffix_of: Callable[[bytes], str]) -> Callable[[bytes], None]:
    def test_one_input(data: bytes) -> None:
        suffix = suffix_of(data)
        with tempfile.TemporaryDirectory() as folder:
            source = Path(folder) / f"in{suffix}"
            source.write_bytes(data)
            outcome = fuzzing.run_case(source, Path(folder) / "out.usda")
        if outcome.ok or outcome.fault in fuzzing.KNOWN_FAULTS:
            return
        log = os.environ.get("VOLSKIN_FUZZ_LOG")
        if log:
            with open(log, "a") as handle:
                handle.write(json.dumps({"fault": outcome.fault, "detail": outcome.detail,
                                         "suffix": suffix, "input": data[:2000].hex()}) + "\n")
            return
        raise UnacceptedOutcomeError(f"{outcome.fault}: {outcome.detail}")

    return test_one_input


def json_mutator(data: bytes, max_size: int, seed: int) -> bytes:
    """Structure-aware: a glTF that parses gets one of the suite's JSON mutations (wrong types,
    NaN, huge or negative numbers, deleted keys, nesting); anything else libFuzzer's bytes."""
    import random

    rng = random.Random(seed)
    try:
        doc = json.loads(data)
    except (ValueError, RecursionError):
        doc = None
    if doc is None or data[:4] == b"glTF" or rng.random() < 0.2:
        return atheris.Mutate(data, max_size)
    paths = fuzzing.json_paths(doc)
    kind = rng.choice(["replace", "replace", "replace", "delete", "deepen", "duplicate", "grow",
                       "number"])
    value = rng.choice([2, 64, 400, 5000]) if kind == "deepen" \
        else rng.choice(fuzzing.WRONG_VALUES)
    try:
        doc = fuzzing.mutate_json(doc, rng.choice(paths), kind, value)
    except (IndexError, KeyError, TypeError):
        return atheris.Mutate(data, max_size)
    return fuzzing.dump_json(doc).encode()[:max_size]


def main(seeds: dict[str, bytes], suffix_of: Callable[[bytes], str],
         mutator: Callable[[bytes, int, int], bytes] | None = None) -> None:
    """Write ``seeds`` into the corpus folders given on the command line when they are empty,
    then hand over to libFuzzer."""
    for arg in sys.argv[1:]:
        folder = Path(arg)
        if not arg.startswith("-") and (not folder.exists() or not any(folder.iterdir())):
            folder.mkdir(parents=True, exist_ok=True)
            for name, data in seeds.items():
                (folder / name).write_bytes(data)
    atheris.Setup(sys.argv, one_input(suffix_of), custom_mutator=mutator)
    atheris.Fuzz()

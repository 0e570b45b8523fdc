"""The shared body of the atheris harnesses: one libFuzzer input -> one in-process bake, judged by
``tests/fuzzing.py``. A fault not in ``fuzzing.KNOWN_FAULTS`` raises (libFuzzer saves the input
as ``crash-*``); with ``VOLSKIN_FUZZ_LOG=FILE`` every fault, known or not, is appended to FILE
instead and the run goes on, to survey a long run."""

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
        if outcome.ok:
            return
        log = os.environ.get("VOLSKIN_FUZZ_LOG")
        if log:
            with open(log, "a") as handle:
                handle.write(json.dumps({"fault": outcome.fault, "detail": outcome.detail,
                                         "known": outcome.fault in fuzzing.KNOWN_FAULTS,
                                         "suffix": suffix, "input": data[:65536].hex()}) + "\n")
        elif outcome.fault not in fuzzing.KNOWN_FAULTS:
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


def usda_mutator(data: bytes, max_size: int, seed: int) -> bytes:
    """Structure-aware: text gets one of the suite's token mutations (numbers to NaN, huge or
    negative values, tokens swapped, deleted or doubled); 20 % libFuzzer's own bytes."""
    import random

    rng = random.Random(seed)
    try:
        text = data.decode()
    except UnicodeDecodeError:
        text = None
    if text is None or rng.random() < 0.2:
        return atheris.Mutate(data, max_size)
    tokens = [t.group() for t in fuzzing.usda_tokens(text)] or ["def"]
    kind = rng.choice(["number", "number", "token", "delete", "repeat"])
    replacement = rng.choice(fuzzing.NUMBER_SWAPS) if kind == "number" else rng.choice(tokens)
    return fuzzing.mutate_usda(text, [(kind, rng.randrange(1 << 16), replacement)]
                               ).encode()[:max_size]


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
    if not any(arg.startswith("-max_len=") for arg in sys.argv):
        sys.argv.append(f"-max_len={max(len(d) for d in seeds.values()) * 2}")  # whole seeds
    atheris.Setup(sys.argv, one_input(suffix_of), custom_mutator=mutator)
    atheris.Fuzz()

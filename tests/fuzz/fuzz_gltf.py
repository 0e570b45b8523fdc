"""atheris harness for the glTF reader and the USD writer: raw bytes as ``.gltf`` JSON, or as
``.glb`` when they start with the GLB magic; JSON that parses is mutated structurally.
``python tests/fuzz/fuzz_gltf.py CORPUS -max_total_time=900`` (README: Tests)."""

from __future__ import annotations

import json

from harness import fuzzing, json_mutator, main

if __name__ == "__main__":
    from conftest import KHRONOS  # importable once harness has put tests/ on sys.path

    seeds = {name: (KHRONOS / name).read_bytes() for name in ("SimpleSkin.gltf",
                                                               "RiggedSimple.gltf")}
    seeds["RiggedSimple.glb"] = fuzzing.glb_from_gltf(json.loads(seeds["RiggedSimple.gltf"]))
    main(seeds, lambda data: ".glb" if data[:4] == b"glTF" else ".gltf", json_mutator)

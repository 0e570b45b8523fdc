"""The bundled third-party assets stay byte-for-byte copies, each one documented and licensed."""

from __future__ import annotations

import hashlib
import re

from conftest import DATA

ASSET_DIRS = ("gltf", "usd")


def bundled_assets() -> set[str]:
    return {p.relative_to(DATA).as_posix() for d in ASSET_DIRS for p in (DATA / d).rglob("*")
            if p.is_file()}


def test_every_asset_matches_its_recorded_checksum():
    recorded = {}
    for line in (DATA / "SHA256SUMS").read_text().splitlines():
        digest, name = line.split(maxsplit=1)
        recorded[name] = digest
    assert set(recorded) == bundled_assets()
    for name, digest in recorded.items():
        assert hashlib.sha256((DATA / name).read_bytes()).hexdigest() == digest, name


def test_sources_names_every_asset_and_every_license_file_exists():
    sources = (DATA / "SOURCES.md").read_text()
    for name in bundled_assets():
        within_group = name.split("/", 2)[2]  # gltf/khronos/X.gltf -> X.gltf
        assert f"`{within_group}`" in sources, f"{name} is not in SOURCES.md"
    licenses = set(re.findall(r"`(LICENSES/[\w.-]+\.txt)`", sources))
    assert {p.relative_to(DATA).as_posix() for p in (DATA / "LICENSES").iterdir()} == licenses

"""Rig files: the saved precompute of every correctable mesh, so farm tasks compute it once.

A rig is a zip: ``manifest.json`` (format version, prim paths, fingerprints) plus one
``Precomputed.to_bytes()`` entry per mesh. Entries carry fixed timestamps, so preparing the same
input twice gives the same bytes.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

from ..errors import InputMissingError, RigError
from ..regions import MAX_STORED_BYTES, Precomputed

RIG_VERSION = 1
MAX_MANIFEST_BYTES = 16 * 2**20
_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_rig(path: Path, entries: dict[str, Precomputed]) -> None:
    manifest = {"volskin_rig": RIG_VERSION, "meshes": [
        {"prim_path": prim_path, "entry": f"mesh{i}.bin", "fingerprint": pre.fingerprint}
        for i, (prim_path, pre) in enumerate(sorted(entries.items()))]}
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr(zipfile.ZipInfo("manifest.json", _EPOCH),
                         json.dumps(manifest, indent=2, sort_keys=True))
        for item in manifest["meshes"]:
            info = zipfile.ZipInfo(item["entry"], _EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, entries[item["prim_path"]].to_bytes())


def read_rig(path: Path) -> dict[str, Precomputed]:
    """Prim path -> precompute; a file that is not a volskin rig, or whose stored data is out
    of shape or range (``regions.stored_problem``), is a one-line error. Entry sizes are
    checked before anything is decompressed, and reads stop at the limit whatever the
    headers claim."""
    if not path.is_file():
        raise InputMissingError(path, "no such rig file")
    try:
        with zipfile.ZipFile(path) as archive:
            manifest = json.loads(_read_entry(archive, "manifest.json", MAX_MANIFEST_BYTES))
            if not isinstance(manifest, dict) or manifest.get("volskin_rig") != RIG_VERSION:
                version = manifest.get("volskin_rig") if isinstance(manifest, dict) else None
                raise RigError(path, f"unsupported rig version {version!r}")
            entries = {}
            for item in manifest["meshes"]:
                prim_path = item["prim_path"]
                try:
                    entries[prim_path] = Precomputed.from_bytes(
                        _read_entry(archive, item["entry"], MAX_STORED_BYTES))
                except ValueError as error:
                    raise RigError(path, f"entry for {prim_path} is invalid ({error})") from None
            return entries
    except (zipfile.BadZipFile, zipfile.LargeZipFile, KeyError, ValueError, TypeError,
            EOFError, OSError) as error:
        raise RigError(path, f"not a volskin rig file ({error})") from None


def _read_entry(archive: zipfile.ZipFile, name: str, limit: int) -> bytes:
    """One entry's bytes, refused when it claims or turns out to hold more than ``limit``."""
    info = archive.getinfo(name)
    if info.file_size > limit:
        raise ValueError(f"entry {name} holds {info.file_size:,} bytes (at most {limit:,})")
    with archive.open(info) as entry:
        data = entry.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"entry {name} holds more than {limit:,} bytes")
    return data

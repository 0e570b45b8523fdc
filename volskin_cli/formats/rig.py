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
from ..regions import Precomputed

RIG_VERSION = 1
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
    """Prim path -> precompute; a file that is not a volskin rig is a one-line error."""
    if not path.is_file():
        raise InputMissingError(path, "no such rig file")
    try:
        with zipfile.ZipFile(path) as archive:
            manifest = json.loads(archive.read("manifest.json"))
            if manifest.get("volskin_rig") != RIG_VERSION:
                raise RigError(path, f"unsupported rig version {manifest.get('volskin_rig')!r}")
            return {item["prim_path"]: Precomputed.from_bytes(archive.read(item["entry"]))
                    for item in manifest["meshes"]}
    except (zipfile.BadZipFile, KeyError, ValueError, TypeError) as error:
        raise RigError(path, f"not a volskin rig file ({error})") from None

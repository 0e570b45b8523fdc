"""The glTF container: JSON or GLB, and the bytes of every buffer, with no network access.

pygltflib's own buffer handling misses valid inputs (``application/gltf-buffer`` data URIs,
percent-encoded file names, gltf.md §7), so the container is parsed here: the JSON as a plain
dict, buffers resolved from data URIs of any media type, relative paths (unquoted, against the
file's folder) or the GLB BIN chunk. Every failure is a one-line ``VolskinError``.
"""

from __future__ import annotations

import base64
import binascii
import json
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

from ..errors import InputError, InputMissingError, UnsupportedError

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

# Required extensions volskin can honour: quantized attributes are decoded (gltf.md §5); the
# others never change geometry or animation and are carried through to the output unchanged.
SUPPORTED_REQUIRED = ("KHR_mesh_quantization", "KHR_texture_transform", "KHR_texture_basisu",
                      "KHR_lights_punctual", "EXT_texture_webp", "EXT_texture_avif")
SUPPORTED_REQUIRED_PREFIXES = ("KHR_materials_",)

_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


@dataclass
class GltfFile:
    """A parsed glTF asset: ``doc`` is the JSON, ``buffer(i)`` the bytes of buffer ``i``."""

    path: Path
    doc: dict
    glb_bin: bytes | None = None
    _buffers: dict[int, bytes] = field(default_factory=dict)

    def error(self, problem: str) -> InputError:
        return InputError(self.path, problem)

    def items(self, key: str) -> list:
        """A top-level array of objects (``nodes``, ``scenes``, …), checked once for its shape."""
        value = self.doc.get(key, [])
        if not isinstance(value, list):
            raise self.error(f"'{key}' is not an array")
        bad = next((i for i, item in enumerate(value) if not isinstance(item, dict)), None)
        if bad is not None:
            raise self.error(f"{key}[{bad}] is not an object")
        return value

    def item(self, key: str, index, what: str | None = None) -> dict:
        """``doc[key][index]`` as a dict, or an error naming the bad reference."""
        items = self.items(key)
        if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < len(items):
            raise self.error(f"{what or key} index {index!r} out of range ({len(items)} {key})")
        value = items[index]
        if not isinstance(value, dict):
            raise self.error(f"{key}[{index}] is not an object")
        return value

    def external_files(self) -> tuple[Path, ...]:
        """The file itself and every relative file its buffers and images refer to."""
        uris = [item.get("uri") for key in ("buffers", "images") for item in self.items(key)
                if isinstance(item, dict)]
        return (self.path, *(self.path.parent / unquote(uri) for uri in uris
                             if isinstance(uri, str) and not uri.startswith("data:")
                             and not _SCHEME.match(uri)))

    def buffer(self, index: int) -> bytes:
        """The bytes of buffer ``index``, checked against its ``byteLength``."""
        if index not in self._buffers:
            self._buffers[index] = self._load_buffer(index)
        return self._buffers[index]

    def _load_buffer(self, index: int) -> bytes:
        buffer = self.item("buffers", index, "buffer")
        uri = buffer.get("uri")
        if uri is None:
            if index != 0 or self.glb_bin is None:
                raise self.error(f"buffer {index} has no uri and there is no GLB BIN chunk")
            data = self.glb_bin
        else:
            data = read_uri(self.path, uri, f"buffer {index}")
        length = buffer.get("byteLength")
        if not isinstance(length, int) or length < 0:
            raise self.error(f"buffer {index} has no valid byteLength")
        if len(data) < length:
            raise self.error(f"buffer {index} holds {len(data)} bytes, byteLength says {length}")
        return data[:length]


def read_uri(path: Path, uri: str, what: str) -> bytes:
    """Bytes behind a glTF URI: a base64 data URI or a relative path; other schemes refused."""
    if not isinstance(uri, str):
        raise InputError(path, f"{what}: uri is not a string")
    if uri.startswith("data:"):
        header, comma, payload = uri.partition(",")
        if not comma or not header.endswith(";base64"):
            raise InputError(path, f"{what}: data URI is not base64")
        try:
            return base64.b64decode(payload, validate=True)
        except (binascii.Error, ValueError):
            raise InputError(path, f"{what}: data URI holds invalid base64") from None
    if _SCHEME.match(uri) or uri.startswith("//"):
        raise InputError(path, f"{what}: remote URI {uri.split('?')[0][:60]!r} refused "
                               "(volskin reads only embedded data and relative files)")
    target = path.parent / unquote(uri)
    try:
        return target.read_bytes()
    except FileNotFoundError:
        raise InputMissingError(path, f"{what}: file {unquote(uri)!r} not found") from None
    except OSError as error:
        raise InputMissingError(path, f"{what}: cannot read {unquote(uri)!r} "
                                      f"({error.strerror})") from None


def load_gltf(path: Path) -> GltfFile:
    """Parse ``path`` (.gltf JSON or .glb binary) and check its version and extensions."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputMissingError(path, "no such file") from None
    except OSError as error:
        raise InputMissingError(path, f"cannot read ({error.strerror})") from None
    glb_bin = None
    if data[:4] == GLB_MAGIC:
        text, glb_bin = _split_glb(path, data)
    else:
        text = data
    try:
        doc = json.loads(text.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(path, f"not a glTF file: invalid JSON ({error})") from None
    if not isinstance(doc, dict):
        raise InputError(path, "not a glTF file: the JSON is not an object")
    version = str((doc.get("asset") or {}).get("version", ""))
    if not version.startswith("2."):
        raise InputError(path, f"not glTF 2.0 (asset.version {version or 'missing'!r})")
    _check_required_extensions(path, doc)
    return GltfFile(path=path, doc=doc, glb_bin=glb_bin)


def _split_glb(path: Path, data: bytes) -> tuple[bytes, bytes | None]:
    """The JSON and BIN chunks of a GLB; truncation and bad chunk layout are errors."""
    if len(data) < 20:
        raise InputError(path, "truncated GLB: no room for the header and a chunk")
    _, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise InputError(path, f"GLB version {version} (volskin reads version 2)")
    if length > len(data):
        raise InputError(path, f"truncated GLB: header says {length} bytes, file has {len(data)}")
    chunks: list[tuple[int, bytes]] = []
    offset = 12
    while offset < length:
        if offset + 8 > length:
            raise InputError(path, "truncated GLB: incomplete chunk header")
        size, kind = struct.unpack_from("<II", data, offset)
        if offset + 8 + size > length:
            raise InputError(path, f"truncated GLB: chunk at byte {offset} needs {size} bytes")
        chunks.append((kind, data[offset + 8: offset + 8 + size]))
        offset += 8 + size
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise InputError(path, "GLB does not start with a JSON chunk")
    binary = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN else None
    return chunks[0][1], binary


def _check_required_extensions(path: Path, doc: dict) -> None:
    for name in doc.get("extensionsRequired") or []:
        if name in SUPPORTED_REQUIRED or str(name).startswith(SUPPORTED_REQUIRED_PREFIXES):
            continue
        raise UnsupportedError(path, f"required extension {name} is not supported "
                                     "(volskin cannot decode it)")

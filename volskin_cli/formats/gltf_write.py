"""Write a baked scene as a glTF 2.0 point cache: one morph target per frame (gltf.md §6).

Each baked mesh becomes an unskinned mesh on a node with identity transform at the scene root:
POSITION is the mesh's rest shape, target ``k`` holds frame ``k`` minus POSITION (NORMAL too
when the mesh has vertex normals; the base never depends on which frames are baked, so farm
chunks decode to the same bytes as one whole bake), and the animation ``volskin`` drives the
weights with STEP, one-hot per key, its output stored sparse so the file grows linearly with
frames. A glTF input keeps
its scene, nodes, materials, textures and other meshes; its skinned nodes lose their mesh and
skin (the cache replaces them). A USD input gets a fresh asset, triangulated, under a root node
that converts the stage's units and up axis to glTF's metres and +Y.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import stat
import struct
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import quote, unquote

import numpy as np

try:
    import fcntl
except ImportError:  # not POSIX: no folder lock (see _folder_lock)
    fcntl = None

from .._atomic import atomic_outputs
from ..errors import InputError
from ..model import MESH, BakedScene, MeshCache, StageInfo
from .gltf_builder import BufferBuilder, triangulate
from .gltf_file import GltfFile

ANIMATION_NAME = "volskin"
GAMMA_ATTRIBUTE = "_VOLSKIN_GAMMA"
DROPPED_ATTRIBUTES = re.compile(r"^(POSITION|NORMAL|TANGENT|JOINTS_\d+|WEIGHTS_\d+)$")
IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
               ".webp": "image/webp", ".ktx2": "image/ktx2"}
DIGEST_CHARS = 16  # of the .bin's SHA-256 in its name: ``<stem>.<digest>.bin``
MAX_PREVIOUS_JSON = 1 << 30  # a bigger file at the target is not a .gltf volskin wrote
NAME_MAX = 255  # bytes in a file name (POSIX file systems)


def publish_gltf(baked: BakedScene, target: Path) -> None:
    """Write ``baked`` to ``target`` and publish it: a ``.glb`` by one atomic rename; a
    ``.gltf`` with its buffer in a content-named ``<stem>.<sha256 prefix>.bin``.

    The pair is always consistent, old or new, also under concurrent bakes: both files are
    published by one ``atomic_outputs`` step (exclusive temporaries, signals deferred until
    both renames are done), the new ``.bin`` first (a name no old ``.gltf`` uses, unless it
    holds the same bytes), the ``.gltf`` last; then the ``.bin`` the replaced ``.gltf`` used is
    removed if it was ours. A folder lock orders these steps between volskin processes; on
    failure the new ``.bin`` goes again and the old pair stays untouched.
    """
    target = Path(target)
    doc, blob = _document(baked)
    if target.suffix.lower() == ".glb":
        with atomic_outputs([target]) as (temporary,):
            _save_glb(baked, doc, blob, temporary)
        return
    digest = hashlib.sha256(blob).hexdigest()[:DIGEST_CHARS]
    buffer = target.with_name(f"{_buffer_stem(target)}.{digest}.bin")
    doc["buffers"] = [{"byteLength": len(blob), "uri": quote(buffer.name)}]
    text = _json(baked, doc, indent=1)
    inputs = {os.path.realpath(p) for p in baked.scene.files}
    with _folder_lock(target.parent):
        stale = _previous_buffer(target)
        created = not buffer.exists()
        published = False
        try:
            with atomic_outputs([buffer, target]) as (buffer_temporary, temporary):
                buffer_temporary.write_bytes(blob)
                temporary.write_text(text)
            published = True
        finally:
            # A signal deferred during the renames is raised right after them: the pair is
            # then published, so it is the stale .bin that goes, never the new one.
            if not published:
                published = _previous_buffer(target) == buffer
            if published:
                if stale is not None and stale != buffer \
                        and os.path.realpath(stale) not in inputs:
                    stale.unlink(missing_ok=True)
            elif created:
                buffer.unlink(missing_ok=True)


def _buffer_stem(target: Path) -> str:
    """``target``'s stem, shortened so that ``<stem>.<digest>.bin`` fits NAME_MAX bytes."""
    stem = target.stem
    while stem and len(os.fsencode(f"{stem}.{'0' * DIGEST_CHARS}.bin")) > NAME_MAX:
        stem = stem[:-1]
    return stem


def _previous_buffer(target: Path) -> Path | None:
    """The content-named ``.bin`` the current ``target`` refers to, if it is one of ours."""
    ours = re.compile(rf"{re.escape(_buffer_stem(target))}\.[0-9a-f]{{{DIGEST_CHARS}}}\.bin")
    try:
        info = os.stat(target)
        if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_PREVIOUS_JSON:
            return None
        uri = json.loads(target.read_bytes())["buffers"][0]["uri"]
    except (OSError, ValueError, RecursionError, TypeError, KeyError, IndexError):
        return None
    name = unquote(uri) if isinstance(uri, str) else ""
    return target.with_name(name) if ours.fullmatch(name) else None


@contextlib.contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """An exclusive ``flock`` on ``folder`` itself (no lock file), held by one publisher at a
    time; where folders cannot be locked the steps' order alone keeps each pair whole."""
    try:
        if fcntl is None:
            raise OSError("no flock")
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        yield
        return
    try:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _document(baked: BakedScene) -> tuple[dict, bytes]:
    """The output JSON (without ``buffers``) and the bytes of its one buffer."""
    builder = BufferBuilder()
    if baked.scene.format == "gltf":
        doc, roots = _source_document(baked, builder)
    else:
        doc, roots = _fresh_document(baked.scene.stage)
        builder.bind(doc)
    fps = baked.scene.stage.time_codes_per_second or 24.0
    if not (math.isfinite(fps) and fps > 0):
        raise InputError(baked.scene.source, f"frame rate {fps!r} is not positive and finite")
    nodes = [_add_cache(doc, builder, cache, baked.settings, fps, baked.scene.source)
             for cache in baked.meshes]
    for scene_nodes in roots:
        scene_nodes.extend(nodes)
    if baked.meshes:
        _add_animation(doc, builder, baked.meshes[0].times, fps, nodes)
    return doc, builder.data()


# -- documents ------------------------------------------------------------------------------
def _source_document(baked: BakedScene, builder: BufferBuilder) -> tuple[dict, list[list]]:
    """The input's JSON with its buffers merged into ours and its skinned nodes detached.

    The JSON is the reader's own, already checked by ``gltf_schema`` (never the file read
    again), so every index used here is in range.
    """
    source = baked.scene.source_data
    if not isinstance(source, GltfFile):
        raise TypeError("a glTF scene without the reader's GltfFile")
    doc = json.loads(json.dumps(source.doc))
    builder.bind(doc)
    bases = [builder.append_raw(source.buffer(i)) for i in range(len(source.items("buffers")))]
    for view in doc.get("bufferViews", []):
        view["byteOffset"] = bases[view["buffer"]] + view.get("byteOffset", 0)
        view["buffer"] = 0
    for index, image in enumerate(doc.get("images", [])):
        uri = image.get("uri")
        if uri is not None:  # embedded in our buffer: the output stands alone, GLB or not
            image["bufferView"] = builder.add_view(source.image(index))
            image["mimeType"] = image.get("mimeType") or _image_type(uri)
            del image["uri"]
    detached = {cache.mesh.source_ref[0] for cache in baked.meshes}
    for index in detached:
        for key in ("mesh", "skin", "weights"):
            doc["nodes"][index].pop(key, None)
    animations = []
    for animation in doc.get("animations", []):
        animation["channels"] = [
            c for c in animation.get("channels", [])
            if not (c.get("target", {}).get("path") == "weights"
                    and c.get("target", {}).get("node") in detached)]
        if animation["channels"]:
            animations.append(animation)
    doc["animations"] = animations
    doc.setdefault("asset", {})["generator"] = "volskin"
    scenes = doc.setdefault("scenes", [])
    if not scenes:
        scenes.append({"nodes": []})
    containing = [s.setdefault("nodes", []) for s in scenes
                  if detached & _scene_nodes(doc, s.get("nodes", []))]
    default = doc.get("scene", 0)
    return doc, containing or [scenes[default].setdefault("nodes", [])]


def _image_type(uri: str) -> str:
    if uri.startswith("data:"):
        return uri[5:].split(";", 1)[0] or "image/png"
    return IMAGE_TYPES.get(Path(uri).suffix.lower(), "image/png")


def _scene_nodes(doc: dict, roots: list[int]) -> set[int]:
    """Every node reachable from ``roots``."""
    seen: set[int] = set()
    stack = list(roots)
    while stack:
        node = stack.pop()
        if node not in seen:
            seen.add(node)
            stack.extend(doc["nodes"][node].get("children", []))
    return seen


def _fresh_document(stage: StageInfo) -> tuple[dict, list[list]]:
    """A new asset whose root node maps the stage's units and up axis to metres, +Y up."""
    matrix = np.eye(4) * stage.meters_per_unit
    matrix[3, 3] = 1.0
    if stage.up_axis == "Z":  # (x, y, z) -> (x, z, -y), row-vector form
        matrix[:3, :3] = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]) * stage.meters_per_unit
    root = {"name": "volskin_stage", "children": []}
    if not np.allclose(matrix, np.eye(4)):
        root["matrix"] = [float(v) for v in matrix.ravel()]
    doc = {"asset": {"version": "2.0", "generator": "volskin"}, "scene": 0,
           "scenes": [{"nodes": [0]}], "nodes": [root]}
    return doc, [root["children"]]


# -- caches ---------------------------------------------------------------------------------
def _add_cache(doc: dict, builder: BufferBuilder, cache: MeshCache, settings: dict,
               fps: float, baked_source: Path) -> int:
    """Add one cache mesh and its node; return the node index."""
    mesh = cache.mesh
    points = np.asarray(cache.points, np.float32)
    primitive = _primitive(doc, builder, cache)
    attributes = primitive["attributes"]
    with np.errstate(over="ignore", invalid="ignore"):
        base = np.asarray(mesh.rest_points if mesh.bind_shape is None else mesh.bind_shape,
                          np.float32)
    _check_finite(baked_source, cache, None, base)
    attributes["POSITION"] = builder.add_accessor(base, target="vertex", bounds=True)
    normals = _vertex_normals(cache)
    base_normals = None
    if normals is not None:
        base_normals = _unit(np.asarray(mesh.normals, np.float64))
        attributes["NORMAL"] = builder.add_accessor(base_normals, target="vertex")
    if cache.point_gamma is not None:
        attributes[GAMMA_ATTRIBUTE] = builder.add_accessor(
            np.asarray(cache.point_gamma, np.float32), target="vertex")
    if cache.point_colors is not None:
        attributes["COLOR_0"] = builder.add_accessor(
            np.clip(np.asarray(cache.point_colors, np.float32), 0, 1), target="vertex")
    targets = []
    for frame in range(len(points)):
        with np.errstate(over="ignore", invalid="ignore"):
            delta = points[frame] - base
            normal_delta = None if normals is None else normals[frame] - base_normals
        _check_finite(baked_source, cache, frame, points[frame], delta, normal_delta)
        target = {"POSITION": builder.add_accessor(delta, target="vertex", bounds=True)}
        if normal_delta is not None:
            target["NORMAL"] = builder.add_accessor(normal_delta, target="vertex")
        targets.append(target)
    primitive["targets"] = targets
    frames = [float(t) if np.isfinite(t) else 0.0 for t in cache.times]
    record = {"frames": frames, "seconds": [(f - frames[0]) / fps for f in frames],
              "fps": fps, "source": mesh.prim_path, "settings": _jsonable(settings)}
    if cache.face_regions is not None and mesh.kind == MESH:
        regions = np.repeat(np.asarray(cache.face_regions, np.uint32),
                            np.maximum(mesh.face_vertex_counts - 2, 0))
        record["faceRegionsAccessor"] = builder.add_accessor(regions)
    if cache.face_zones is not None and mesh.kind == MESH:
        zones = np.repeat(np.asarray(cache.face_zones, np.uint32),
                          np.maximum(mesh.face_vertex_counts - 2, 0))
        record["faceZonesAccessor"] = builder.add_accessor(zones)
    name = mesh.prim_path.strip("/").replace("/", "_") + "_volskin"
    doc.setdefault("meshes", []).append({
        "name": name, "primitives": [primitive],
        "extras": {"targetNames": [f"frame {f:g}" for f in frames], "volskin": record}})
    doc.setdefault("nodes", []).append({"name": name, "mesh": len(doc["meshes"]) - 1})
    return len(doc["nodes"]) - 1


def _check_finite(source: Path, cache: MeshCache, frame: int | None,
                  *arrays: np.ndarray | None) -> None:
    """The last guard: a non-finite point, delta or normal is never published."""
    if all(a is None or np.isfinite(a).all() for a in arrays):
        return
    where = "the rest shape" if frame is None else f"frame {cache.times[frame]:g}"
    raise InputError(source, f"baked points or normals are not finite at {where} (nothing "
                             "was written)", prim=cache.mesh.prim_path)


def _primitive(doc: dict, builder: BufferBuilder, cache: MeshCache) -> dict:
    """The output primitive: the source's (minus skinning and morphs) or built from topology."""
    mesh = cache.mesh
    if mesh.source_ref and doc.get("meshes") and mesh.source_ref[1] < len(doc["meshes"]):
        _, mesh_index, k = mesh.source_ref
        source = doc["meshes"][mesh_index]["primitives"][k]
        kept = {name: accessor for name, accessor in source["attributes"].items()
                if not DROPPED_ATTRIBUTES.match(name)}
        return {**{key: source[key] for key in ("indices", "mode", "material") if key in source},
                "attributes": kept}
    if mesh.kind != MESH:
        return {"mode": 0, "attributes": {}}
    indices = triangulate(mesh.face_vertex_counts, mesh.face_vertex_indices)
    return {"mode": 4, "attributes": {},
            "indices": builder.add_accessor(indices.astype(np.uint32).ravel(), target="index")}


def _vertex_normals(cache: MeshCache) -> np.ndarray | None:
    """(T, V, 3) unit per-vertex normals, or None when the mesh has none per vertex."""
    mesh = cache.mesh
    if (cache.normals is None or mesh.normals_interpolation not in ("vertex", "varying")
            or cache.normals.shape[1] != mesh.num_points):
        return None
    return _unit(np.asarray(cache.normals, np.float64))


def _unit(normals: np.ndarray) -> np.ndarray:
    """float32 unit vectors along the last axis (zero vectors stay zero)."""
    lengths = np.linalg.norm(normals, axis=-1, keepdims=True)
    return (normals / np.where(lengths > 0, lengths, 1.0)).astype(np.float32)


def _add_animation(doc: dict, builder: BufferBuilder, times: np.ndarray, fps: float,
                   nodes: list[int]) -> None:
    """STEP weights, one-hot per key; the (T·T) output is sparse: T ones at k·(T + 1)."""
    frames = np.where(np.isfinite(times), times, 0.0)
    seconds = ((frames - frames[0]) / fps).astype(np.float32)
    count = len(seconds)
    keys = builder.add_accessor(seconds, bounds=True)
    weights = builder.add_sparse_ones(count * count, np.arange(count) * (count + 1))
    samplers = [{"input": keys, "output": weights, "interpolation": "STEP"} for _ in nodes]
    channels = [{"sampler": i, "target": {"node": node, "path": "weights"}}
                for i, node in enumerate(nodes)]
    doc.setdefault("animations", []).append(
        {"name": ANIMATION_NAME, "samplers": samplers, "channels": channels})


def _jsonable(value):
    """Settings as plain JSON (tuples to lists, anything else unusual to its text)."""
    return json.loads(json.dumps(value, default=str))


# -- files ----------------------------------------------------------------------------------
def _json(baked: BakedScene, doc: dict, **layout) -> str:
    """The output JSON; a non-finite number in it (never valid JSON) is refused."""
    try:
        return json.dumps(doc, allow_nan=False, **layout)
    except ValueError as error:
        raise InputError(baked.scene.source, f"the output JSON would hold a non-finite number "
                                             f"({error})") from None


def _save_glb(baked: BakedScene, doc: dict, blob: bytes, path: Path) -> None:
    doc["buffers"] = [{"byteLength": len(blob)}]
    text = _json(baked, doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    chunks = (struct.pack("<II", len(text), 0x4E4F534A) + text
              + struct.pack("<II", len(blob), 0x004E4942) + blob)
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)

"""Write a baked scene as a glTF 2.0 point cache: one morph target per frame (gltf.md §6).

Each baked mesh becomes an unskinned mesh on a node with identity transform at the scene root:
POSITION is the first frame, target ``k`` holds frame ``k`` minus POSITION (NORMAL too when the
mesh has vertex normals), and the animation ``volskin`` drives the weights with STEP, one-hot
per key, its output stored sparse so the file grows linearly with frames. A glTF input keeps
its scene, nodes, materials, textures and other meshes; its skinned nodes lose their mesh and
skin (the cache replaces them). A USD input gets a fresh asset, triangulated, under a root node
that converts the stage's units and up axis to glTF's metres and +Y.
"""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path
from urllib.parse import quote

import numpy as np

from .._atomic import final_path
from ..model import MESH, BakedScene, MeshCache, StageInfo
from .gltf_builder import BufferBuilder, triangulate
from .gltf_file import load_gltf, read_uri

ANIMATION_NAME = "volskin"
GAMMA_ATTRIBUTE = "_VOLSKIN_GAMMA"
DROPPED_ATTRIBUTES = re.compile(r"^(POSITION|NORMAL|TANGENT|JOINTS_\d+|WEIGHTS_\d+)$")
IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
               ".webp": "image/webp", ".ktx2": "image/ktx2"}


def companion_files(target: Path) -> list[Path]:
    """Files written beside ``target``: the ``.bin`` of a ``.gltf``, published with it."""
    return [target.with_suffix(".bin")] if target.suffix.lower() == ".gltf" else []


def write_gltf(baked: BakedScene, path: Path) -> None:
    """Write ``baked`` to ``path``: ``.glb`` self-contained, ``.gltf`` with a ``.bin`` beside it.

    ``path`` may be a temporary path from ``_atomic.atomic_outputs``; the ``.bin`` is then
    written beside it (same temporary stem) and referenced by its final name.
    """
    path = Path(path)
    builder = BufferBuilder()
    if baked.scene.format == "gltf":
        doc, roots = _source_document(baked, builder)
    else:
        doc, roots = _fresh_document(baked.scene.stage)
        builder.bind(doc)
    fps = baked.scene.stage.time_codes_per_second or 24.0
    nodes = [_add_cache(doc, builder, cache, baked.settings, fps) for cache in baked.meshes]
    for scene_nodes in roots:
        scene_nodes.extend(nodes)
    if baked.meshes:
        _add_animation(doc, builder, baked.meshes[0].times, fps, nodes)
    _save(doc, builder.data(), path)


# -- documents ------------------------------------------------------------------------------
def _source_document(baked: BakedScene, builder: BufferBuilder) -> tuple[dict, list[list]]:
    """The input's JSON with its buffers merged into ours and its skinned nodes detached."""
    source = load_gltf(baked.scene.source)
    doc = json.loads(json.dumps(source.doc))
    builder.bind(doc)
    bases = [builder.append_raw(source.buffer(i)) for i in range(len(source.items("buffers")))]
    for view in doc.get("bufferViews", []):
        view["byteOffset"] = bases[view["buffer"]] + view.get("byteOffset", 0)
        view["buffer"] = 0
    for image in doc.get("images", []):
        uri = image.get("uri")
        if uri is not None:  # embedded in our buffer: the output stands alone, GLB or not
            image["bufferView"] = builder.add_view(read_uri(source.path, uri, "image"))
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
    scenes = doc.setdefault("scenes", [{"nodes": []}])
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
               fps: float) -> int:
    """Add one cache mesh and its node; return the node index."""
    mesh = cache.mesh
    points = np.asarray(cache.points, np.float32)
    primitive = _primitive(doc, builder, cache)
    attributes = primitive["attributes"]
    attributes["POSITION"] = builder.add_accessor(points[0], target="vertex", bounds=True)
    normals = _vertex_normals(cache)
    if normals is not None:
        attributes["NORMAL"] = builder.add_accessor(normals[0], target="vertex")
    if cache.point_gamma is not None:
        attributes[GAMMA_ATTRIBUTE] = builder.add_accessor(
            np.asarray(cache.point_gamma, np.float32), target="vertex")
    if cache.point_colors is not None:
        attributes["COLOR_0"] = builder.add_accessor(
            np.clip(np.asarray(cache.point_colors, np.float32), 0, 1), target="vertex")
    targets = []
    for frame in range(len(points)):
        target = {"POSITION": builder.add_accessor(points[frame] - points[0], target="vertex",
                                                   bounds=True)}
        if normals is not None:
            target["NORMAL"] = builder.add_accessor(normals[frame] - normals[0], target="vertex")
        targets.append(target)
    primitive["targets"] = targets
    frames = [float(t) if np.isfinite(t) else 0.0 for t in cache.times]
    record = {"frames": frames, "seconds": [(f - frames[0]) / fps for f in frames],
              "fps": fps, "source": mesh.prim_path, "settings": _jsonable(settings)}
    if cache.face_regions is not None and mesh.kind == MESH:
        regions = np.repeat(np.asarray(cache.face_regions, np.uint32),
                            np.maximum(mesh.face_vertex_counts - 2, 0))
        record["faceRegionsAccessor"] = builder.add_accessor(regions)
    name = mesh.prim_path.strip("/").replace("/", "_") + "_volskin"
    doc.setdefault("meshes", []).append({
        "name": name, "primitives": [primitive],
        "extras": {"targetNames": [f"frame {f:g}" for f in frames], "volskin": record}})
    doc.setdefault("nodes", []).append({"name": name, "mesh": len(doc["meshes"]) - 1})
    return len(doc["nodes"]) - 1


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
    normals = np.asarray(cache.normals, np.float64)
    lengths = np.linalg.norm(normals, axis=2, keepdims=True)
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
def _save(doc: dict, blob: bytes, path: Path) -> None:
    buffer = {"byteLength": len(blob)}
    if path.suffix.lower() == ".glb":
        doc["buffers"] = [buffer]
        text = json.dumps(doc, separators=(",", ":")).encode()
        text += b" " * (-len(text) % 4)
        blob += b"\0" * (-len(blob) % 4)
        chunks = (struct.pack("<II", len(text), 0x4E4F534A) + text
                  + struct.pack("<II", len(blob), 0x004E4942) + blob)
        path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)
        return
    buffer["uri"] = quote(f"{final_path(path).stem}.bin")
    doc["buffers"] = [buffer]
    path.with_suffix(".bin").write_bytes(blob)
    path.write_text(json.dumps(doc, indent=1))

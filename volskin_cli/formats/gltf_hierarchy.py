"""glTF nodes as a prim hierarchy: names, paths and placements for writers that rebuild it.

Every node becomes a prim named after it (``Tf.MakeValidIdentifier`` of its name) or, unnamed,
after its type and index (``mesh_3``, ``camera_1``, ``light_2``, ``node_7``), under one root
prim named after the scene. A primitive of a node's mesh is a child prim of that node,
``<mesh>_p<k>``. Siblings whose names clash get ``_<node index>`` appended (a primitive keeps
its name; a node gives way), so the names depend only on the file.
"""

from __future__ import annotations

import numpy as np
from pxr import Tf

from ..model import Placement
from .gltf_animation import AnimationSampler
from .gltf_file import GltfFile

LIGHTS = "KHR_lights_punctual"


def _name(item: dict, fallback: str) -> str:
    name = item.get("name")
    return Tf.MakeValidIdentifier(name) if isinstance(name, str) and name.strip() else fallback


def node_kind(node: dict) -> str:
    """What a node holds, for its name when it has none."""
    if "mesh" in node:
        return "mesh"
    if "camera" in node:
        return "camera"
    extensions = node.get("extensions")
    if isinstance(extensions, dict) and LIGHTS in extensions:
        return "light"
    return "node"


def primitive_name(mesh: dict, mesh_index: int, k: int) -> str:
    """The prim name of primitive ``k`` of ``mesh`` (``meshes[mesh_index]``)."""
    return Tf.MakeValidIdentifier(f"{_name(mesh, f'mesh_{mesh_index}')}_p{k}")


class NodeHierarchy:
    """Prim paths of a file's nodes and their transforms over the baked times."""

    def __init__(self, gltf: GltfFile, parents: np.ndarray, sampler: AnimationSampler):
        self.gltf, self.parents, self.sampler = gltf, parents, sampler
        nodes = gltf.items("nodes")
        scenes = gltf.items("scenes")
        default = gltf.doc.get("scene", 0)
        scene = scenes[default] if isinstance(default, int) and 0 <= default < len(scenes) \
            else {}
        self.root = "/" + _name(scene if isinstance(scene, dict) else {}, "scene")
        children: dict[int, list[int]] = {}
        for index, parent in enumerate(parents):
            children.setdefault(int(parent), []).append(index)
        self.names: dict[int, str] = {}
        for parent, kids in children.items():
            taken = set()
            if parent != -1 and "mesh" in nodes[parent]:
                mesh_index = nodes[parent]["mesh"]
                mesh = gltf.items("meshes")[mesh_index]
                taken = {primitive_name(mesh, mesh_index, k)
                         for k in range(len(mesh.get("primitives", [])))}
            self.names.update(_unique(
                {kid: _name(nodes[kid], f"{node_kind(nodes[kid])}_{kid}") for kid in kids},
                taken))
        self._paths: dict[int, str] = {}

    def path(self, node: int) -> str:
        """The prim path of ``node`` (iterative: a chain of any depth)."""
        chain = []
        while node != -1 and node not in self._paths:
            chain.append(node)
            node = int(self.parents[node])
        above = self.root if node == -1 else self._paths[node]
        for current in reversed(chain):
            above = self._paths[current] = f"{above}/{self.names[current]}"
        return above

    def primitive_path(self, node: int, mesh_index: int, k: int) -> str:
        mesh = self.gltf.items("meshes")[mesh_index]
        return f"{self.path(node)}/{primitive_name(mesh, mesh_index, k)}"

    def placement(self, node: int, seconds: np.ndarray, leaf: str | None = None, *,
                  resets_xform_stack: bool = False) -> Placement:
        """The chain from ``node``'s outermost ancestor down to ``node`` with their local
        transforms at ``seconds``, then ``leaf`` (a prim below the node) with the identity."""
        chain = []
        while node != -1:
            chain.append(node)
            node = int(self.parents[node])
        chain.reverse()
        animated = [self.sampler.animated(n) for n in chain]
        static = [n for n, moving in zip(chain, animated) if not moving]
        locals_ = np.empty((len(chain) + (leaf is not None), len(seconds), 4, 4))
        static_locals = dict(zip(static, self.sampler.static_locals(static)))
        for row, current in enumerate(chain):
            locals_[row] = static_locals[current] if current in static_locals else \
                self.sampler.animated_locals(current, seconds)
        paths = [self.path(n) for n in chain]
        if leaf is not None:
            locals_[-1] = np.eye(4)
            paths.append(leaf)
            animated.append(False)
        return Placement(paths=tuple(paths), local_xforms=locals_,
                         resets_xform_stack=resets_xform_stack, animated=tuple(animated))


def _unique(labels: dict[int, str], taken: set[str]) -> dict[int, str]:
    """``labels`` (node → name) made unique among themselves and apart from ``taken``: every
    clashing node gets ``_<its index>``, then a counter if that clashes too."""
    counts: dict[str, int] = {}
    for label in labels.values():
        counts[label] = counts.get(label, 0) + 1
    used = set(taken)
    result = {}
    for node, label in labels.items():
        name = label if counts[label] == 1 and label not in taken else f"{label}_{node}"
        base, extra = name, 1
        while name in used:
            name, extra = f"{base}_{extra}", extra + 1
        used.add(name)
        result[node] = name
    return result

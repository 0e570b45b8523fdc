"""The bake pipeline: read -> skin every frame (-> correct) -> write, atomically.

This is the library behind ``volskin bake``; it never prints or exits.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ._atomic import atomic_outputs
from .errors import InputMissingError, OutputError
from .formats import ReadOptions, format_of, read_scene, write_scene
from .model import BakedScene, MeshCache, SkinnedMesh
from .report import BakeReport, MeshReport
from .skinning import NativeSkinner, compute_extent

Progress = Callable[[int, int], None]
METHODS = ("none",)


@dataclass(frozen=True)
class BakeOptions:
    """Every choice a bake makes; the CLI and TOML configs fill it in."""

    method: str = "none"
    frames: tuple[float, ...] | None = None
    fps: float = 24.0
    animation: str | int | None = None
    weights: str = "normalize"

    def read_options(self) -> ReadOptions:
        return ReadOptions(frames=self.frames, fps=self.fps, animation=self.animation,
                           weights=self.weights)


def check_paths(source: Path, target: Path) -> None:
    """Refuse what can only end badly, before any work: missing input, OUT = IN, bad suffix."""
    if not source.exists():
        raise InputMissingError(source, "no such file")
    format_of(source)
    format_of(target, for_writing=True)
    if target.resolve() == source.resolve():
        raise OutputError(target, "output would overwrite the input")


def bake(source: str | Path, target: str | Path, options: BakeOptions = BakeOptions(), *,
         progress: Progress | None = None) -> BakeReport:
    """Bake ``source`` into a point cache at ``target``; return what happened.

    The output appears only when everything succeeded (temporary file + rename).
    """
    started = time.perf_counter()
    source, target = Path(source), Path(target)
    check_paths(source, target)
    scene = read_scene(source, options.read_options())
    report = BakeReport(source=str(source), target=str(target), method=options.method,
                        settings=asdict(options),
                        rigid_prims=[r.prim_path for r in scene.rigid_prims],
                        warnings=list(scene.warnings))
    total = sum(len(m.times) for m in scene.meshes)
    counter = _Counter(progress, total)
    caches = []
    for mesh in scene.meshes:
        cache, mesh_report = bake_mesh(mesh, options, counter.step)
        caches.append(cache)
        report.meshes.append(mesh_report)
    baked = BakedScene(scene=scene, meshes=tuple(caches), settings=asdict(options))
    write_baked(baked, target)
    report.seconds = time.perf_counter() - started
    return report


def write_baked(baked: BakedScene, target: Path) -> None:
    """Publish ``baked`` at ``target`` atomically (the writer sees a temporary path)."""
    with atomic_outputs([target]) as (temporary,):
        write_scene(baked, temporary, suffix_of=target)


class _Counter:
    def __init__(self, progress: Progress | None, total: int):
        self.progress, self.total, self.done = progress, total, 0

    def step(self) -> None:
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, self.total)


def bake_mesh(mesh: SkinnedMesh, options: BakeOptions,
              step: Callable[[], None]) -> tuple[MeshCache, MeshReport]:
    """Skin one mesh at every frame with the native kernel."""
    skinner = NativeSkinner(mesh)
    frames = len(mesh.times)
    points = np.empty((frames, mesh.num_points, 3), np.float32)
    extents = np.empty((frames, 2, 3), np.float32)
    normals = (None if mesh.normals is None
               else np.empty((frames, len(mesh.normals), 3), np.float32))
    for frame in range(frames):
        points[frame] = skinner.to_mesh_space(skinner.skin_points(frame), frame)
        extents[frame] = compute_extent(points[frame])
        if normals is not None:
            normals[frame] = skinner.skin_normals(frame)
        step()
    report = MeshReport(prim_path=mesh.prim_path, kind=mesh.kind, points=mesh.num_points,
                        faces=len(mesh.face_vertex_counts), frames=frames,
                        skinning_method=mesh.skinning_method)
    return MeshCache(mesh=mesh, points=points, extents=extents, normals=normals), report

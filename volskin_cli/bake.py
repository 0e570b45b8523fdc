"""The bake pipeline: read -> skin every frame -> correct volume -> write, atomically.

This is the library behind ``volskin bake`` and ``volskin prepare``; it never prints or exits.
Each frame depends only on its own pose and the rest-pose precompute, so results never depend on
which frames are baked together (farm chunks give identical frames).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ._atomic import atomic_outputs
from .config import Settings
from .errors import InputMissingError, OutputError, RigError, WriteError
from .formats import (
    ReadOptions,
    format_of,
    read_rig,
    read_scene,
    write_rig,
    write_scene,
)
from .model import MESH, BakedScene, MeshCache, Scene, SkinnedMesh
from .report import BakeReport, MeshReport
from .skinning import NativeSkinner, compute_extent

if TYPE_CHECKING:
    from .regions import Precomputed

Progress = Callable[[int, int], None]
FRAME_WORKERS = int(os.environ.get("VOLSKIN_FRAME_WORKERS", min(4, os.cpu_count() or 1)))
DEBUG_COLORS = ("regions", "gamma")


@dataclass(frozen=True)
class BakeOptions:
    """Every choice a bake makes; the CLI and TOML configs fill it in."""

    settings: Settings = field(default_factory=Settings)
    frames: tuple[float, ...] | None = None
    animation: str | int | None = None
    rig: Path | None = None
    debug_colors: str | None = None
    allow_outside_assets: bool = False

    @property
    def corrects(self) -> bool:
        return self.settings.method != "none"

    def read_options(self) -> ReadOptions:
        return ReadOptions(frames=self.frames, fps=self.settings.fps, animation=self.animation,
                           weights=self.settings.weights,
                           allow_outside_assets=self.allow_outside_assets)

    def describe(self) -> dict:
        return {**self.settings.describe(), "frames": self.frames, "animation": self.animation,
                "rig": None if self.rig is None else str(self.rig),
                "debug_colors": self.debug_colors}


def check_source(source: Path) -> None:
    if not source.exists():
        raise InputMissingError(source, "no such file")
    format_of(source)


def output_paths(target: Path) -> list[Path]:
    """The files a bake to ``target`` names up front (a ``.gltf``'s ``.bin`` is named after its
    content when it is written, so it can never be an input)."""
    return [target]


def check_outputs(outputs: Iterable[Path], inputs: Iterable[Path]) -> None:
    """Refuse, before any work, an output that would overwrite an input or cannot be created."""
    read = {Path(p).resolve() for p in inputs}
    for output in outputs:
        if output.resolve() in read:
            raise OutputError(output, "output would overwrite the input")
        if not output.parent.is_dir():
            raise OutputError(output, "output folder does not exist")
        if not os.access(output.parent, os.W_OK):
            raise OutputError(output, "output folder is not writable")


def is_correctable(mesh: SkinnedMesh) -> bool:
    """Only deforming polygon meshes enclose volume; curves, points and blend-shape-only prims
    are baked as skinned."""
    return mesh.kind == MESH and len(mesh.face_vertex_counts) > 0 \
        and mesh.influences_per_point > 0


def _rest_data(mesh: SkinnedMesh, settings: Settings) -> tuple[tuple, dict]:
    """What the precompute depends on, as (positional, keyword) arguments."""
    return ((mesh.bind_points(), mesh.face_vertex_counts, mesh.face_vertex_indices,
             mesh.joint_indices, mesh.joint_weights),
            {"joint_names": mesh.joint_names, "joint_bind_xforms": mesh.joint_bind_xforms,
             "joint_parents": mesh.joint_parents,
             "options": settings.region_options(mesh.joint_names)})


def fingerprint(mesh: SkinnedMesh, settings: Settings) -> str:
    from .regions import compute_fingerprint  # the numerical layer loads only when correcting

    args, kwargs = _rest_data(mesh, settings)
    return compute_fingerprint(*args, **kwargs)


def prepare_scene_mesh(mesh: SkinnedMesh, settings: Settings) -> Precomputed:
    """The once-per-mesh precompute (segmentation, γ, rest volumes) for ``mesh``."""
    from .regions import prepare_mesh

    args, kwargs = _rest_data(mesh, settings)
    return prepare_mesh(*args, **kwargs)


def prepare(source: str | Path, rig: str | Path, options: BakeOptions = BakeOptions()) -> dict:
    """Compute the precompute of every correctable mesh of ``source`` and save it to ``rig``."""
    source, rig = Path(source), Path(rig)
    check_source(source)
    check_outputs([rig], [source])
    scene = read_scene(source, options.read_options())
    check_outputs([rig], scene.files)
    entries = {mesh.prim_path: prepare_scene_mesh(mesh, options.settings)
               for mesh in scene.meshes if is_correctable(mesh)}
    if not entries:
        raise RigError(source, "nothing to prepare: no skinned polygon mesh")
    with atomic_outputs([rig]) as (temporary,):
        write_rig(temporary, entries)
    return {path: pre.fingerprint for path, pre in entries.items()}


def _precomputes(scene: Scene, options: BakeOptions) -> dict[str, Precomputed]:
    """The precompute per correctable mesh: from ``options.rig`` (checked) or computed."""
    meshes = [m for m in scene.meshes if is_correctable(m)]
    if options.rig is None:
        return {m.prim_path: prepare_scene_mesh(m, options.settings) for m in meshes}
    stored = read_rig(options.rig)
    result = {}
    for mesh in meshes:
        pre = stored.get(mesh.prim_path)
        if pre is None:
            raise RigError(options.rig, f"rig has no entry for {mesh.prim_path}")
        if pre.fingerprint != fingerprint(mesh, options.settings):
            raise RigError(options.rig, f"rig does not match {mesh.prim_path} (different "
                                        "topology, weights, joints or region settings)")
        result[mesh.prim_path] = pre
    return result


def bake(source: str | Path, target: str | Path, options: BakeOptions = BakeOptions(), *,
         progress: Progress | None = None) -> BakeReport:
    """Bake ``source`` into a point cache at ``target``; return what happened.

    The output appears only when everything succeeded (temporary file + rename).
    """
    started = time.perf_counter()
    source, target = Path(source), Path(target)
    check_source(source)
    format_of(target, for_writing=True)
    check_outputs(output_paths(target), [source])
    scene = read_scene(source, options.read_options())
    check_outputs(output_paths(target), scene.files)
    report = BakeReport(source=str(source), target=str(target), method=options.settings.method,
                        settings=options.describe(),
                        rigid_prims=[r.prim_path for r in scene.rigid_prims],
                        warnings=list(scene.warnings))
    report.warnings.extend(_ignored_options(scene, options))
    if scene.rigid_prims and format_of(target, for_writing=True).name == "gltf":
        report.warnings.append(f"{len(scene.rigid_prims)} rigidly bound prim(s) have no mesh "
                               "geometry and are not written to glTF")
    precomputes = _precomputes(scene, options) if options.corrects else {}
    counter = _Counter(progress, sum(len(m.times) for m in scene.meshes))
    caches = []
    for mesh in scene.meshes:
        cache, mesh_report = bake_mesh(mesh, options, precomputes.get(mesh.prim_path),
                                       counter.step)
        caches.append(cache)
        report.meshes.append(mesh_report)
    baked = BakedScene(scene=scene, meshes=tuple(caches), settings=options.describe())
    write_baked(baked, target)
    report.seconds = time.perf_counter() - started
    return report


def _ignored_options(scene: Scene, options: BakeOptions) -> list[str]:
    """Warnings for requests the input cannot honour, so a typo does not pass unnoticed."""
    warnings = []
    if scene.format == "usd" and options.animation is not None:
        warnings.append("--animation applies to glTF input only; ignored for USD")
    start, end = scene.stage.start_time_code, scene.stage.end_time_code
    if options.frames and start is not None and end is not None:
        outside = [f for f in options.frames if not start <= f <= end]
        if outside:
            warnings.append(f"{len(outside)} requested frame(s) lie outside the stage's range "
                            f"{start:g}-{end:g} (e.g. {outside[0]:g}); baked anyway")
    return warnings


def write_baked(baked: BakedScene, target: Path) -> None:
    """Publish ``baked`` at ``target`` atomically (the writer sees a temporary path).

    A format of several files (a ``.gltf`` and its ``.bin``) publishes them itself, in an
    order that keeps them consistent.
    """
    fmt = format_of(target, for_writing=True)
    try:
        if fmt.publish is not None:
            fmt.publish(baked, target)
            return
        with atomic_outputs(output_paths(target)) as temporaries:
            write_scene(baked, temporaries[-1], suffix_of=target)
    except OSError as error:
        raise WriteError(target, f"cannot write ({error.strerror or error})") from None


class _Counter:
    def __init__(self, progress: Progress | None, total: int):
        self.progress, self.total, self.done = progress, total, 0

    def step(self) -> None:
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, self.total)


def bake_mesh(mesh: SkinnedMesh, options: BakeOptions, pre: Precomputed | None,
              step: Callable[[], None]) -> tuple[MeshCache, MeshReport]:
    """Skin one mesh at every frame with the native kernel, correcting it when ``pre`` is set."""
    if pre is not None:
        from .solver import correct_frame

    skinner = NativeSkinner(mesh)
    frames = len(mesh.times)
    points = np.empty((frames, mesh.num_points, 3), np.float32)
    extents = np.empty((frames, 2, 3), np.float32)
    normals = (None if mesh.normals is None
               else np.empty((frames, len(mesh.normals), 3), np.float32))
    report = MeshReport(prim_path=mesh.prim_path, kind=mesh.kind, points=mesh.num_points,
                        faces=len(mesh.face_vertex_counts), frames=frames,
                        skinning_method=mesh.skinning_method, corrected=pre is not None)
    solve_options = options.settings.solve_options()

    def bake_frame(frame: int) -> dict | None:
        skinned = skinner.skin_points(frame)
        diagnostics = None
        if pre is not None:
            skinned, solved = correct_frame(
                pre, skinned.astype(np.float64), options=solve_options,
                root_rotation=mesh.root_motion[frame, :3, :3])
            diagnostics = {"time": float(mesh.times[frame]), **solved.to_dict()}
        points[frame] = skinner.to_mesh_space(skinned, frame)
        extents[frame] = compute_extent(points[frame])
        if normals is not None:
            normals[frame] = skinner.skin_normals(frame)
        return diagnostics

    # Frames are independent (farm.md §2), so corrected ones share the cores; numpy releases
    # the GIL in its array passes. Results land by frame index: order never matters.
    workers = FRAME_WORKERS if pre is not None and frames > 1 else 1
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for diagnostics in pool.map(bake_frame, range(frames)):
            if diagnostics is not None:
                report.per_frame.append(diagnostics)
            step()
    if pre is None:
        return MeshCache(mesh=mesh, points=points, extents=extents, normals=normals), report
    report.regions = [
        {"region": r, "joint": joint, "faces": int((pre.face_regions == r).sum()),
         "rest_volume": float(pre.rest_volumes[r]), "pinned": bool(pre.region_pinned[r]),
         "gamma_fallback": bool(pre.region_fallback[r])}
        for r, joint in enumerate(pre.region_joints)]
    return MeshCache(mesh=mesh, points=points, extents=extents, normals=normals,
                     face_regions=pre.face_regions, point_gamma=pre.gamma.astype(np.float32),
                     point_colors=debug_colors(pre, options.debug_colors)), report


def debug_colors(pre: Precomputed, mode: str | None) -> np.ndarray | None:
    """(V, 3) display colours: a distinct hue per region, or γ as a blue→red heat map."""
    if mode is None:
        return None
    if mode == "gamma":
        g = np.clip(pre.gamma, 0.0, 1.0)[:, None]
        return (g * np.array([1.0, 0.2, 0.1]) + (1 - g) * np.array([0.1, 0.2, 1.0])).astype(
            np.float32)
    # Region colours per point: the region of any face using it (largest id wins).
    regions = _point_regions(pre)
    hues = (regions * 0.618034) % 1.0  # golden-ratio steps: neighbouring ids differ clearly
    colors = np.stack([_hue_channel(hues, n) for n in (5, 3, 1)], axis=1)
    colors[regions < 0] = 0.5
    return colors.astype(np.float32)


def _point_regions(pre: Precomputed) -> np.ndarray:
    regions = np.full(pre.num_welded, -1)
    face_region = pre.face_regions[pre.triangle_face]
    for corner in range(3):
        np.maximum.at(regions, pre.triangles[:, corner], face_region)
    return regions[pre.weld_map]


def _hue_channel(hue: np.ndarray, shift: int) -> np.ndarray:
    """One channel of a fully saturated HSV colour (``shift`` 5, 3, 1 give R, G, B)."""
    k = (shift + hue * 6.0) % 6.0
    return 1.0 - np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)

"""The bake pipeline: read -> skin every frame -> correct volume -> write, atomically.

This is the library behind ``volskin bake`` and ``volskin prepare``; it never prints or exits.
Each frame depends only on its own pose and the rest-pose precompute, so results never depend on
which frames are baked together (farm chunks give identical frames).
"""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ._atomic import atomic_outputs
from ._memory import capped, describe
from .config import Settings
from .errors import (
    InputError,
    InputMissingError,
    OutputError,
    RigError,
    UsageError,
    WriteError,
)
from .formats import (
    ReadOptions,
    format_of,
    read_rig,
    read_scene,
    write_rig,
    write_scene,
)
from .formats.gltf_looks import gltf_scene_warnings
from .frames import MAX_FRAMES, frame_cap_problem
from .model import HYBRID, MESH, BakedScene, MeshCache, Scene, SkinnedMesh, mesh_problem
from .report import BakeReport, MeshReport
from .skinning import NativeSkinner, compute_extent

if TYPE_CHECKING:
    from .regions import Precomputed

Progress = Callable[[int, int], None]
THREADS_VARIABLE = "VOLSKIN_FRAME_WORKERS"


def frame_workers(requested: int | None = None) -> int:
    """Threads for corrected frames: ``requested`` (``--threads``), else the environment's
    ``VOLSKIN_FRAME_WORKERS``, else up to four; the result never depends on it."""
    if requested is not None:
        if isinstance(requested, bool) or not isinstance(requested, int) or requested < 1:
            raise UsageError(None, f"threads = {requested!r}: expected a whole number >= 1")
        return requested
    text = os.environ.get(THREADS_VARIABLE)
    if text is None:
        return min(4, os.cpu_count() or 1)
    if not text.strip().isdigit() or int(text) < 1:
        raise UsageError(None, f"{THREADS_VARIABLE}={text!r}: expected a whole number >= 1 "
                               "(or unset it)")
    return int(text)
DEBUG_COLORS = ("regions", "gamma")
GLTF_LAYOUTS = ("cache", "correctives")
DEFAULT_CORRECTIVE_TOLERANCE = 1e-3


@dataclass(frozen=True)
class BakeOptions:
    """Every choice a bake makes; the CLI and TOML configs fill it in."""

    settings: Settings = field(default_factory=Settings)
    frames: tuple[float, ...] | None = None
    animation: str | int | None = None
    rig: Path | None = None
    debug_colors: str | None = None
    max_frames: int = MAX_FRAMES
    allow_missing_layers: bool = False
    allow_outside_assets: bool = False
    threads: int | None = None  # corrected frames in parallel (None: frame_workers())
    max_memory: int | None = None  # bytes the process may hold while decoding or writing files
    # glTF output: "cache" (a morph target per frame) or "correctives" (still skinned, plus
    # compressed corrective targets within ``corrective_tolerance`` of the bbox diagonal)
    gltf_layout: str = "cache"
    corrective_tolerance: float = DEFAULT_CORRECTIVE_TOLERANCE
    keep_source_animation: bool = False  # glTF cache: keep the source's joints and clips

    @property
    def corrects(self) -> bool:
        return self.settings.method != "none"

    def read_options(self) -> ReadOptions:
        return ReadOptions(frames=self.frames, fps=self.settings.fps, animation=self.animation,
                           weights=self.settings.weights, max_frames=self.max_frames,
                           allow_missing_layers=self.allow_missing_layers,
                           allow_outside_assets=self.allow_outside_assets)

    def describe(self) -> dict:
        return {**self.settings.describe(), "frames": self.frames, "animation": self.animation,
                "rig": None if self.rig is None else str(self.rig),
                "debug_colors": self.debug_colors, "gltf_layout": self.gltf_layout,
                "corrective_tolerance": self.corrective_tolerance,
                "keep_source_animation": self.keep_source_animation}


def check_source(source: Path) -> None:
    if not source.exists():
        raise InputMissingError(source, "no such file")
    format_of(source)


def output_paths(target: Path) -> list[Path]:
    """The files a bake to ``target`` names up front (a ``.gltf``'s ``.bin`` is named after its
    content when it is written, so it can never be an input)."""
    return [target]


def read_input(source: Path, options: BakeOptions) -> Scene:
    """Read ``source``, refusing what no format may hand on: more frames than the cap, or a
    mesh or rigid prim that is not valid input (``model.mesh_problem``). Requested frames
    are counted before anything is read."""
    problem = frame_cap_problem(len(options.frames or ()), options.max_frames)
    if problem is None and not np.isfinite(np.asarray(options.frames or (), float)).all():
        problem = "some are not finite"
    if problem:
        raise InputError(source, f"requested frames: {problem}")
    try:
        with capped(options.max_memory):
            scene = read_scene(source, options.read_options())
    except MemoryError:
        raise InputError(source, "decoding it takes more memory than the cap "
                                 f"({describe(options.max_memory)}; --max-memory raises it)"
                         ) from None
    for prim in (*scene.meshes, *scene.rigid_prims):
        problem = frame_cap_problem(len(prim.times), options.max_frames)
        if problem is None and isinstance(prim, SkinnedMesh):
            problem = mesh_problem(prim)
        elif problem is None and not np.isfinite(prim.local_xforms).all():
            problem = "rigid transforms are not finite"
        if problem:
            raise InputError(source, problem, prim=prim.prim_path)
    return scene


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


def degenerate_meshes(scene: Scene) -> dict[str, str]:
    """Correctable meshes whose bind shape encloses nothing (all points at one place, only
    zero-area faces), with the reason: they are baked as skinned, with a warning."""
    from .regions import degenerate_reason

    reasons = {}
    for mesh in scene.meshes:
        if is_correctable(mesh):
            reason = degenerate_reason(mesh.bind_points(), mesh.face_vertex_counts,
                                       mesh.face_vertex_indices)
            if reason:
                reasons[mesh.prim_path] = reason
    return reasons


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
    scene = read_input(source, options)
    check_outputs([rig], scene.files)
    degenerate = degenerate_meshes(scene)
    entries = {mesh.prim_path: prepare_scene_mesh(mesh, options.settings)
               for mesh in scene.meshes
               if is_correctable(mesh) and mesh.prim_path not in degenerate}
    if not entries:
        why = f" ({'; '.join(degenerate.values())})" if degenerate else ""
        raise RigError(source, f"nothing to prepare: no skinned polygon mesh with volume{why}")
    with atomic_outputs([rig]) as (temporary,):
        write_rig(temporary, entries)
    return {path: pre.fingerprint for path, pre in entries.items()}


def _precomputes(scene: Scene, options: BakeOptions,
                 skip: Iterable[str] = ()) -> dict[str, Precomputed]:
    """The precompute per correctable mesh not in ``skip``: from ``options.rig`` (checked) or
    computed."""
    skip = set(skip)
    meshes = [m for m in scene.meshes if is_correctable(m) and m.prim_path not in skip]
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
        if (pre.num_points != mesh.num_points
                or len(pre.face_regions) != len(mesh.face_vertex_counts)
                or not set(pre.region_joints) <= set(mesh.joint_names)
                or not set(pre.constraint_joints) <= set(mesh.joint_names)
                or np.any(pre.constraint_joint_index >= len(mesh.joint_names))):
            raise RigError(options.rig, f"entry for {mesh.prim_path} does not fit the mesh "
                                        "its fingerprint names (points, faces or joints)")
        result[mesh.prim_path] = pre
    return result


def bake(source: str | Path, target: str | Path, options: BakeOptions = BakeOptions(), *,
         progress: Progress | None = None) -> BakeReport:
    """Bake ``source`` into a point cache at ``target``; return what happened.

    The output appears only when everything succeeded (temporary file + rename).
    """
    started = time.perf_counter()
    frame_workers(options.threads)  # a malformed thread count fails before any work
    source, target = Path(source), Path(target)
    check_source(source)
    format_of(target, for_writing=True)
    check_outputs(output_paths(target), [source])
    if options.gltf_layout != "cache" and not (
            format_of(source).name == format_of(target, for_writing=True).name == "gltf"):
        raise UsageError(None, f"--gltf-layout {options.gltf_layout} needs a glTF input and a "
                               "glTF output (USD skeletons are not written to glTF)")
    scene = read_input(source, options)
    check_outputs(output_paths(target), scene.files)
    report = BakeReport(source=str(source), target=str(target), method=options.settings.method,
                        settings=options.describe(),
                        rigid_prims=[r.prim_path for r in scene.rigid_prims],
                        warnings=list(scene.warnings))
    report.warnings.extend(_ignored_options(scene, options))
    if format_of(target, for_writing=True).name == "gltf":
        report.warnings.extend(gltf_scene_warnings(scene))
    degenerate = degenerate_meshes(scene) if options.corrects else {}
    report.warnings.extend(f"{prim}: baked as skinned (uncorrected): {reason}"
                           for prim, reason in degenerate.items())
    precomputes = _precomputes(scene, options, degenerate) if options.corrects else {}
    report.warnings.extend(_flat_regions(precomputes))
    counter = _Counter(progress, sum(len(m.times) for m in scene.meshes))
    caches = []
    for mesh in scene.meshes:
        cache, mesh_report = bake_mesh(mesh, options, precomputes.get(mesh.prim_path),
                                       counter.step, source=source)
        caches.append(cache)
        mesh_report.uncorrected_reason = degenerate.get(mesh.prim_path)
        report.meshes.append(mesh_report)
    baked = BakedScene(scene=scene, meshes=tuple(caches), settings=options.describe(),
                       provenance=provenance(source, scene, options))
    with capped(options.max_memory):
        written = write_baked(baked, target)
    for mesh_report in report.meshes:
        mesh_report.output = written.get(mesh_report.prim_path, {})
    report.seconds = time.perf_counter() - started
    return report


def provenance(source: Path, scene: Scene, options: BakeOptions) -> dict:
    """What made an output, recorded in it: deterministic (no clock, no host), so identical
    inputs give identical bytes."""
    from . import __version__

    with open(source, "rb") as stream:
        digest = hashlib.file_digest(stream, "sha256").hexdigest()
    frames = sorted({float(t) for mesh in scene.meshes for t in mesh.times if np.isfinite(t)})
    return {"version": __version__, "settings": options.describe(),
            "input": {"path": str(source), "sha256": digest}, "frames": frames}


def _flat_regions(precomputes: dict[str, Precomputed]) -> list[str]:
    """Warnings for regions without rest volume (degenerate faces): the solver leaves them as
    skinned and names the reason per frame in the report."""
    warnings = []
    for prim, pre in precomputes.items():
        flat = [pre.constraint_joints[r] for r in range(pre.num_constraints)
                if not abs(pre.rest_volumes[r]) > 1e-12 * pre.scale**3]
        if flat:
            warnings.append(f"{prim}: {len(flat)} joint zone(s) without rest volume stay as "
                            f"skinned ({', '.join(flat[:3])}{', ...' if len(flat) > 3 else ''})")
    return warnings


def _ignored_options(scene: Scene, options: BakeOptions) -> list[str]:
    """Warnings for requests the input cannot honour, so a typo does not pass unnoticed."""
    warnings = []
    if scene.format == "usd" and options.animation is not None:
        warnings.append("--animation applies to glTF input only; ignored for USD")
    if options.keep_source_animation and (scene.format != "gltf"
                                          or options.gltf_layout != "cache"):
        warnings.append("--keep-source-animation applies to glTF caches from glTF input "
                        "only; ignored")
    start, end = scene.stage.start_time_code, scene.stage.end_time_code
    if options.frames and start is not None and end is not None:
        outside = [f for f in options.frames if not start <= f <= end]
        if outside:
            warnings.append(f"{len(outside)} requested frame(s) lie outside the stage's range "
                            f"{start:g}-{end:g} (e.g. {outside[0]:g}); baked anyway")
    return warnings


def write_baked(baked: BakedScene, target: Path) -> dict[str, dict]:
    """Publish ``baked`` at ``target`` atomically (the writer sees a temporary path); return
    per prim what the writer chose (``--gltf-layout correctives``: targets and error).

    A format of several files (a ``.gltf`` and its ``.bin``) publishes them itself, in an
    order that keeps them consistent.
    """
    fmt = format_of(target, for_writing=True)
    try:
        if fmt.publish is not None:
            return fmt.publish(baked, target)
        with atomic_outputs(output_paths(target)) as temporaries:
            write_scene(baked, temporaries[-1], suffix_of=target)
        return {}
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
              step: Callable[[], None], *, source: Path | None = None,
              ) -> tuple[MeshCache, MeshReport]:
    """Skin one mesh at every frame with the native kernel, correcting it when ``pre`` is set.

    Last guard, whatever the format: a frame whose points, normals or extent are not finite
    (finite input that overflows) is refused, naming the prim and time, and nothing is written.
    """
    if pre is not None:
        from .solver import correct_frame

    settings = options.settings
    skinner = NativeSkinner(mesh, settings.skinning_method(mesh.skinning_method))
    frames = len(mesh.times)
    points = np.empty((frames, mesh.num_points, 3), np.float32)
    extents = np.empty((frames, 2, 3), np.float32)
    normals = (None if mesh.normals is None
               else np.empty((frames, len(mesh.normals), 3), np.float32))
    follow = normals is not None and settings.normals == "follow" and (
        pre is not None or skinner.method == HYBRID)
    if follow:
        from .normals import fan_triangles, rotate_between, vertex_normals

        # Per input point, as a renderer sees the surface: faceted and split-seam meshes turn
        # each side's normals with that side's faces.
        triangles = fan_triangles(mesh.face_vertex_counts, mesh.face_vertex_indices)
        owners = skinner.normal_points
    report = MeshReport(prim_path=mesh.prim_path, kind=mesh.kind, points=mesh.num_points,
                        faces=len(mesh.face_vertex_counts), frames=frames,
                        skinning_method=skinner.method, corrected=pre is not None)
    solve_options = settings.solve_options()

    def bake_frame(frame: int) -> dict | None:
        skinned, reference = skinner.skin_with_reference(frame)
        diagnostics, turn = None, None
        if pre is not None:
            base = skinned.astype(np.float64)
            skinned, solved = correct_frame(
                pre, base, options=solve_options,
                root_rotation=mesh.root_motion[frame, :3, :3],
                joint_bends=skinner.joint_bends(frame))
            diagnostics = {"time": float(mesh.times[frame]), **solved.to_dict()}
        if follow and not np.array_equal(skinned, reference):
            before, after = (vertex_normals(np.asarray(p, np.float64), triangles,
                                            mesh.num_points)[owners]
                             for p in (reference, skinned))

            def turn(values):
                return rotate_between(values, before, after)
        points[frame] = skinner.to_mesh_space(skinned, frame)
        extents[frame] = compute_extent(points[frame])
        if normals is not None:
            normals[frame] = skinner.skin_normals(frame, turn)
        for name, values in (("points", points), ("extent", extents), ("normals", normals)):
            if values is not None and not np.isfinite(values[frame]).all():
                raise InputError(source, f"time {mesh.times[frame]:g}: skinned {name} are not "
                                 "finite (input values overflow)", prim=mesh.prim_path)
        return diagnostics

    # Frames are independent (farm.md §2), so corrected ones share the cores; numpy releases
    # the GIL in its array passes. Results land by frame index: order never matters.
    workers = frame_workers(options.threads) if pre is not None and frames > 1 else 1
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for diagnostics in pool.map(bake_frame, range(frames)):
            if diagnostics is not None:
                report.per_frame.append(diagnostics)
            step()
    if pre is None:
        return MeshCache(mesh=mesh, points=points, extents=extents, normals=normals), report
    report.regions = [
        {"region": r, "joint": joint, "faces": int((pre.face_regions == r).sum()),
         "pinned": bool(pre.region_pinned[r])}
        for r, joint in enumerate(pre.region_joints)]
    report.constraints = [
        {"constraint": c, "joint": joint, "faces": int((pre.face_constraints == c).sum()),
         "rest_volume": float(pre.rest_volumes[c]), "pinned": bool(pre.constraint_pinned[c]),
         "gamma_fallback": bool(pre.constraint_fallback[c])}
        for c, joint in enumerate(pre.constraint_joints)]
    return MeshCache(mesh=mesh, points=points, extents=extents, normals=normals,
                     face_regions=pre.face_regions, face_zones=pre.face_constraints,
                     point_gamma=pre.gamma.astype(np.float32),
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

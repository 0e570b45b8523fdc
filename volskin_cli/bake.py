"""The bake pipeline: read -> skin every frame -> correct volume -> write, atomically.

This is the library behind ``volskin bake`` and ``volskin prepare``; it never prints or exits.
Each frame depends only on its own pose and the rest-pose precompute, so results never depend on
which frames are baked together: a ``Baker`` bakes any range of an input's frames into one
output, which is what the farm layer above (``volskin_cli.farm``: chunks, stitching, clusters)
builds on; this module knows nothing of it.
"""

from __future__ import annotations

import fnmatch
import os
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ._atomic import atomic_outputs
from ._memory import MINIMUM as MINIMUM_MEMORY_CAP
from ._memory import capped, data_size, describe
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
    WriteOptions,
    check_output,
    format_of,
    input_suffixes,
    load_code,
    output_suffixes,
    read_rig,
    read_scene,
    write_rig,
    write_scene,
)
from .frames import (
    MAX_FRAMES,
    STAGE,
    FrameSpecError,
    frame_cap_problem,
    near_duplicate_warning,
    parse_frames,
)
from .harm import HarmChecks, HarmTracker
from .model import (
    HYBRID,
    MAX_PRIMS,
    MESH,
    BakedScene,
    MeshCache,
    RigidPrim,
    Scene,
    SkinnedMesh,
    mesh_problem,
    prim_cap_problem,
)
from .provenance import input_files, provenance, requested_frames
from .report import BakeReport, MeshReport, harm_summary, merge_harm, merge_quality

if TYPE_CHECKING:
    from .regions import Precomputed
    from .skinning import SkeletonFrames
    from .solver import FrameDiagnostics

# progress(done, total) after each baked frame; a progress that also has ``begin(step)``
# is told when a step that is not a frame begins ("writing OUT"), so that a long write
# after 100 % shows as one (the command line's does; a plain function is not told)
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
LAYOUTS = ("flatten", "over")
MESHES_NAMED = 5  # meshes a warning names before "and N more"


@dataclass(frozen=True)
class BakeOptions:
    """Every choice a bake makes; the CLI and TOML configs fill it in."""

    settings: Settings = field(default_factory=Settings)
    frames: tuple[float, ...] | str | None = None  # a spec, numbers, or "stage"
    animation: str | int | None = None
    rig: Path | None = None
    debug_colors: str | None = None
    max_frames: int = MAX_FRAMES
    max_prims: int = MAX_PRIMS  # skinned and rigid prims one bake may bake (model.MAX_PRIMS)
    allow_missing_layers: bool = False
    allow_outside_assets: bool = False
    threads: int | None = None  # corrected frames in parallel (None: frame_workers())
    max_memory: int | None = None  # bytes the process may hold while decoding or writing files
    # glTF output: "cache" (a morph target per frame) or "correctives" (still skinned, plus
    # compressed corrective targets within ``corrective_tolerance`` of the bbox diagonal)
    gltf_layout: str = "cache"
    corrective_tolerance: float = DEFAULT_CORRECTIVE_TOLERANCE
    keep_source_animation: bool = False  # glTF cache: keep the source's joints and clips
    report_frames: bool = False  # the report keeps every frame's diagnostics, not the worst
    prims: tuple[str, ...] = ()  # fnmatch patterns of prim paths to bake (empty: all)
    layout: str = "flatten"  # USD output: flatten (stand-alone) | over (cache over the source)

    def __post_init__(self) -> None:
        """Coerce what a caller may pass loosely, as the CLI parses it: a frame spec string,
        frames as any numbers, str paths, one pattern; refuse values outside closed sets."""
        fix = object.__setattr__
        if not isinstance(self.settings, Settings):
            raise UsageError(None, f"settings = {self.settings!r}: expected a Settings")
        if isinstance(self.max_frames, bool) or not isinstance(self.max_frames, int) \
                or self.max_frames < 1:
            raise UsageError(None, f"max_frames = {self.max_frames!r}: expected a whole "
                                   "number >= 1")
        if isinstance(self.max_prims, bool) or not isinstance(self.max_prims, int) \
                or self.max_prims < 1:
            raise UsageError(None, f"max_prims = {self.max_prims!r}: expected a whole "
                                   "number >= 1")
        if isinstance(self.frames, str) and self.frames != STAGE:
            try:
                fix(self, "frames", parse_frames(self.frames, self.max_frames))
            except FrameSpecError as error:
                raise UsageError(None, f"frames: {error}") from None
        elif self.frames is not None and not isinstance(self.frames, str):
            try:
                fix(self, "frames", tuple(float(f) for f in self.frames))
            except (TypeError, ValueError):
                raise UsageError(None, f"frames = {self.frames!r}: expected a frame spec "
                                       "such as '1-10' or a sequence of numbers") from None
        if self.max_memory is not None and not (isinstance(self.max_memory, int)
                                                and self.max_memory >= MINIMUM_MEMORY_CAP):
            raise UsageError(None, f"max_memory = {self.max_memory!r}: expected None or a "
                                   f"number of bytes >= {MINIMUM_MEMORY_CAP}")
        if self.rig is not None:
            fix(self, "rig", Path(self.rig))
        if isinstance(self.prims, str):
            fix(self, "prims", (self.prims,))
        fix(self, "prims", tuple(self.prims))
        if self.debug_colors not in (None, *DEBUG_COLORS):
            raise UsageError(None, f"debug_colors = {self.debug_colors!r}: expected one of "
                                   f"{', '.join(DEBUG_COLORS)}")
        if self.animation is not None and (isinstance(self.animation, bool)
                                           or not isinstance(self.animation, str | int)):
            raise UsageError(None, f"animation = {self.animation!r}: expected a name or index")

    @property
    def corrects(self) -> bool:
        return self.settings.method != "none"

    def read_options(self) -> ReadOptions:
        return ReadOptions(frames=self.frames, fps=self.settings.fps, animation=self.animation,
                           weights=self.settings.weights, max_frames=self.max_frames,
                           max_prims=None if self.prims else self.max_prims,
                           allow_missing_layers=self.allow_missing_layers,
                           allow_outside_assets=self.allow_outside_assets)

    def describe(self) -> dict:
        return {**self.settings.describe(), "frames": self.frames, "animation": self.animation,
                "rig": None if self.rig is None else str(self.rig),
                "debug_colors": self.debug_colors, "gltf_layout": self.gltf_layout,
                "corrective_tolerance": self.corrective_tolerance,
                "keep_source_animation": self.keep_source_animation,
                **({"prims": list(self.prims)} if self.prims else {})}


def check_source(source: Path) -> None:
    if not source.exists():
        raise InputMissingError(source, "no such file")
    format_of(source)


def output_paths(target: Path) -> list[Path]:
    """The files a bake to ``target`` names up front (a ``.gltf``'s ``.bin`` is named after its
    content when it is written, so it can never be an input)."""
    return [target]


def read_input(source: Path, options: BakeOptions, *, scene_looks: bool = False) -> Scene:
    """Read ``source``, refusing what no format may hand on: more frames than the cap, a mesh
    or rigid prim that is not valid input (``model.mesh_problem``), or more prims to bake
    than their cap (after ``--prims``). Requested frames are counted before anything is
    read."""
    requested = () if options.frames in (None, STAGE) else options.frames
    problem = frame_cap_problem(len(requested), options.max_frames)
    if problem is None and not np.isfinite(np.asarray(requested, float)).all():
        problem = "some are not finite"
    if problem:
        raise InputError(source, f"requested frames: {problem}")
    load_code(source)
    try:
        with capped(options.max_memory):
            scene = read_scene(source, replace(options.read_options(), scene_looks=scene_looks))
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
    scene = select_prims(scene, options.prims)
    problem = prim_cap_problem(len(scene.meshes) + len(scene.rigid_prims), options.max_prims)
    if problem:
        raise InputError(source, problem)
    return scene


MAX_LISTED = 10  # prim paths an error lists before "and N more"


def prim_matches(prim_path: str, pattern: str) -> bool:
    """``pattern`` names the prim itself or one of its ancestors (a SkelRoot, a group)."""
    parts = prim_path.strip("/").split("/")
    return any(fnmatch.fnmatchcase("/" + "/".join(parts[:n]), pattern)
               for n in range(1, len(parts) + 1))


def check_patterns(source: Path, prim_paths: list[str], patterns: Iterable[str]) -> None:
    """A pattern that selects none of ``prim_paths`` is a usage error listing what exists."""
    for pattern in patterns:
        if not any(prim_matches(path, pattern) for path in prim_paths):
            listed = ", ".join(prim_paths[:MAX_LISTED])
            if len(prim_paths) > MAX_LISTED:
                listed += f" and {len(prim_paths) - MAX_LISTED} more"
            raise UsageError(source, f"--prims {pattern!r} matches no skinned or rigid "
                                     f"prim (there are: {listed})")


def select_prims(scene: Scene, patterns: Iterable[str]) -> Scene:
    """The scene with only the skinned and rigid prims ``patterns`` select (all when there
    are none)."""
    patterns = tuple(patterns)
    if not patterns:
        return scene
    check_patterns(scene.source, [p.prim_path for p in (*scene.meshes, *scene.rigid_prims)],
                   patterns)

    def keep(prims):
        return tuple(p for p in prims if any(prim_matches(p.prim_path, q) for q in patterns))

    return replace(scene, meshes=keep(scene.meshes), rigid_prims=keep(scene.rigid_prims))


def check_outputs(outputs: Iterable[Path], inputs: Iterable[Path]) -> None:
    """Refuse, before any work, an output that would overwrite an input or cannot be created
    (also a name longer than its folder's file system allows: usd-core would abort on it)."""
    read = {Path(p).resolve() for p in inputs}
    for output in outputs:
        output = Path(output)
        if output.resolve() in read:
            raise OutputError(output, "output would overwrite the input")
        if not output.parent.is_dir():
            raise OutputError(output, "output folder does not exist")
        if not os.access(output.parent, os.W_OK):
            raise OutputError(output, "output folder is not writable")
        limit = name_max(output.parent)
        if len(os.fsencode(output.name)) > limit:
            raise OutputError(output, f"name too long ({len(os.fsencode(output.name))} bytes; "
                                      f"its file system allows {limit})")


def name_max(folder: Path) -> int:
    """The longest file name, in bytes, ``folder``'s file system allows (255 where unknown)."""
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        return 255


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
             "options": settings.region_options(mesh.joint_names),
             "weight_sums": mesh.weight_sums})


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
    if options.frames is not None:
        raise UsageError(None, "--frames does not apply to prepare: the precompute depends "
                               "on the rest pose only")
    check_source(source)
    check_outputs([rig], [source])
    if rig.suffix.lower() in {*input_suffixes(), *output_suffixes()}:
        raise OutputError(rig, f"a rig is not a {rig.suffix} file: give it a suffix of its "
                               "own (e.g. .rig), so it never overwrites a scene")
    scene = read_input(source, options)
    check_outputs([rig], scene.files)
    degenerate = degenerate_meshes(scene)
    entries = {mesh.prim_path: prepare_scene_mesh(mesh, options.settings)
               for mesh in scene.meshes
               if is_correctable(mesh) and mesh.prim_path not in degenerate}
    if not entries:
        why = f" ({'; '.join(degenerate.values())})" if degenerate else ""
        raise RigError(source, f"nothing to prepare: no skinned polygon mesh with volume{why}")
    save_rig(rig, entries)
    return {path: pre.fingerprint for path, pre in entries.items()}


def save_rig(rig: Path, entries: dict[str, Precomputed]) -> None:
    """Publish the precompute ``entries`` (by prim path) as the rig file ``rig``."""
    with atomic_outputs([rig]) as (temporary,):
        write_rig(temporary, entries)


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

    The output appears only when everything succeeded (temporary file + rename). Chunks, name
    templates (``#`` in the name), resuming and clusters are the farm layer's
    (``volskin_cli.farm.bake_shot``).
    """
    target = Path(target)
    if "#" in target.name:
        raise UsageError(None, f"{target.name}: '#' names frames in a chunk template, which "
                               "volskin_cli.farm.bake_shot writes")
    baker = Baker(source, target, options, progress=progress)
    baker.bake_frames(target)
    return baker.finish()


class Baker:
    """An input read and checked for a bake into ``target``'s format, ready to bake any range
    of its frames into an output of its own; ``bake`` bakes all of them into one. The
    precompute is made once, when the first frames that need it are baked."""

    def __init__(self, source: str | Path, target: str | Path,
                 options: BakeOptions = BakeOptions(), *, progress: Progress | None = None):
        self.started = time.perf_counter()
        frame_workers(options.threads)  # a malformed thread count fails before any work
        source, target = Path(source), Path(target)
        if options.layout not in LAYOUTS:
            raise UsageError(None, f"layout = {options.layout!r}: expected one of "
                                   f"{', '.join(LAYOUTS)}")
        check_source(source)
        fmt = format_of(target, for_writing=True)
        check_outputs(output_paths(target), [source])
        if options.gltf_layout != "cache" and not (
                format_of(source).name == fmt.name == "gltf"):
            raise UsageError(None, f"--gltf-layout {options.gltf_layout} needs a glTF input and "
                                   "a glTF output (USD skeletons are not written to glTF)")
        scene = read_input(source, options, scene_looks=fmt.name != format_of(source).name)
        check_outputs(output_paths(target), scene.files)
        if options.layout == "over" and scene.format != "usd":
            raise UsageError(None, "--layout over lays the cache over a USD input; a glTF input "
                                   "has no USD asset to sublayer (use --layout flatten)")
        self.source, self.options, self.scene = source, options, scene
        self.report = BakeReport(source=str(source), target=str(target),
                                 method=options.settings.method, settings=options.describe(),
                                 rigid_prims=[r.prim_path for r in scene.rigid_prims],
                                 warnings=list(scene.warnings))
        self.report.warnings.extend(_ignored_options(scene, options))
        self.report.warnings.extend(check_output(scene, target, options.gltf_layout))
        self.degenerate = degenerate_meshes(scene) if options.corrects else {}
        self.report.warnings.extend(f"{prim}: baked as skinned (uncorrected): {reason}"
                                    for prim, reason in self.degenerate.items())
        self.input_files = input_files(scene)
        self._counter = _Counter(progress, sum(len(m.times) for m in scene.meshes))
        self._precomputes: dict[str, Precomputed] | None = None

    @property
    def times(self) -> np.ndarray:
        """Every time the bake writes, over all prims, sorted."""
        return bake_times(self.scene)

    def record(self, target: Path, frames, layout: str) -> dict:
        """The provenance an output of ``frames`` at ``target`` in ``layout`` records; a whole
        output (not a ``clip`` layer of some frames) also what frames it was asked for."""
        record = provenance(self.scene, self.input_files, self.options.describe(),
                            Path(target), frames, layout)
        if layout != "clip":
            record["frames_requested"] = requested_frames(self.options.frames)
        return record

    def precomputes(self) -> dict[str, Precomputed]:
        """The precompute of every correctable mesh (from ``options.rig`` or computed), once."""
        if self._precomputes is None:
            if self.options.corrects and any(is_correctable(m) and m.prim_path not in
                                             self.degenerate for m in self.scene.meshes):
                from ._kernel_cache import compile_notice

                notice = compile_notice()  # a machine's first corrected bake compiles
                if notice:
                    self._counter.begin(notice)
            self._precomputes = _precomputes(self.scene, self.options, self.degenerate) \
                if self.options.corrects else {}
            self.report.warnings.extend(_flat_regions(self._precomputes))
        return self._precomputes

    def bake_frames(self, target: str | Path, frames: tuple[float, ...] | None = None,
                    layout: str | None = None) -> None:
        """Bake ``frames`` (a run of consecutive bake times; None: all) and publish them at
        ``target`` in ``layout`` (default: the options'); each prim's entry in the report gets
        these frames added. The frames leave memory before this returns."""
        target = Path(target)
        piece = self.scene if frames is None else slice_scene(self.scene, frames)
        layout = layout or self.options.layout
        caches = self._bake_meshes(piece, self.precomputes())
        baked = BakedScene(scene=piece, meshes=tuple(caches), settings=self.options.describe(),
                           provenance=self.record(target, bake_times(piece), layout))
        self._counter.begin(f"writing {target}")
        warnings, outputs = write_baked(baked, target, layout, self.options.max_memory)
        self.report.warnings.extend(warnings)
        for mesh_report in self.report.meshes:
            mesh_report.output = outputs.get(mesh_report.prim_path, mesh_report.output)
        self.report.warnings.extend(_missed_tolerances(outputs,
                                                       self.options.corrective_tolerance))

    def add_baked(self, meshes: Iterable[MeshReport]) -> None:
        """Count frames baked elsewhere (another process) into the report and the progress."""
        for mesh in meshes:
            self._add(mesh)
            for _ in range(mesh.frames):
                self._counter.step()

    def finish(self) -> BakeReport:
        """The report, with what the correction left alone or harmed, and the time since the
        input was opened."""
        self.report.warnings.extend([*self.report.left_alone_warnings(),
                                     *self.report.harm_failures()])
        self.report.seconds = time.perf_counter() - self.started
        return self.report

    def _bake_meshes(self, piece: Scene, precomputes: dict[str, Precomputed]
                     ) -> list[MeshCache]:
        """Every mesh of ``piece``, in order; meshes that share their frames are baked together
        (:func:`bake_together`), corrected ones by kind of shells."""
        groups: dict[tuple, list[SkinnedMesh]] = {}
        for mesh in piece.meshes:
            pre = precomputes.get(mesh.prim_path)
            key = (mesh.times.tobytes(), None if pre is None else pre.shells.closed)
            groups.setdefault(key, []).append(mesh)
        baked: dict[str, tuple[MeshCache, MeshReport]] = {}
        for meshes in groups.values():
            pres = [precomputes.get(mesh.prim_path) for mesh in meshes]
            results = (bake_together(meshes, self.options, pres, self._counter.step,
                                     source=self.source) if len(meshes) > 1 else
                       [bake_mesh(meshes[0], self.options, pres[0], self._counter.step,
                                  source=self.source)])
            baked.update((mesh.prim_path, result) for mesh, result in zip(meshes, results))
        for mesh in piece.meshes:
            self._add(baked[mesh.prim_path][1])
        return [baked[mesh.prim_path][0] for mesh in piece.meshes]

    def _add(self, mesh: MeshReport) -> None:
        """``mesh``'s entry, or its frames added to the entry of an earlier range."""
        entry = next((e for e in self.report.meshes if e.prim_path == mesh.prim_path), None)
        if entry is None:
            mesh.uncorrected_reason = self.degenerate.get(mesh.prim_path)
            self.report.meshes.append(mesh)
        else:
            entry.frames += mesh.frames
            entry.per_frame.extend(mesh.per_frame)
            entry.quality = merge_quality(entry.quality, mesh.quality)
            entry.harm = merge_harm(entry.harm, mesh.harm)


_PER_FRAME_ARRAYS = ("skinning_xforms", "geom_bind", "skel_to_mesh", "root_motion",
                     "posed_rest_points", "posed_rest_normals")


def bake_times(scene: Scene) -> np.ndarray:
    """Every time the bake writes, over all prims, sorted (a static input has none)."""
    times = np.concatenate([np.asarray(p.times, float)
                            for p in (*scene.meshes, *scene.rigid_prims)] or [np.empty(0)])
    return np.unique(times[~np.isnan(times)])


def slice_scene(scene: Scene, frames: tuple) -> Scene:
    """``scene`` with every prim restricted to its times in ``[frames[0], frames[-1]]`` (a
    static prim, sampled at the default time, is in every range). The precompute comes from
    the whole scene: a range's first frame is not the bind pose's."""
    low, high = frames[0], frames[-1]

    def keep(times: np.ndarray) -> np.ndarray:
        if len(times) == 1 and np.isnan(times[0]):
            return np.array([0])
        return np.flatnonzero((times >= low) & (times <= high))

    meshes = []
    for mesh in scene.meshes:
        index = keep(mesh.times)
        arrays = {name: getattr(mesh, name)[index] for name in _PER_FRAME_ARRAYS
                  if getattr(mesh, name) is not None}
        if mesh.placement is not None:  # its transforms are sampled at the prim's times
            arrays["placement"] = replace(mesh.placement,
                                          local_xforms=mesh.placement.local_xforms[:, index])
        meshes.append(replace(mesh, times=mesh.times[index], **arrays))
    rigid = [RigidPrim(prim_path=r.prim_path, times=r.times[keep(r.times)],
                       local_xforms=r.local_xforms[keep(r.times)]) for r in scene.rigid_prims]
    static = []
    for prim in scene.static_prims:  # placed at the range's times, like the meshes
        index = keep(prim.times)
        placement = None if prim.placement is None else replace(
            prim.placement, local_xforms=prim.placement.local_xforms[:, index])
        static.append(replace(prim, times=prim.times[index],
                              local_xforms=prim.local_xforms[index], placement=placement))
    return replace(scene, meshes=tuple(m for m in meshes if len(m.times)),
                   rigid_prims=tuple(r for r in rigid if len(r.times)),
                   static_prims=tuple(static))


def _missed_tolerances(outputs: dict[str, dict], tolerance: float) -> list[str]:
    """A warning per prim whose corrective targets miss ``--corrective-tolerance``: only when
    no count is within it, so all components are kept (a tolerance of 0 asks for that)."""
    return [f"{prim}: the {output['corrective_targets']} corrective targets (all components) "
            f"reach {output['corrective_error']:.3g} of the bounding-box diagonal, more than "
            f"--corrective-tolerance {tolerance:g}"
            for prim, output in outputs.items()
            if tolerance > 0 and output.get("corrective_error", 0.0) > tolerance]


def _flat_regions(precomputes: dict[str, Precomputed]) -> list[str]:
    """One warning for all regions without rest volume (degenerate faces), naming the first
    few meshes: the solver leaves them as skinned and names the reason per frame in the
    report. One line, not one per mesh: a character of a thousand parts gave a thousand."""
    where = []
    for prim, pre in precomputes.items():
        flat = [pre.constraint_joints[r] for r in range(pre.num_constraints)
                if not abs(pre.rest_volumes[r]) > 1e-12 * pre.scale**3]
        if flat:
            where.append((prim, flat))
    if not where:
        return []
    total = sum(len(flat) for _, flat in where)
    listed = "; ".join(f"{prim} ({', '.join(flat[:3])}{', ...' if len(flat) > 3 else ''})"
                       for prim, flat in where[:MESHES_NAMED])
    more = f" and {len(where) - MESHES_NAMED} more mesh(es)" if len(where) > MESHES_NAMED else ""
    return [f"{total} joint zone(s) without rest volume stay as skinned, in {len(where)} "
            f"mesh(es): {listed}{more}"]


def _ignored_options(scene: Scene, options: BakeOptions) -> list[str]:
    """Warnings for requests the input cannot honour, so a typo does not pass unnoticed."""
    warnings = []
    if scene.format == "usd" and options.animation is not None:
        warnings.append("--animation applies to glTF input only; ignored for USD")
    if options.keep_source_animation and (scene.format != "gltf"
                                          or options.gltf_layout != "cache"):
        warnings.append("--keep-source-animation applies to glTF caches from glTF input "
                        "only; ignored")
    if scene.format == "usd" and options.settings.fps != Settings().fps:
        warnings.append(f"--fps {options.settings.fps:g} applies to glTF input only; USD keeps "
                        f"the stage's rate ({scene.stage.frames_per_second:g} fps)")
    if options.corrects:
        warnings.extend(options.settings.unmatched_rules(
            [m.joint_names for m in scene.meshes if is_correctable(m)]))
    start, end = scene.stage.start_time_code, scene.stage.end_time_code
    if options.frames is None:
        near = near_duplicate_warning(
            [t for p in (*scene.meshes, *scene.rigid_prims) for t in p.times])
        warnings.extend([near] if near else [])
    if options.frames not in (None, STAGE) and start is not None and end is not None:
        outside = [f for f in options.frames if not start <= f <= end]
        if outside:
            warnings.append(f"{len(outside)} requested frame(s) lie outside the stage's range "
                            f"{start:g}-{end:g} (e.g. {outside[0]:g}); baked anyway")
    return warnings


def write_baked(baked: BakedScene, target: Path, layout: str = "flatten",
                max_memory: int | None = None) -> tuple[list[str], dict[str, dict]]:
    """Publish ``baked`` at ``target`` atomically (the writer sees a temporary path), holding
    the memory cap meanwhile; return the writer's warnings and, per prim, what it chose
    (``--gltf-layout correctives``: targets and error).

    A format of several files (a ``.gltf`` and its ``.bin``) publishes them itself, in an
    order that keeps them consistent.
    """
    fmt = format_of(target, for_writing=True)
    load_code(target, for_writing=True, layout=baked.settings.get("gltf_layout"))
    # The frames were baked under no cap but count against it now. Over it, the first refused
    # allocation could land inside usd-core's reading of the source, reported as corrupt.
    held = data_size()
    if max_memory is not None and held is not None and held >= max_memory:
        raise MemoryError(f"the baked frames and the process already take {describe(held)}, "
                          "leaving nothing to write them with")
    try:
        with capped(max_memory):
            if fmt.publish is not None:
                return [], fmt.publish(baked, target)
            with atomic_outputs(output_paths(target)) as temporaries:
                return write_scene(baked, temporaries[-1], suffix_of=target,
                                   options=WriteOptions(layout=layout, target=target)), {}
    except OSError as error:
        raise WriteError(target, f"cannot write ({error.strerror or error})") from None


class _Counter:
    def __init__(self, progress: Progress | None, total: int):
        self.progress, self.total, self.done = progress, total, 0

    def step(self) -> None:
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, self.total)

    def begin(self, step: str) -> None:
        begin = getattr(self.progress, "begin", None)
        if begin is not None:
            begin(step)


def bake_mesh(mesh: SkinnedMesh, options: BakeOptions, pre: Precomputed | None,
              step: Callable[[], None], *, source: Path | None = None,
              keep_frames: bool | None = None) -> tuple[MeshCache, MeshReport]:
    """Skin one mesh at every frame with the native kernel, correcting it when ``pre`` is set.

    Last guard, whatever the format: a frame whose points, normals or extent are not finite
    (finite input that overflows) is refused, naming the prim and time, and nothing is written.
    """
    ((cache, report),) = bake_together([mesh], options, [pre], step, source=source,
                                       keep_frames=keep_frames)
    return cache, report


def bake_together(meshes: Sequence[SkinnedMesh], options: BakeOptions,
                  pres: Sequence[Precomputed | None], step: Callable[[], None], *,
                  source: Path | None = None, keep_frames: bool | None = None
                  ) -> list[tuple[MeshCache, MeshReport]]:
    """:func:`bake_mesh` of meshes that share their frames, corrected together when every
    ``pres`` is set: one solve per frame over all of them (:class:`~volskin_cli.regions.
    Batch`), which gives each mesh what its own would, at the cost of one mesh's set-up."""
    corrected = all(pre is not None for pre in pres)
    if not corrected and any(pre is not None for pre in pres):
        raise ValueError("bake_together: every mesh corrected, or none")
    solve_options = options.settings.solve_options()
    together = corrected and len(pres) > 1 and solve_options.holds_shells
    if corrected:
        from .solver import correct_batch, correct_frame

        if together:
            from .regions import Batch

            batch = Batch.of(pres)
    from .skinning import SkeletonFrames, Skinning

    bakes = [_MeshBake(mesh, options, pre, source, skeleton) for mesh, pre, skeleton in
             zip(meshes, pres, SkeletonFrames.of_meshes(list(meshes)))]
    skinning = Skinning([bake.skinner for bake in bakes])
    frames = len(meshes[0].times)
    index = [k for k, bake in enumerate(bakes) if bake.follow]
    if len(index) > 1:
        from .normals import join_fans

        fans = join_fans([bakes[k].fans for k in index],
                         [bakes[k].mesh.num_points for k in index])
        normal_rows = np.cumsum([0] + [len(bakes[k].mesh.normals) for k in index])

    def fan_normals(skinned: list, outs: list) -> list:
        """Per mesh, the smooth vertices' normals of its plain and its baked surface, in
        one pass over all meshes that follow (None where a mesh does not)."""
        if len(index) < 2:
            return [None] * len(bakes)
        before, after = (fans.normals(np.concatenate([np.asarray(points[k], np.float64)
                                                      for k in index]))
                         for points in ([reference for _, reference in skinned], outs))
        out: list = [None] * len(bakes)
        for n, k in enumerate(index):
            rows = slice(normal_rows[n], normal_rows[n + 1])
            out[k] = (before[rows], after[rows])
        return out

    def turned_normals(frame: int, skinned: list, outs: list, normals: list) -> list:
        """Per mesh, its skinned normals turned onto its corrected surface, in one pass over
        every mesh that follows and moved (None for the others, which finish on their own):
        the turn is row by row, so each mesh gets the bits its own turn gives."""
        from .normals import rotate_between

        moved = [k for k in index if normals[k] is not None and bakes[k].skinner.deforms
                 and bakes[k].turns(outs[k], skinned[k][1])]
        out: list = [None] * len(bakes)
        if not moved:
            return out
        values = [bakes[k].skinner.skinned_normals(frame).astype(np.float64) for k in moved]
        turned = rotate_between(np.concatenate(values),
                                *(np.concatenate([normals[k][side] for k in moved])
                                  for side in (0, 1)))
        rows = np.cumsum([0] + [len(v) for v in values])
        for n, k in enumerate(moved):
            out[k] = turned[rows[n]:rows[n + 1]]
        return out

    def bake_frame(frame: int) -> list[tuple[FrameDiagnostics | None, tuple | None]]:
        skinned = skinning.skin(frame)
        if not corrected:
            outs = [points for points, _ in skinned]
            return [bake.finish(frame, points, reference, normals=normals, placed=placed)
                    for bake, (points, reference), normals, placed in zip(
                        bakes, skinned, fan_normals(skinned, outs), skinning.placed(frame, outs))]
        bases = [points.astype(np.float64) for points, _ in skinned]
        bends = [bake.skinner.joint_bends(frame) for bake in bakes]
        losses = skinning.blend_loss(frame)
        rotations = [mesh.root_motion[frame, :3, :3] for mesh in meshes]
        if together:
            outs, diagnostics = correct_batch(batch, bases, options=solve_options,
                                              root_rotations=rotations, joint_bends=bends,
                                              blend_loss=losses)
        else:
            outs, diagnostics = map(list, zip(*(
                correct_frame(pre, base, options=solve_options, root_rotation=rotation,
                              joint_bends=bend, blend_loss=loss)
                for pre, base, rotation, bend, loss in zip(pres, bases, rotations, bends,
                                                           losses))))
        normals = fan_normals(skinned, outs)
        return [bake.finish(frame, out, reference, solved, fans, turned, placed, kernel)
                for bake, out, (kernel, reference), solved, fans, turned, placed in zip(
                    bakes, outs, skinned, diagnostics, normals,
                    turned_normals(frame, skinned, outs, normals), skinning.placed(frame, outs))]

    workers = frame_workers(options.threads) if corrected and frames > 1 else 1
    keep = options.report_frames if keep_frames is None else keep_frames
    checks = HarmChecks([bake.tracker for bake in bakes]) if corrected else None
    for frame, results in enumerate(_in_frame_order(bake_frame, frames, workers)):
        figures = (checks.add([moved for _, moved in results]) if checks is not None
                   else [None] * len(bakes))
        for bake, (solved, _), harm in zip(bakes, results, figures):
            bake.record(frame, solved, harm, keep)
            step()
    return [bake.result(options) for bake in bakes]


class _MeshBake:
    """One mesh's frames as they are baked: its skinning, written arrays and report."""

    def __init__(self, mesh: SkinnedMesh, options: BakeOptions, pre: Precomputed | None,
                 source: Path | None, skeleton: SkeletonFrames | None = None):
        # usd-core: only when frames are skinned
        from .skinning import NativeSkinner

        self.mesh, self.pre, self.source = mesh, pre, source
        settings = options.settings
        self.skinner = skinner = NativeSkinner(mesh, settings.skinning_method(
            mesh.skinning_method), skeleton)
        frames = len(mesh.times)
        self.points: list[np.ndarray | None] = [None] * frames
        self.extents = np.empty((frames, 2, 3), np.float32)
        self.normals: list[np.ndarray | None] | None = (
            None if mesh.normals is None else [None] * frames)
        self.follow = self.normals is not None and settings.normals == "follow" and (
            pre is not None or skinner.method == HYBRID)
        if self.follow:
            from .normals import smooth_fans

            # Per smooth vertex (one place, one authored normal), as a renderer sees the
            # surface: hard edges turn each side with its own faces, copies of one normal
            # turn together.
            place = (pre.weld_map if pre is not None
                     else np.unique(mesh.rest_points, axis=0, return_inverse=True)[1].ravel())
            self.fans = smooth_fans(mesh.face_vertex_counts, mesh.face_vertex_indices, place,
                                    mesh.normals, mesh.normals_interpolation == "faceVarying")
        self.report = MeshReport(
            prim_path=mesh.prim_path, kind=mesh.kind, points=mesh.num_points,
            faces=len(mesh.face_vertex_counts), frames=frames,
            skinning_method=skinner.method, corrected=pre is not None)
        self.tracker = None if pre is None else HarmTracker.of(
            pre.triangles, mesh.face_vertex_counts, mesh.face_vertex_indices, pre.weld_map)

    def turns(self, skinned: np.ndarray, reference: np.ndarray) -> bool:
        """Whether the frame's normals turn onto the baked surface: they follow it, and it is
        not the kernel's own."""
        return self.follow and not (skinned is reference or np.array_equal(skinned, reference))

    def finish(self, frame: int, skinned: np.ndarray, reference: np.ndarray,
               solved: FrameDiagnostics | None = None, normals: tuple | None = None,
               turned: np.ndarray | None = None, placed: tuple | None = None,
               kernel: np.ndarray | None = None
               ) -> tuple[FrameDiagnostics | None, tuple | None]:
        """Store the frame's points (corrected, with ``solved`` its diagnostics), extent and
        normals (``normals``: the smooth vertices' normals of the plain and baked surface,
        when worked out with other meshes'; ``turned``: the skeleton-space normals already
        turned onto it); returns the diagnostics and the welded (baked, plain, kernel) points for
        the look checks, which take frames in order (:class:`~volskin_cli.harm.HarmChecks`,
        over every mesh baked together), with the kernel's uncorrected ``kernel`` points
        welded too where they are not the plain ones. ``placed``: the
        points already in the mesh's space and their extent, with other meshes' (finite:
        :meth:`~volskin_cli.skinning.Skinning.placed`)."""
        # usd-core: only when frames are skinned
        from ._vt import in_vtarray
        from .skinning import compute_extent

        mesh, skinner = self.mesh, self.skinner
        turn, moved = None, None
        if solved is not None:
            own = (None if kernel is None or kernel is reference
                   or np.array_equal(kernel, reference) else kernel)
            moved = tuple(None if values is None else self._welded(np.asarray(values, np.float64))
                          for values in (skinned, reference, own))
        if turned is None and self.turns(skinned, reference):
            from .normals import rotate_between

            before, after = normals or (self.fans.normals(np.asarray(p, np.float64))
                                        for p in (reference, skinned))

            def turn(values):
                return rotate_between(values, before, after)
        if placed is None:
            self.points[frame] = skinner.mesh_space_frame(skinned, frame, reuse=True)
            self.extents[frame] = compute_extent(self.points[frame])
        else:
            self.points[frame], self.extents[frame] = placed
        if self.normals is not None:
            self.normals[frame] = in_vtarray(skinner.skin_normals(frame, turn, turned))
        # (the extent of finite points is finite)
        for name, values in (("points", None if placed else self.points),
                             ("normals", self.normals)):
            if values is not None and not np.isfinite(values[frame]).all():
                raise InputError(self.source, f"time {mesh.times[frame]:g}: skinned {name} "
                                 "are not finite (input values overflow)",
                                 prim=mesh.prim_path)
        return solved, moved

    def _welded(self, points: np.ndarray) -> np.ndarray:
        return points if self.pre.weld_is_identity else self.pre.weld_average @ points

    def record(self, frame: int, solved: FrameDiagnostics | None, harm: dict | None,
               keep: bool) -> None:
        if solved is not None:
            self.report.record(float(self.mesh.times[frame]), solved, harm, keep)

    def result(self, options: BakeOptions) -> tuple[MeshCache, MeshReport]:
        mesh, pre, report = self.mesh, self.pre, self.report
        if pre is None:
            return MeshCache(mesh=mesh, points=self.points, extents=self.extents,
                             normals=self.normals), report
        report.harm = harm_summary(self.tracker, mesh.times)
        report.left_alone = [{"shell": c, "reason": reason}
                             for c, reason in enumerate(pre.shell_left_alone) if reason]
        report.flat_zones = [pre.constraint_joints[z] for z in np.flatnonzero(pre.zone_flat)]
        report.regions = [
            {"region": r, "joint": joint, "faces": int((pre.face_regions == r).sum()),
             "pinned": bool(pre.region_pinned[r])}
            for r, joint in enumerate(pre.region_joints)]
        report.constraints = [
            {"constraint": c, "joint": joint, "faces": int((pre.face_constraints == c).sum()),
             "rest_volume": float(pre.rest_volumes[c]), "pinned": bool(pre.constraint_pinned[c]),
             "gamma_fallback": bool(pre.constraint_fallback[c])}
            for c, joint in enumerate(pre.constraint_joints)]
        return MeshCache(mesh=mesh, points=self.points, extents=self.extents,
                         normals=self.normals, face_regions=pre.face_regions,
                         face_zones=pre.face_constraints,
                         point_gamma=pre.gamma.astype(np.float32),
                         point_colors=debug_colors(pre, options.debug_colors)), report


def _in_frame_order(bake_frame: Callable[[int], tuple], frames: int,
                    workers: int) -> Iterator[tuple]:
    """``bake_frame`` of every frame, in frame order, on ``workers`` threads.

    Frames are independent (farm.md §2), so corrected ones share the cores: the compiled
    passes and numpy's array passes release the GIL. A plain bake, on one thread, runs them
    in place and never loads the thread pool (nor the logging it imports). At most two
    frames per thread are in flight, so what a frame hands on to the in-order checks (the
    moved points of every mesh it baked) does not pile up over a long shot.
    """
    if workers == 1:
        yield from map(bake_frame, range(frames))
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending: deque = deque()
        try:
            for frame in range(frames):
                pending.append(pool.submit(bake_frame, frame))
                if len(pending) > 2 * workers:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:  # a failed frame: the frames not started yet are not baked
            for future in pending:
                future.cancel()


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

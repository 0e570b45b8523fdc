"""Issue 26's "do no harm" table: every corpus character and a pose-stress suite, measured.

Run: ``python benchmarks/stress.py [--quick] [--characters NAMES] [--stress NAMES]
[--configs NAMES] [--seed N] [--seconds S] [--json FILE] [--markdown FILE] [--plot FILE]``.

Each configuration is baked by the real CLI (``python -m volskin_cli bake IN OUT.usdc``) and
read back with usd-core; every row is computed by ``harm_measures.py`` (which shares no code
with volskin's solver) on the welded points of every mesh, in skeleton space, against plain
skinning (``--method none``) and dual quaternions (``--method none --skinning dqs``) of the
same frames. A character passes a row when each of its meshes does.

The **pose-stress suite** drives a rig with smooth random joint rotations around its bind pose
(:func:`stress_gltf`, :func:`stress_usd`): band-limited noise (a few sinusoids of 0.25–1.5 Hz
per axis), seeded, at 24 fps, with bends of up to ±120° and twists of up to ±90° on a few
joints at once and up to ±25° on the others.

The corpus: the tubes of ``quality.py`` (twist, bend) and one that does both at once
(twistbend: a 180° twist on a 120° bend), the bundled samples, the Khronos
RiggedFigure and CesiumMan and the usd-wg RiggedFigure (``tests/data``), the Fox (Run, Walk,
Survey: ``tests/data/gltf/characters``) and BrainStem when ``../shared/samples-external`` has
it (its license keeps it out of the repository).
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import harm_measures as hm
import numpy as np
import quality_measures as qm
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "samples"))
from make_samples import Character as Tube  # noqa: E402
from make_samples import write_character  # noqa: E402

from volskin_cli.formats import ReadOptions, read_scene  # noqa: E402

DATA = REPO / "tests" / "data"
SHARED = REPO.parent / "shared" / "samples-external"
FPS = 24.0
BEND_DEGREES = 120.0
TWIST_DEGREES = 90.0
QUIET_DEGREES = 25.0  # the joints not picked to move much
PICKED = 3  # joints driven at full amplitude at once


@dataclass
class Source:
    """A corpus entry: a file and the bake arguments that pick its animation."""

    name: str
    path: Path | None  # None: generated (a tube)
    args: list[str] = field(default_factory=list)
    tube: dict | None = None
    optional: bool = False


CORPUS = {
    "twist": Source("twist", None, tube={"twist_degrees": 180.0, "bend_degrees": 0.0}),
    "bend": Source("bend", None, tube={"bend_degrees": 120.0}),
    # A forearm that twists as the elbow bends: both at the one joint, at once.
    "twistbend": Source("twistbend", None, tube={"twist_degrees": 180.0, "bend_degrees": 120.0}),
    "elbow": Source("elbow", REPO / "samples" / "elbow.usda"),
    "candy_wrapper": Source("candy_wrapper", REPO / "samples" / "candy_wrapper.usda"),
    "RiggedFigure": Source("RiggedFigure", DATA / "gltf" / "khronos" / "RiggedFigure.gltf"),
    "RiggedFigureUSD": Source("RiggedFigureUSD", DATA / "usd" / "usd-wg" / "RiggedFigure.usdz"),
    "CesiumMan": Source("CesiumMan", DATA / "gltf" / "khronos" / "CesiumMan.gltf"),
    "FoxRun": Source("FoxRun", DATA / "gltf" / "characters" / "Fox.glb", ["--animation", "Run"]),
    "FoxWalk": Source("FoxWalk", DATA / "gltf" / "characters" / "Fox.glb",
                      ["--animation", "Walk"]),
    "FoxSurvey": Source("FoxSurvey", DATA / "gltf" / "characters" / "Fox.glb",
                        ["--animation", "Survey"]),
    "BrainStem": Source("BrainStem", SHARED / "gltf" / "characters" / "BrainStem.glb",
                        optional=True),
}
STRESS = ("CesiumMan", "RiggedFigure", "RiggedFigureUSD", "FoxRun", "elbow")
CONFIGS = {"plain": ["--method", "none"], "DQS": ["--method", "none", "--skinning", "dqs"],
           "default": [], "rubber": ["--preset", "rubber"], "organic": ["--preset", "organic"],
           "isotropic": ["--preset", "isotropic"], "folds": ["--preset", "folds"]}


# ---------------------------------------------------------------------------------------------
# The pose-stress animation


def band_limited(rng: np.random.Generator, times: np.ndarray, waves: int = 3) -> np.ndarray:
    """(T,) smooth noise in [−1, 1]: a sum of ``waves`` sinusoids of 0.2–0.75 Hz with random
    phases and weights, scaled so its largest magnitude over ``times`` is 1 (at 120° that is
    at most about 24° a frame at 24 fps, a fast limb's speed)."""
    frequency = rng.uniform(0.2, 0.75, waves)
    phase = rng.uniform(0, 2 * np.pi, waves)
    weight = rng.uniform(0.5, 1.0, waves)
    signal = (weight[:, None] * np.sin(2 * np.pi * frequency[:, None] * times + phase[:, None])
              ).sum(axis=0)
    peak = np.abs(signal).max()
    return signal / peak if peak > 0 else signal


def stress_rotations(rng: np.random.Generator, bones: np.ndarray, times: np.ndarray,
                     movable: np.ndarray) -> np.ndarray:
    """(T, J, 4) unit quaternions (x, y, z, w) to apply in each joint's local frame: a bend
    about an axis perpendicular to the joint's bone (``bones`` (J, 3), local), then a twist
    about it. ``PICKED`` of the ``movable`` joints reach ±BEND/±TWIST, the others ±QUIET."""
    joints = len(bones)
    amplitude = np.full((joints, 2), QUIET_DEGREES)
    candidates = np.flatnonzero(movable)
    picked = rng.choice(candidates, size=min(PICKED, len(candidates)), replace=False)
    amplitude[picked] = (BEND_DEGREES, TWIST_DEGREES)
    out = np.zeros((len(times), joints, 4))
    out[..., 3] = 1.0
    for j in np.flatnonzero(movable):
        axis = bones[j] / np.linalg.norm(bones[j]) if np.linalg.norm(bones[j]) > 0 else (
            np.array([0.0, 1.0, 0.0]))
        side = np.cross(axis, [1.0, 0.0, 0.0])
        if np.linalg.norm(side) < 1e-3:
            side = np.cross(axis, [0.0, 0.0, 1.0])
        side /= np.linalg.norm(side)
        other = np.cross(axis, side)
        bend_a = np.radians(amplitude[j, 0]) * band_limited(rng, times)
        bend_b = np.radians(amplitude[j, 0]) * band_limited(rng, times)
        twist = np.radians(amplitude[j, 1]) * band_limited(rng, times)
        for t in range(len(times)):
            bend = Gf.Rotation(Gf.Vec3d(*side), np.degrees(bend_a[t])) * Gf.Rotation(
                Gf.Vec3d(*other), np.degrees(bend_b[t]))
            # The bend vector's length is capped at the amplitude: both axes at once stay
            # within ±BEND of straight.
            angle = np.hypot(bend_a[t], bend_b[t])
            if angle > np.radians(amplitude[j, 0]):
                bend = Gf.Rotation(bend.axis, np.degrees(np.radians(amplitude[j, 0])))
            q = (Gf.Rotation(Gf.Vec3d(*axis), np.degrees(twist[t])) * bend).GetQuat()
            out[t, j] = (*q.GetImaginary(), q.GetReal())
    return out


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (..., 4) quaternions (x, y, z, w): ``a b`` applies b, then a."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def stress_gltf(source: Path, target: Path, seed: int, seconds: float) -> Path:
    """A copy of the glTF ``source`` as ``target`` (.glb) whose only animation drives every
    joint of its first skin with :func:`stress_rotations` on its bind-pose rotation."""
    import pygltflib

    gltf = pygltflib.GLTF2().load(str(source))
    gltf.convert_buffers(pygltflib.BufferFormat.BINARYBLOB)
    blob = bytearray(gltf.binary_blob() or b"")
    joints = gltf.skins[0].joints
    children = {j: [c for c in (gltf.nodes[j].children or []) if c in joints] for j in joints}
    rest = np.array([gltf.nodes[j].rotation or [0.0, 0.0, 0.0, 1.0] for j in joints])
    bones = []
    for j in joints:
        kids = children[j]
        if kids:
            bones.append(np.mean([gltf.nodes[c].translation or [0, 0, 0] for c in kids], axis=0))
        else:
            # A leaf continues its parent's bone: its own offset, seen in its frame.
            offset = np.array(gltf.nodes[j].translation or [0.0, 1.0, 0.0])
            q = Gf.Quatd(rest[joints.index(j)][3], Gf.Vec3d(*rest[joints.index(j)][:3]))
            bones.append(np.array(Gf.Rotation(q).GetInverse().TransformDir(Gf.Vec3d(*offset))))
    bones = np.array(bones, dtype=float)
    times = np.arange(int(round(seconds * FPS)) + 1) / FPS
    rng = np.random.default_rng(seed)
    roots = {j for j in joints if not any(j in (gltf.nodes[p].children or []) for p in joints)}
    movable = np.array([j not in roots for j in joints])
    local = stress_rotations(rng, bones, times, movable)
    rotations = _quat_mul(rest[None], local).astype(np.float32)

    def add(data: np.ndarray, kind: str, minmax: bool = False) -> int:
        while len(blob) % 4:
            blob.append(0)
        gltf.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob),
                                                     byteLength=data.nbytes))
        blob.extend(data.tobytes())
        accessor = pygltflib.Accessor(bufferView=len(gltf.bufferViews) - 1,
                                      componentType=pygltflib.FLOAT, count=len(data), type=kind)
        if minmax:
            accessor.min, accessor.max = [float(data.min())], [float(data.max())]
        gltf.accessors.append(accessor)
        return len(gltf.accessors) - 1

    input_accessor = add(times.astype(np.float32), pygltflib.SCALAR, minmax=True)
    animation = pygltflib.Animation(name="stress", channels=[], samplers=[])
    for k, j in enumerate(joints):
        output = add(np.ascontiguousarray(rotations[:, k]), pygltflib.VEC4)
        animation.samplers.append(pygltflib.AnimationSampler(input=input_accessor, output=output,
                                                             interpolation="LINEAR"))
        animation.channels.append(pygltflib.AnimationChannel(
            sampler=len(animation.samplers) - 1,
            target=pygltflib.AnimationChannelTarget(node=j, path="rotation")))
    gltf.animations = [animation]
    gltf.buffers[0].byteLength = len(blob)
    gltf.set_binary_blob(bytes(blob))
    target = target.with_suffix(".glb")
    gltf.save_binary(str(target))
    return target


def stress_usd(source: Path, target: Path, seed: int, seconds: float) -> Path:
    """A flattened copy of the USD ``source`` as ``target`` (.usdc) whose every Skeleton is
    driven by a new SkelAnimation: its rest transforms with :func:`stress_rotations` applied
    in each joint's local frame, at 24 frames a second."""
    stage = Usd.Stage.Open(str(source))
    layer = stage.Flatten()
    out = Usd.Stage.Open(layer)
    frames = int(round(seconds * FPS))
    out.SetStartTimeCode(0)
    out.SetEndTimeCode(frames)
    out.SetTimeCodesPerSecond(FPS)
    out.SetFramesPerSecond(FPS)
    times = np.arange(frames + 1) / FPS
    rng = np.random.default_rng(seed)
    skeletons = [p for p in out.Traverse() if p.IsA(UsdSkel.Skeleton)]
    for number, prim in enumerate(skeletons):
        skeleton = UsdSkel.Skeleton(prim)
        topology = UsdSkel.Topology(skeleton.GetJointsAttr().Get())
        rest = np.array(skeleton.GetRestTransformsAttr().Get(), dtype=float)
        parents = np.array(topology.GetParentIndices())
        joints = len(rest)
        translations = rest[:, 3, :3]
        bones = np.zeros((joints, 3))
        for j in range(joints):
            kids = np.flatnonzero(parents == j)
            if len(kids):
                # The children's offsets are in this joint's frame (row vectors: p · M).
                bones[j] = translations[kids].mean(axis=0)
            elif parents[j] >= 0:
                bones[j] = translations[j] @ np.linalg.inv(rest[j, :3, :3])
        local = stress_rotations(rng, bones, times, parents >= 0)
        anim_path = prim.GetPath().AppendChild(f"volskinStress{number}")
        anim = UsdSkel.Animation.Define(out, anim_path)
        anim.GetJointsAttr().Set(skeleton.GetJointsAttr().Get())
        rest_rot = [Gf.Matrix4d(*m.ravel()).ExtractRotationQuat() for m in rest]
        scales = [Gf.Vec3h(*(float(np.linalg.norm(m[k, :3])) for k in range(3))) for m in rest]
        anim.GetTranslationsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*t) for t in translations]))
        anim.GetScalesAttr().Set(Vt.Vec3hArray(scales))
        for t in range(frames + 1):
            quats = []
            for j in range(joints):
                x, y, z, w = local[t, j]
                q = rest_rot[j] * Gf.Quatd(w, Gf.Vec3d(x, y, z))
                q = q.GetNormalized()
                quats.append(Gf.Quatf(q.GetReal(), Gf.Vec3f(q.GetImaginary())))
            anim.GetRotationsAttr().Set(Vt.QuatfArray(quats), t)
        UsdSkel.BindingAPI.Apply(prim).CreateAnimationSourceRel().SetTargets([anim_path])
    target = target.with_suffix(".usdc")
    out.GetRootLayer().Export(str(target))
    return target


# ---------------------------------------------------------------------------------------------
# Baking and reading back


def run_bake(source: Path, target: Path, args: list[str]) -> dict:
    """Bake with the real CLI; returns the report (a non-zero exit is an error here: the row
    "exit status and output" requires 0)."""
    report = target.with_suffix(".json")
    command = [sys.executable, "-m", "volskin_cli", "bake", str(source), str(target),
               "--report", str(report), "--report-frames", "--progress", "none", "--quiet",
               *args]
    result = subprocess.run(command, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if result.returncode != 0:
        raise SystemExit(f"stress: {' '.join(command)} exited {result.returncode}:\n"
                         f"{result.stderr}")
    data = json.loads(report.read_text())
    data["stderr"] = result.stderr
    return data


@dataclass
class MeshRig:
    """One mesh as the measures see it: welded, triangulated, in skeleton space."""

    prim_path: str
    mesh: object
    rep: np.ndarray
    weld_map: np.ndarray
    tris: np.ndarray
    tri_face: np.ndarray
    edges: np.ndarray
    rest: np.ndarray


def mesh_rigs(source: Path, args: list[str]) -> list[MeshRig]:
    """Every polygon mesh with skin influences in ``source``, read as the bake reads it."""
    options = {}
    if "--animation" in args:
        options["animation"] = args[args.index("--animation") + 1]
    scene = read_scene(source, ReadOptions(**options))
    rigs = []
    for mesh in scene.meshes:
        if not len(mesh.face_vertex_counts) or not mesh.influences_per_point:
            continue
        bind = mesh.bind_points()
        diag = float(np.linalg.norm(bind.max(axis=0) - bind.min(axis=0)))
        weld_map, rep = qm.weld(bind, 1e-6 * diag)
        tris, face = qm.triangulate(mesh.face_vertex_counts, mesh.face_vertex_indices)
        tris = weld_map[tris]
        keep = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 2] != tris[:, 0])
        tris, face = tris[keep], face[keep]
        rest = bind[rep]
        if hm.closed_volume(rest[None], tris)[0] < 0:
            tris = tris[:, ::-1].copy()
        edges = qm.polygon_edges(mesh.face_vertex_counts, weld_map[mesh.face_vertex_indices])
        rigs.append(MeshRig(mesh.prim_path, mesh, rep, weld_map, tris, face, edges, rest))
    return rigs


def read_points(stage: Usd.Stage, rig: MeshRig) -> np.ndarray:
    """(T, W, 3) the baked welded points in skeleton space, as stored (float32 values)."""
    prim = stage.GetPrimAtPath(rig.prim_path)
    if not prim or not prim.IsA(UsdGeom.Mesh):
        raise SystemExit(f"stress: {stage.GetRootLayer().identifier}: no mesh {rig.prim_path}")
    attr = UsdGeom.Mesh(prim).GetPointsAttr()
    mesh = rig.mesh
    points = np.array([attr.Get(t) for t in mesh.times], np.float64)[:, rig.rep]
    M = mesh.skel_to_mesh
    return np.einsum("tvi,tij->tvj", points - M[:, None, 3, :3], np.linalg.inv(M[:, :3, :3]))


def read_zones(stage: Usd.Stage, rig: MeshRig) -> np.ndarray | None:
    """(F,) each triangle's joint zone from the corrected bake's ``primvars:volskin:zone``."""
    primvar = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(rig.prim_path)).GetPrimvar("volskin:zone")
    if not primvar or not primvar.HasAuthoredValue():
        return None
    return np.asarray(primvar.Get(), np.int64)[rig.tri_face]


# ---------------------------------------------------------------------------------------------
# The rows


ROWS = [
    ("spike", "spike: largest |D| / local edge", "≤ max(2, 1.25 × DQS)"),
    ("spread", "spread: worst frame's p99 of |D| / local edge", "≤ max(0.5, 1.25 × DQS)"),
    ("pop", "pop: edge jitter of the output", "≤ max(1.5 × plain, plain + 0.25)"),
    ("zone", "zone made worse: |V/V₀ − 1| bake − plain, zones ≥ 0.5 %", "≤ 0.10"),
    ("flips", "flips: triangles turned > 90° against plain, worst frame",
     "≤ max(0.2 %, 1.5 × DQS)"),
    ("volume", "volume left / max(1e-4, 10 % of plain's change)", "≤ 1"),
]


def mesh_rows(rig: MeshRig, points: dict[str, np.ndarray], zones: np.ndarray | None) -> dict:
    """Per configuration, every row's value on one mesh (the references' own values too)."""
    plain = points["plain"]
    patches = hm.capped_patches(rig.tris, zones) if zones is not None else {}
    out = {}
    for name, x in points.items():
        ratio = hm.displacement_per_edge(x, plain, rig.edges)
        volume = hm.volume_left(x, plain, rig.rest, rig.tris)
        out[name] = {
            "spike": hm.spike(ratio), "spread": hm.spread(ratio),
            "pop": hm.edge_jitter(x, plain, rig.edges),
            "zone": hm.zones_made_worse(x, plain, rig.rest, patches)[0] if patches else 0.0,
            "flips": hm.flipped_share(x, plain, rig.tris),
            "volume": None if volume is None else volume[0],
            "finite": bool(np.isfinite(x).all()),
        }
    return out


def passes(row: str, value: float | None, refs: dict) -> bool:
    """The issue's limit for ``row`` given plain's and DQS's values on the same mesh."""
    if value is None:
        return True
    if row == "spike":
        return value <= max(2.0, 1.25 * refs["DQS"]["spike"])
    if row == "spread":
        return value <= max(0.5, 1.25 * refs["DQS"]["spread"])
    if row == "pop":
        plain = refs["plain"]["pop"]
        return value <= max(1.5 * plain, plain + 0.25)
    if row == "zone":
        return value <= 0.10
    if row == "flips":
        return value <= max(0.002, 1.5 * refs["DQS"]["flips"])
    if row == "volume":
        return value <= 1.0
    raise KeyError(row)


def evaluate(source: Path, args: list[str], configs: dict[str, list[str]], folder: Path,
             label: str) -> dict:
    """Bake ``source`` with every configuration and measure every mesh; returns, per config,
    each row's worst value over the meshes, whether every mesh passed it, and the bake's
    reported safety limits."""
    rigs = mesh_rigs(source, args)
    stages, reports = {}, {}
    for name, extra in {"plain": CONFIGS["plain"], "DQS": CONFIGS["DQS"], **configs}.items():
        target = folder / f"{label}.{name}.usdc"
        reports[name] = run_bake(source, target, [*args, *extra])
        stages[name] = Usd.Stage.Open(str(target))
    zone_stage = next((stages[n] for n in configs if n not in ("plain", "DQS")), None)
    result = {name: {"worst": {}, "pass": {}, "mesh": {}} for name in stages}
    for rig in rigs:
        points = {name: read_points(stage, rig) for name, stage in stages.items()}
        zones = read_zones(zone_stage, rig) if zone_stage is not None else None
        values = mesh_rows(rig, points, zones)
        for name, rows in values.items():
            entry = result[name]
            entry.setdefault("finite", True)
            entry["finite"] &= rows["finite"]
            for row, _, _ in ROWS:
                value = rows[row]
                ok = passes(row, value, values)
                entry["pass"][row] = entry["pass"].get(row, True) and ok
                if value is not None and value >= entry["worst"].get(row, -np.inf):
                    entry["worst"][row] = value
                    entry["mesh"][row] = rig.prim_path
    for name, entry in result.items():
        entry["warnings"] = [line for line in reports[name]["stderr"].splitlines()
                             if "warning" in line]
        entry["frames"] = len(rigs[0].mesh.times) if rigs else 0
    return result


def source_file(entry: Source, folder: Path) -> Path | None:
    if entry.tube is not None:
        spec = Tube(bones=2, rings=60, sides=48, blend=0.5, frames=24, length=2.0,
                    **entry.tube)
        return write_character(folder / f"{entry.name}.usda", spec)
    if entry.path is None or not entry.path.exists():
        return None
    return entry.path


def stress_source(entry: Source, folder: Path, seed: int, seconds: float) -> Path:
    path = source_file(entry, folder)
    target = folder / f"{entry.name}.stress{seed}"
    if path.suffix in (".gltf", ".glb"):
        return stress_gltf(path, target, seed, seconds)
    return stress_usd(path, target, seed, seconds)


# ---------------------------------------------------------------------------------------------
# The table


def _format(row: str, value) -> str:
    if value is None:
        return "–"
    if row == "flips":
        return f"{100 * value:.2f}%"
    return f"{value:.2f}"


def markdown(results: dict[str, dict], configs: list[str]) -> str:
    lines = ["| row | character | " + " | ".join(configs) + " | must be (each config) |",
             "|---|---|" + "---|" * len(configs) + "---|"]
    for row, label, must in ROWS:
        for character, result in results.items():
            cells = []
            for name in configs:
                entry = result[name]
                value = entry["worst"].get(row)
                mark = "" if name in ("plain", "DQS") else (
                    "" if entry["pass"].get(row, True) else " ✗")
                cells.append(_format(row, value) + mark)
            lines.append(f"| {label} | {character} | " + " | ".join(cells) + f" | {must} |")
    return "\n".join(lines) + "\n"


def compact_markdown(results: dict[str, dict], presets: list[str]) -> str:
    """A line per character: each row's default value with DQS's beside it (✗: fails), and
    the rows any other preset fails; stress seeds of one rig folded into their worst."""
    folded: dict[str, list[dict]] = {}
    for character, result in results.items():
        folded.setdefault(character.split(" stress ")[0] + (" (stress)" if " stress " in
                                                            character else ""),
                          []).append(result)
    head = ["character"] + [row for row, _, _ in ROWS] + ["other presets"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for character, group in folded.items():
        cells = [f"{character} ×{len(group)}" if len(group) > 1 else character]
        for row, _, _ in ROWS:
            worst = {}
            for config in ("default", "DQS"):
                values = [g[config]["worst"].get(row) for g in group]
                values = [v for v in values if v is not None]
                worst[config] = max(values) if values else None
            ok = all(g["default"]["pass"].get(row, True) for g in group)
            cells.append(f"{_format(row, worst['default'])} ({_format(row, worst['DQS'])})"
                         + ("" if ok else " ✗"))
        failing = {}
        for preset in presets:
            for row in sorted({r for g in group for r, ok in g[preset]["pass"].items()
                               if not ok}):
                failing.setdefault(row, []).append(preset)
        cells.append("; ".join(f"{row}: {', '.join(who)}" for row, who in failing.items())
                     or "all pass")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--characters", default=",".join(CORPUS))
    parser.add_argument("--stress", default=",".join(STRESS))
    parser.add_argument("--configs", default=",".join(c for c in CONFIGS
                                                      if c not in ("plain", "DQS")))
    parser.add_argument("--seed", type=int, default=[1, 2, 3], nargs="+")
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--compact", type=Path, help="a line per character (README)")
    parser.add_argument("--from-json", type=Path, help="redraw the tables of a saved run")
    args = parser.parse_args(argv)
    names = [n for n in args.characters.split(",") if n]
    stress = [n for n in args.stress.split(",") if n]
    configs = {n: CONFIGS[n] for n in args.configs.split(",") if n}
    columns = ["plain", "DQS", *configs]
    results: dict[str, dict] = {}
    started = time.perf_counter()
    if args.from_json:
        results = json.loads(args.from_json.read_text())
        columns = [c for c in ("plain", "DQS", *CONFIGS) if c in next(iter(results.values()))]
        configs = {c: CONFIGS[c] for c in columns if c not in ("plain", "DQS")}
        names = stress = []
    with tempfile.TemporaryDirectory(prefix="volskin-stress-") as tmp:
        folder = Path(tmp)
        for name in names:
            entry = CORPUS[name]
            path = source_file(entry, folder)
            if path is None:
                print(f"stress: {name}: {entry.path} not found, skipped", file=sys.stderr)
                continue
            print(f"stress: {name}", file=sys.stderr)
            results[name] = evaluate(path, entry.args, configs, folder, name)
        for name in stress:
            for seed in args.seed:
                entry = CORPUS[name]
                if source_file(entry, folder) is None:
                    continue
                print(f"stress: {name} stress seed {seed}", file=sys.stderr)
                path = stress_source(entry, folder, seed, args.seconds)
                results[f"{name} stress {seed}"] = evaluate(path, [], configs, folder,
                                                            f"{name}.stress{seed}")
    table = markdown(results, columns)
    machine = f"{platform.processor() or platform.machine()}, {platform.system()}"
    print(f"# stress.py, {time.strftime('%Y-%m-%d')}, {machine}, "
          f"{time.perf_counter() - started:.0f} s\n")
    print(table)
    failed = {c: sorted({f"{ch}:{row}" for ch, r in results.items()
                         for row, ok in r[c]["pass"].items() if not ok}) for c in configs}
    for name, items in failed.items():
        print(f"{name}: {'passes every row' if not items else 'fails ' + ', '.join(items)}")
    if args.json and not args.from_json:
        args.json.write_text(json.dumps(results, indent=1, default=float))
    if args.markdown:
        args.markdown.write_text(table)
    if args.compact:
        args.compact.write_text(compact_markdown(results, [c for c in configs
                                                            if c != "default"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

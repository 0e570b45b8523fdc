"""Read skinned animation from a USD stage into the neutral model, honouring all of UsdSkel.

Everything is resolved through UsdSkel's own queries (``UsdSkel.Cache``), exactly as
``UsdSkel.BakeSkinning`` does, so inherited bindings, ``skel:joints`` orders, constant (rigid)
influences, instance proxies and animation sources behave as the reference (usdskel.md §1, §5).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from functools import cached_property
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt

from ...errors import InputError, InputMissingError, native_message
from ...frames import MAX_FRAMES, STAGE, FrameSpecError, frame_cap_problem, stage_frames
from ...model import (
    CURVES,
    MAX_PRIMS,
    MESH,
    POINTS,
    SKINNING_METHODS,
    Placement,
    RigidPrim,
    Scene,
    SkinnedMesh,
    StageInfo,
    joint_cap_problem,
    prim_cap_problem,
)
from .looks import read_surface
from .primvars import read_corner_primvars
from .static import placement_of, read_geometry, read_static_prims

PREDICATE = Usd.TraverseInstanceProxies()
NORMAL_INTERPOLATIONS = (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying)
# Deeper prim hierarchies are refused before any native call that recurses over ancestors
# (XformCache, UsdSkel.Cache): 50k levels overflow the C++ stack.
MAX_PRIM_DEPTH = 1000
MISSING_LAYER_ERRORS = ("ErrorInvalidSublayerPath", "ErrorInvalidAssetPath",
                        "ErrorMutedAssetPath")
ANIMATION_ATTRIBUTES = ("translations", "rotations", "scales", "blendShapeWeights")


def open_stage(path: Path) -> Usd.Stage:
    """Open ``path`` as a USD stage, turning every failure into a one-line input error."""
    if not path.is_file():
        raise InputMissingError(path, "no such file")
    if not os.access(path, os.R_OK):
        raise InputMissingError(path, "cannot be read (permission denied)")
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Tf.ErrorException as error:
        raise InputError(path, f"not a readable USD file ({native_message(error)})") from None
    if stage is None:
        raise InputError(path, "not a readable USD file")
    return stage


def read_usd(path: Path, *, frames: Sequence[float] | str | None = None,
             max_frames: int = MAX_FRAMES, max_prims: int | None = MAX_PRIMS,
             allow_missing_layers: bool = False, scene_looks: bool = True) -> Scene:
    """Read every skinned prim under every SkelRoot of ``path``.

    ``frames``: time codes to sample; ``None`` uses the times ``UsdSkel.BakeSkinning`` bakes
    (refused past ``max_frames``), ``"stage"`` the stage's whole time codes. More skinned and
    rigid prims than ``max_prims`` are refused before any is read (None: no cap). A sublayer,
    reference or payload that cannot be found is an error (``InputMissingError``) unless
    ``allow_missing_layers``, then a warning. Any USD error while reading (a corrupt crate
    value) is bad input naming the file.
    """
    path = Path(path)
    stage = open_stage(path)
    warnings = _check_composition(path, stage, allow_missing_layers)
    frames = _requested_frames(path, stage, frames, max_frames)
    try:
        info = _stage_info(path, stage)
        meshes, rigid, static, static_warnings = _read_skinned(path, stage, frames,
                                                               max_frames, max_prims,
                                                               scene_looks)
        files = tuple(Path(layer.realPath) for layer in stage.GetUsedLayers() if layer.realPath)
    except Tf.ErrorException as error:
        raise InputError(path, f"USD error while reading ({native_message(error)})") from None
    if not meshes and not rigid:
        raise InputError(path, "nothing to bake: no skinned prim under a SkelRoot")
    return Scene(
        source=path, format="usd", meshes=tuple(meshes), rigid_prims=tuple(rigid),
        stage=info, files=files, warnings=tuple(warnings + static_warnings),
        static_prims=tuple(static),
    )


def _check_composition(path: Path, stage: Usd.Stage, allow_missing: bool) -> list[str]:
    """Missing layers (sublayers, references, payloads): an error, or warnings if allowed."""
    missing = [" ".join(str(error).split()).rstrip(".").removesuffix("; skipping")
               for error in stage.GetCompositionErrors()
               if type(error).__name__ in MISSING_LAYER_ERRORS]
    if missing and not allow_missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise InputMissingError(path, f"missing layer: {missing[0]}{more}; "
                                      "--allow-missing-layers bakes without it")
    return [f"missing layer ignored: {text}" for text in missing]


def _skinning_targets(path: Path, stage: Usd.Stage):
    """Per SkelRoot, the root and its checked (skeleton prim, skeleton query, skinning query)
    triples, resolved by UsdSkel as ``BakeSkinning`` resolves them."""
    cache = UsdSkel.Cache()
    roots = []
    for prim in stage.Traverse(PREDICATE):  # an iterative walk: safe at any depth
        if prim.GetPath().pathElementCount > MAX_PRIM_DEPTH:
            top = prim.GetPath().GetPrefixes()[2]
            raise InputError(path, f"prim hierarchy deeper than {MAX_PRIM_DEPTH} levels "
                                   f"(under {top})")
        if prim.IsA(UsdSkel.Root):
            roots.append(UsdSkel.Root(prim))
    for root in roots:
        cache.Populate(root, PREDICATE)
        targets = []
        for binding in cache.ComputeSkelBindings(root, PREDICATE):
            skel_query = cache.GetSkelQuery(binding.GetSkeleton())
            _check_skeleton(path, binding.GetSkeleton(), skel_query)
            targets.extend((binding.GetSkeleton().GetPrim(), skel_query, skinning_query)
                           for skinning_query in binding.GetSkinningTargets())
        yield root, targets


def _read_skinned(path: Path, stage: Usd.Stage, frames: Sequence[float] | None,
                  max_frames: int, max_prims: int | None, scene_looks: bool):
    """The skinned and rigid prims under every SkelRoot, then (with ``scene_looks``, for
    writers that rebuild the scene) their primvars and materials, every other mesh (placed at
    the first prim's times) and warnings for meshes left out."""
    meshes: list[SkinnedMesh] = []
    rigid: list[RigidPrim] = []
    images: dict | None = {} if scene_looks else None
    skinned: set[Sdf.Path] = set()
    groups = list(_skinning_targets(path, stage))
    problem = None if max_prims is None else prim_cap_problem(
        sum(len(targets) for _, targets in groups), max_prims)
    if problem:
        raise InputError(path, problem)
    for root, targets in groups:
        baked: set[Sdf.Path] = set()
        # What the prims of one SkelRoot have in common, worked out for the first that asks:
        # a skeleton's skinning transforms per time and stacked over the prims' times, an
        # XformCache per time, the ancestors' placements and whether they move (the many
        # meshes of one character each asked UsdSkel and the transforms again).
        shared: dict = {}
        for skel_prim, skel_query, skinning_query in targets:
            reader = _PrimReader(path, stage, skel_prim, skel_query, skinning_query, frames,
                                 max_frames, shared)
            kind = reader.kind()
            if kind == "rigid":
                rigid.append(reader.read_rigid(images))
            elif kind == "points":
                meshes.append(reader.read_points(images))
            else:
                continue
            baked.add(skinning_query.GetPrim().GetPath())
        _check_unbaked(path, root.GetPrim(), baked)
        skinned |= baked
    first = meshes[0] if meshes else rigid[0] if rigid else None
    static, warnings = ([], []) if first is None or images is None else read_static_prims(
        path, stage, PREDICATE, skinned, first.times, images)
    return meshes, rigid, static, warnings


def read_usd_times(path: Path, *, frames: Sequence[float] | str | None = None,
                   max_frames: int = MAX_FRAMES,
                   allow_missing_layers: bool = False) -> dict[str, np.ndarray]:
    """The time codes a bake samples per skinned or rigid prim, without sampling anything
    (``volskin plan``)."""
    path = Path(path)
    stage = open_stage(path)
    _check_composition(path, stage, allow_missing_layers)
    frames = _requested_frames(path, stage, frames, max_frames)
    times: dict[str, np.ndarray] = {}
    try:
        for _, targets in _skinning_targets(path, stage):
            for skel_prim, skel_query, skinning_query in targets:
                reader = _PrimReader(path, stage, skel_prim, skel_query, skinning_query,
                                     frames, max_frames)
                if reader.kind() is not None:
                    times[reader.prim_path] = reader.times
    except Tf.ErrorException as error:
        raise InputError(path, f"USD error while reading ({native_message(error)})") from None
    if not times:
        raise InputError(path, "nothing to bake: no skinned prim under a SkelRoot")
    return times


def _requested_frames(path: Path, stage: Usd.Stage, frames: Sequence[float] | str | None,
                      max_frames: int) -> Sequence[float] | None:
    """``frames``, with ``stage`` resolved to the stage's whole time codes."""
    if not (isinstance(frames, str) and frames == STAGE):
        return frames
    if not stage.HasAuthoredTimeCodeRange():
        raise InputError(path, "--frames stage: the stage has no startTimeCode/endTimeCode")
    try:
        return stage_frames(stage.GetStartTimeCode(), stage.GetEndTimeCode(), max_frames)
    except FrameSpecError as error:
        raise InputError(path, f"--frames stage: {error}") from None


def _check_unbaked(path: Path, root: Usd.Prim, baked: set[Sdf.Path]) -> None:
    """A prim with authored influences that UsdSkel left out of the bake is malformed, not
    "nothing to bake": name what is wrong with its influences."""
    for prim in Usd.PrimRange(root, PREDICATE):
        if prim.GetPath() in baked or not prim.IsA(UsdGeom.PointBased):
            continue
        binding = UsdSkel.BindingAPI(prim)
        if binding.GetJointIndicesPrimvar().HasAuthoredValue() or \
                binding.GetJointWeightsPrimvar().HasAuthoredValue():
            num_points = len(UsdGeom.PointBased(prim).GetPointsAttr().Get() or [])
            problem = _influence_problem(binding, num_points, Usd.TimeCode.EarliestTime())
            if problem:
                raise InputError(path, problem, prim=str(prim.GetPath()))


def _influence_problem(binding: UsdSkel.BindingAPI, num_points: int,
                       time: Usd.TimeCode) -> str | None:
    """Why a prim's joint influences cannot be used, in terms of its attributes, or None."""
    indices_pv, weights_pv = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
    if not (indices_pv.HasAuthoredValue() and weights_pv.HasAuthoredValue()):
        missing = "jointIndices" if not indices_pv.HasAuthoredValue() else "jointWeights"
        return f"primvars:skel:{missing} is missing while the other is authored"
    k_indices, k_weights = indices_pv.GetElementSize(), weights_pv.GetElementSize()
    if k_indices != k_weights:
        return (f"primvars:skel:jointWeights elementSize {k_weights} differs from "
                f"primvars:skel:jointIndices elementSize {k_indices}")
    if k_indices < 1:
        return f"primvars:skel:jointIndices elementSize {k_indices} is not positive"
    n_indices = len(indices_pv.Get(time) or [])
    n_weights = len(weights_pv.Get(time) or [])
    if n_indices != n_weights:
        return (f"primvars:skel:jointIndices has {n_indices} values but "
                f"primvars:skel:jointWeights has {n_weights}")
    constant = indices_pv.GetInterpolation() == UsdGeom.Tokens.constant
    expected = k_indices if constant else num_points * k_indices
    if n_indices != expected:
        what = "" if constant else f"{num_points} points × "
        return (f"primvars:skel:jointIndices has {n_indices} values for {what}"
                f"{k_indices} influences (expected {expected})")
    return None


def _stage_info(path: Path, stage: Usd.Stage) -> StageInfo:
    has_range = stage.HasAuthoredTimeCodeRange()
    rates = {"timeCodesPerSecond": stage.GetTimeCodesPerSecond(),
             "framesPerSecond": stage.GetFramesPerSecond(),
             "metersPerUnit": UsdGeom.GetStageMetersPerUnit(stage)}
    for name, value in rates.items():
        if not (np.isfinite(value) and value > 0):
            raise InputError(path, f"stage metadata {name} = {value:g} is not a positive "
                                   "finite number")
    for name, value in (("startTimeCode", stage.GetStartTimeCode()),
                        ("endTimeCode", stage.GetEndTimeCode())):
        if has_range and not np.isfinite(value):
            raise InputError(path, f"stage metadata {name} is not finite")
    return StageInfo(
        time_codes_per_second=stage.GetTimeCodesPerSecond(),
        frames_per_second=stage.GetFramesPerSecond(),
        start_time_code=stage.GetStartTimeCode() if has_range else None,
        end_time_code=stage.GetEndTimeCode() if has_range else None,
        up_axis=str(UsdGeom.GetStageUpAxis(stage)),
        meters_per_unit=UsdGeom.GetStageMetersPerUnit(stage),
    )


def _check_skeleton(path: Path, skeleton: UsdSkel.Skeleton,
                    skel_query: UsdSkel.SkeletonQuery) -> None:
    _check_value_types(path, skeleton.GetPrim())  # before any value reaches usd-core's API
    joints = skeleton.GetJointsAttr().Get() or []
    too_many = joint_cap_problem(len(joints))
    if too_many:
        raise InputError(path, f"joints: {too_many}", prim=str(skeleton.GetPath()))
    valid, reason = UsdSkel.Topology(joints).Validate()
    if not valid:
        raise InputError(path, f"invalid skeleton topology: {reason}", prim=str(skeleton.GetPath()))
    if not skel_query:
        raise InputError(path, "skeleton cannot be evaluated", prim=str(skeleton.GetPath()))
    prim = str(skeleton.GetPath())
    binds = skeleton.GetBindTransformsAttr().Get() or []
    if len(binds) != len(joints):
        raise InputError(
            path, f"bindTransforms has {0 if binds is None else len(binds)} entries for "
            f"{len(joints)} joints", prim=prim)
    bind_matrices = _matrices(binds)
    if not np.isfinite(bind_matrices).all():
        raise InputError(path, "bindTransforms are not finite", prim=prim)
    # Invertibility is the 3x3 part's (translations do not matter); Gf inverts anything
    # non-zero, so numerically singular matrices would only give huge transforms.
    with np.errstate(all="ignore"):
        singular_joints = np.flatnonzero(~(np.linalg.cond(bind_matrices[:, :3, :3]) <= 1e15)) \
            if len(bind_matrices) else []
    if len(singular_joints):
        singular = int(singular_joints[0])
        raise InputError(path, f"bindTransforms[{singular}] ({joints[singular]}) is singular",
                         prim=prim)
    rests = skeleton.GetRestTransformsAttr().Get() or []
    if not np.isfinite(_matrices(rests)).all():
        raise InputError(path, "restTransforms are not finite", prim=prim)
    anim = skel_query.GetAnimQuery()
    if anim:
        _check_animation(path, anim.GetPrim())


def _check_value_types(path: Path, prim: Usd.Prim) -> None:
    """Every authored schema attribute of ``prim`` holds a value of its schema's type: USD
    hands back whatever was authored (a string where points belong), so check before use."""
    definition = prim.GetPrimDefinition()
    for attr in prim.GetAuthoredAttributes():
        spec = definition.GetAttributeDefinition(attr.GetName())
        if not spec:
            continue
        value = attr.Get(Usd.TimeCode.EarliestTime())
        expected = spec.GetTypeName()
        if value is not None and not isinstance(value, type(expected.defaultValue)):
            raise InputError(path, f"{attr.GetName()} holds a {type(value).__name__} value, "
                                   f"expected {expected}", prim=str(prim.GetPath()))


def _check_animation(path: Path, prim: Usd.Prim) -> None:
    """Every authored value of a SkelAnimation's numeric attributes is finite (all samples)."""
    _check_value_types(path, prim)
    for name in ANIMATION_ATTRIBUTES:
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            continue
        for time in [Usd.TimeCode.Default(), *map(Usd.TimeCode, attr.GetTimeSamples())]:
            value = attr.Get(time)
            if value is None:
                continue
            values = np.asarray(value, np.float64)
            when = "default value" if time.IsDefault() else f"time {time.GetValue():g}"
            if not np.isfinite(values).all():
                raise InputError(path, f"{name} at {when} are not finite",
                                 prim=str(prim.GetPath()))
            if name == "rotations" and len(values):
                # UsdSkel turns quaternions into matrices in float: squared lengths past
                # float range give infinities (zero gives the identity, as it does natively).
                length = np.einsum("ij,ij->i", values, values)
                bad = int((length > 1e30).sum())
                if bad:
                    raise InputError(path, f"rotations at {when}: {bad} quaternions have "
                                           "overflowing length", prim=str(prim.GetPath()))


def _ancestors(prim: Usd.Prim):
    """``prim`` and its ancestors up to (not including) the pseudo-root, innermost first."""
    while prim and not prim.IsPseudoRoot():
        yield prim
        prim = prim.GetParent()




def _matrix(m: Gf.Matrix4d) -> np.ndarray:
    return np.array(m, dtype=np.float64).reshape(4, 4)


def _matrices(array) -> np.ndarray:
    return np.array(array, dtype=np.float64).reshape(-1, 4, 4)


class _PrimReader:
    """Samples one skinned prim of one skeleton instance over the bake's time codes."""

    def __init__(self, path: Path, stage: Usd.Stage, skel_prim: Usd.Prim,
                 skel_query: UsdSkel.SkeletonQuery, skinning_query: UsdSkel.SkinningQuery,
                 frames: Sequence[float] | None, max_frames: int = MAX_FRAMES,
                 shared: dict | None = None):
        """``shared``: what this prim works out that others of its SkelRoot also need
        (skinning transforms, transform caches and placements; see ``_read_skinned``), kept
        for them (None: not kept)."""
        self.path = path
        self.shared = shared
        self.max_frames = max_frames
        self.stage = stage
        # The bound skeleton as seen from this prim (an instance proxy inside instances; the
        # query itself is shared by every instance and points at the prototype).
        self.skel_prim = skel_prim
        self.skel_query = skel_query
        self.query = skinning_query
        self.prim = skinning_query.GetPrim()
        self.prim_path = str(self.prim.GetPath())
        self.times = (np.array(sorted(set(map(float, frames))), dtype=np.float64)
                      if frames is not None else np.array(self._bake_times(), dtype=np.float64))
        skel_joints = skel_query.GetJointOrder()
        own_joints = skinning_query.GetJointOrder()
        too_many = joint_cap_problem(len(own_joints or []))
        if too_many:
            raise InputError(path, f"skel:joints: {too_many}", prim=self.prim_path)
        self.joint_names = tuple(str(j) for j in (own_joints or skel_joints))
        self.mapper = skinning_query.GetJointMapper()
        _check_value_types(path, self.prim)
        for target in UsdSkel.BindingAPI(self.prim).GetBlendShapeTargetsRel().GetForwardedTargets():
            shape = stage.GetPrimAtPath(target)
            if shape:
                _check_value_types(path, shape)

    def error(self, problem: str) -> InputError:
        return InputError(self.path, problem, prim=self.prim_path)

    def _is_rigid(self) -> bool:
        return self.query.HasJointInfluences() and self.query.IsRigidlyDeformed()

    def is_point_based(self) -> bool:
        return self.prim.IsA(UsdGeom.PointBased)

    def kind(self) -> str | None:
        """"rigid", "points" (deformed point-based prim) or None (nothing to bake)."""
        if self._is_rigid():
            return "rigid"
        if self.is_point_based() and (self.query.HasJointInfluences()
                                      or self.query.HasBlendShapes()):
            return "points"
        return None

    # -- times ------------------------------------------------------------------------------
    def _bake_times(self) -> list[float]:
        """The time codes ``UsdSkel.BakeSkinning`` writes for this prim (usdskel.md §4)."""
        times: set[float] = set()
        anim = self.skel_query.GetAnimQuery()
        if anim:
            times.update(anim.GetJointTransformTimeSamples())
            times.update(anim.GetBlendShapeWeightTimeSamples())
        if self.query.HasJointInfluences():
            for primvar in (self.query.GetJointIndicesPrimvar(),
                            self.query.GetJointWeightsPrimvar()):
                times.update(primvar.GetTimeSamples())
            geom_bind = self.query.GetGeomBindTransformAttr()
            if geom_bind:
                times.update(geom_bind.GetTimeSamples())
        if self.prim.IsA(UsdGeom.PointBased):
            point_based = UsdGeom.PointBased(self.prim)
            times.update(point_based.GetPointsAttr().GetTimeSamples())
            times.update(point_based.GetNormalsAttr().GetTimeSamples())
        # Rigid prims follow their parent's world transform, deforming prims their own.
        mover = self.prim.GetParent() if self._is_rigid() else self.prim
        for prim in (mover, self.skel_prim):
            while prim and not prim.IsPseudoRoot():
                if prim.IsA(UsdGeom.Xformable):
                    times.update(UsdGeom.Xformable(prim).GetTimeSamples())
                prim = prim.GetParent()
        if not all(map(np.isfinite, times)):
            raise self.error("time samples of its skinning inputs are not finite")
        ordered = sorted(times)
        if len(ordered) > 1 and self.stage.HasAuthoredTimeCodeRange():
            times.update(self._playback_times(ordered[0], ordered[-1]))
            ordered = sorted(times)
        problem = frame_cap_problem(len(ordered), self.max_frames)
        if problem:
            raise self.error(f"default frame set: {problem}")
        return ordered or [Usd.TimeCode.Default().GetValue()]

    def _playback_times(self, first: float, last: float) -> list[float]:
        """The stage frames in ``[first, last]``, as the bake's loop computes them
        (``start + step·i``, i = 0 ..= int((end - start) / step + 1)), counted before built."""
        stage = self.stage
        start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
        step = stage.GetTimeCodesPerSecond() / stage.GetFramesPerSecond()
        if not all(map(np.isfinite, (start, end, step))):
            raise self.error("the stage's time code range or rate is not finite")
        if not (step > 0 and end >= start):
            return []
        count = float(np.floor((end - start) / step + 1)) + 1
        # Only the indices that land in [first, last], counted before any is built; the
        # list takes one spare index each side against rounding and is then filtered.
        low = max(0.0, float(np.ceil((first - start) / step)))
        high = min(count - 1, float(np.floor((last - start) / step)))
        if high < low:
            return []
        problem = frame_cap_problem(high - low + 1, self.max_frames)
        if problem:
            raise self.error(f"default frame set: {problem}")
        indices = np.arange(max(low - 1, 0), min(high + 1, count - 1) + 1, dtype=np.float64)
        playback = start + step * indices
        return [float(t) for t in playback if first <= t <= last]

    @cached_property
    def sample_times(self) -> list[Usd.TimeCode]:
        return [Usd.TimeCode(float(t)) for t in self.times]

    # -- transforms -------------------------------------------------------------------------
    def _skinning_xforms(self, time: Usd.TimeCode) -> tuple[Vt.Matrix4dArray, np.ndarray]:
        """Skinning transforms in this prim's joint order, plus the first root's (skel order)."""
        key = (self.skel_query, time)  # a TimeCode: the default time matches itself
        kept = None if self.shared is None else self.shared.get(key)
        xforms, root = kept or self._skel_xforms(time)
        if self.shared is not None and kept is None:
            self.shared[key] = (xforms, root)
        if self.mapper is not None:
            xforms = self.mapper.RemapTransforms(xforms, Vt.Matrix4dArray(len(self.joint_names)))
        return xforms, root

    def _skel_xforms(self, time: Usd.TimeCode) -> tuple[Vt.Matrix4dArray, np.ndarray]:
        """The skeleton's skinning transforms (its joint order), checked, and its first
        root's."""
        xforms = self.skel_query.ComputeSkinningTransforms(time)
        skel_joints = len(self.skel_query.GetJointOrder())
        if len(xforms) != skel_joints:
            rests = len(UsdSkel.Skeleton(self.skel_prim).GetRestTransformsAttr().Get() or [])
            raise InputError(self.path, f"restTransforms has {rests} entries for {skel_joints} "
                             "joints and the animation does not drive every joint",
                             prim=str(self.skel_prim.GetPath()))
        if not np.isfinite(_matrices(xforms)).all():
            raise InputError(self.path, f"skinning transforms at time {time.GetValue():g} are "
                             "not finite (animation or rest values overflow)",
                             prim=str(self.skel_prim.GetPath()))
        return xforms, _matrix(xforms[0]) if len(xforms) else np.eye(4)

    def _world(self, xf_cache: UsdGeom.XformCache, prim: Usd.Prim, *,
               invertible: bool = False) -> Gf.Matrix4d:
        """``prim``'s world transform, refused when not finite (naming the ancestor whose
        xformOps are) or, where points are written in its space, singular."""
        world = xf_cache.GetLocalToWorldTransform(prim)
        time = xf_cache.GetTime()
        if not np.isfinite(_matrix(world)).all():
            culprit = prim
            for ancestor in _ancestors(prim):
                local = UsdGeom.Xformable(ancestor).GetLocalTransformation(time) \
                    if ancestor.IsA(UsdGeom.Xformable) else Gf.Matrix4d(1)
                if not np.isfinite(_matrix(local)).all():
                    culprit = ancestor
                    break
            raise InputError(self.path, f"xformOps at time {time.GetValue():g} are not finite",
                             prim=str(culprit.GetPath()))
        if invertible and world.GetDeterminant() == 0:
            raise InputError(self.path, f"world transform at time {time.GetValue():g} is "
                             "singular (zero scale): its points have no own space",
                             prim=str(prim.GetPath()))
        return world

    # -- rigid prims ------------------------------------------------------------------------
    def read_rigid(self, images: dict | None) -> RigidPrim:
        """The prim's transforms; its mesh (if it is one) and placement for writers that
        rebuild the scene (``images``: texture files read so far; None: not wanted)."""
        self._check_joint_index_range()
        locals_ = []
        for time in self.sample_times:
            xforms, _ = self._skinning_xforms(time)
            xf_cache = UsdGeom.XformCache(time)
            skinned = self.query.ComputeSkinnedTransform(xforms, time)
            if skinned is None:
                raise self.error("rigid skinning failed (joint index out of range?)")
            skel_world = self._world(xf_cache, self.skel_prim)
            parent = self.prim.GetParent()
            parent_world = (self._world(xf_cache, parent, invertible=True)
                            if parent and not parent.IsPseudoRoot() else Gf.Matrix4d(1))
            locals_.append(_matrix(skinned * skel_world * parent_world.GetInverse()))
        placement = self._placement()
        chain = placement.local_xforms.copy()
        chain[-1] = locals_
        geometry = read_geometry(self.path, self.prim, self.sample_times[0], images) \
            if images is not None and self.prim.IsA(UsdGeom.Mesh) else None
        return RigidPrim(prim_path=self.prim_path, times=self.times,
                         local_xforms=np.array(locals_),
                         placement=Placement(paths=placement.paths, local_xforms=chain),
                         geometry=geometry)

    # -- point-based prims ------------------------------------------------------------------
    def read_points(self, images: dict | None) -> SkinnedMesh:
        """The prim as a ``SkinnedMesh``; ``images``: texture files read so far, shared
        between prims (None: primvars and materials are not wanted)."""
        point_based = UsdGeom.PointBased(self.prim)
        method = str(self.query.GetSkinningMethod())
        if method not in SKINNING_METHODS:
            raise self.error(f"skel:skinningMethod {method!r} is not one of "
                             f"{', '.join(SKINNING_METHODS)}")
        first = self.sample_times[0]
        rest = point_based.GetPointsAttr().Get(first)
        if rest is None or len(rest) == 0:
            raise self.error("has no points")
        rest_points = np.array(rest, dtype=np.float32)
        num_points = len(rest_points)
        joint_indices, joint_weights = self._influences(num_points, first)
        self._validate(rest_points, joint_indices, joint_weights)
        self._check_joint_index_range()

        kind, counts, face_indices = self._topology(num_points)
        normals, interpolation = self._normals(num_points, len(face_indices))
        binds, skel_to_mesh, posed, posed_normals = [], [], [], []
        deformer = _BlendShapeDeformer.create(self.query, self.skel_query)
        time_varying_points = point_based.GetPointsAttr().ValueMightBeTimeVarying()
        normals_attr = point_based.GetNormalsAttr()
        xforms, roots = self._skinning_frames()
        bind_attr = self.query.GetGeomBindTransformAttr()
        bind_varies = bool(bind_attr) and bind_attr.ValueMightBeTimeVarying()
        placed_varies = self._moves(self.skel_prim) or self._moves(self.prim)
        for time, xf_cache in zip(self.sample_times, self._xform_caches()):
            if joint_indices.shape[1]:
                # What cannot vary in time is read at the first time only (most characters:
                # 200 parts x 240 frames asked 96,000 world transforms of static prims).
                if bind_varies or not binds:
                    binds.append(_matrix(self.query.GetGeomBindTransform(time)))
                    if not np.isfinite(binds[-1]).all():
                        raise self.error(f"primvars:skel:geomBindTransform at time "
                                         f"{time.GetValue():g} is not finite")
                else:
                    binds.append(binds[0])
                if placed_varies or not skel_to_mesh:
                    s2g = (self._world(xf_cache, self.skel_prim)
                           * self._world(xf_cache, self.prim, invertible=True).GetInverse())
                    skel_to_mesh.append(_matrix(s2g))
                else:
                    skel_to_mesh.append(skel_to_mesh[0])
            else:  # blend shapes only: the bake leaves the points in the prim's space
                binds.append(np.eye(4))
                skel_to_mesh.append(np.eye(4))
            if deformer is not None or time_varying_points:
                points = point_based.GetPointsAttr().Get(time)
                if len(points) != num_points:
                    raise self.error("time-sampled points change the point count")
                if not np.isfinite(np.asarray(points, np.float32)).all():
                    raise self.error(f"points at time {time.GetValue():g} are not finite")
                posed.append(deformer.points(points, time) if deformer
                             else np.array(points, np.float32))
                if not np.isfinite(posed[-1]).all():
                    raise self.error(f"blend shape offsets at time {time.GetValue():g} are "
                                     "not finite")
            if normals is not None and (
                    (deformer is not None and deformer.has_normal_offsets)
                    or normals_attr.ValueMightBeTimeVarying()):
                frame_normals = normals_attr.Get(time)
                if len(frame_normals) != len(normals):
                    raise self.error("time-sampled normals change their count")
                posed_normals.append(deformer.normals(frame_normals, time) if deformer
                                     else np.array(frame_normals, np.float32))
                if not np.isfinite(posed_normals[-1]).all():
                    raise self.error(f"normals at time {time.GetValue():g} are not finite")

        return SkinnedMesh(
            prim_path=self.prim_path, kind=kind, rest_points=rest_points,
            face_vertex_counts=counts, face_vertex_indices=face_indices,
            joint_names=self.joint_names, joint_parents=self._joint_parents(),
            joint_indices=joint_indices, joint_weights=joint_weights,
            joint_bind_xforms=self._joint_bind_xforms(),
            skinning_method=method, times=self.times,
            skinning_xforms=xforms, geom_bind=np.array(binds),
            skel_to_mesh=np.array(skel_to_mesh), root_motion=roots,
            posed_rest_points=np.array(posed) if posed else None,
            normals=normals, normals_interpolation=interpolation,
            posed_rest_normals=np.array(posed_normals) if posed_normals else None,
            placement=self._placement(),
            primvars=() if kind != MESH or images is None else read_corner_primvars(
                self.prim, counts, face_indices, num_points, first, self.error),
            surface=None if images is None else read_surface(self.prim, images),
        )

    def _placement(self) -> Placement:
        return placement_of(self.prim, self.sample_times, self._xform_caches(),
                            self.shared)

    def _moves(self, prim: Usd.Prim) -> bool:
        """Whether ``prim``'s world transform may change in time: an ancestor's (or its own)
        xformOps have several time samples, up to the nearest that resets the transform
        stack. Kept per ancestor for the other prims read with this one."""
        for link in _ancestors(prim):
            if not link.IsA(UsdGeom.Xformable):
                continue
            key = ("moves", link.GetPath())
            varies = None if self.shared is None else self.shared.get(key)
            if varies is None:
                varies = UsdGeom.Xformable(link).TransformMightBeTimeVarying()
                if self.shared is not None:
                    self.shared[key] = varies
            if varies:
                return True
            if UsdGeom.Xformable(link).GetResetXformStack():
                return False
        return False

    def _xform_caches(self) -> list[UsdGeom.XformCache]:
        """One ``UsdGeom.XformCache`` per sample time, shared with the other prims read with
        this one: a cache remembers the ancestors' world transforms it has computed, and the
        meshes of one character share most of their ancestors."""
        if self.shared is None:
            return [UsdGeom.XformCache(time) for time in self.sample_times]
        caches = []
        for time in self.sample_times:
            key = ("xform cache", time)  # a TimeCode: the default time (NaN) matches itself
            if key not in self.shared:
                self.shared[key] = UsdGeom.XformCache(time)
            caches.append(self.shared[key])
        return caches

    def _skinning_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """(T, J, 4, 4) skinning transforms and (T, 4, 4) first-root transforms at the sample
        times, read-only; one pair of arrays for every prim of a skeleton that takes its
        joint order (each mesh of a 200-part character held its own 1.5 MB copy)."""
        key = ((self.skel_query, tuple(self.sample_times)) if self.mapper is None
               else None)
        kept = None if key is None or self.shared is None else self.shared.get(key)
        if kept is None:
            xforms, roots = [], []
            for time in self.sample_times:
                frame_xforms, root = self._skinning_xforms(time)
                xforms.append(_matrices(frame_xforms))
                roots.append(root)
            kept = (np.array(xforms), np.array(roots))
            for array in kept:
                array.flags.writeable = False
            if key is not None and self.shared is not None:
                self.shared[key] = kept
        return kept

    def _influences(self, num_points: int, time: Usd.TimeCode) -> tuple[np.ndarray, np.ndarray]:
        """(V, K) indices and weights; K = 0 for prims deformed by blend shapes only."""
        if not self.query.HasJointInfluences():
            return np.zeros((num_points, 0), np.int32), np.zeros((num_points, 0), np.float32)
        k = self.query.GetNumInfluencesPerComponent()
        problem = _influence_problem(UsdSkel.BindingAPI(self.prim), num_points, time)
        if problem:
            raise self.error(problem)
        try:
            result = self.query.ComputeVaryingJointInfluences(num_points, time)
        except Tf.ErrorException as error:
            raise self.error(f"joint influences cannot be read ({native_message(error)})") from None
        indices, weights = result if result is not None else (None, None)
        if indices is None or weights is None or k < 1 or len(indices) != num_points * k:
            raise self.error("joint influences do not match the point count")
        indices = np.array(indices, dtype=np.int32).reshape(num_points, k)
        weights = np.array(weights, dtype=np.float32).reshape(num_points, k)
        # Unused slots (weight 0) may hold any index, as in glTF: they name joint 0.
        indices[(weights == 0) & ((indices < 0) | (indices >= len(self.joint_names)))] = 0
        return indices, weights

    def _validate(self, points: np.ndarray, indices: np.ndarray, weights: np.ndarray) -> None:
        if not np.isfinite(points).all():
            bad = int((~np.isfinite(points)).any(axis=1).sum())
            raise self.error(f"{bad} points are not finite")
        if not np.isfinite(weights).all():
            raise self.error(f"{int((~np.isfinite(weights)).sum())} joint weights are not finite")
        if (weights < 0).any():
            raise self.error(f"{int((weights < 0).sum())} joint weights are negative")
        used = weights != 0
        bad = used & ((indices < 0) | (indices >= len(self.joint_names)))
        if bad.any():
            worst = int(indices[bad].max() if (indices[bad] >= 0).all() else indices[bad].min())
            raise self.error(
                f"joint index {worst} out of range for {len(self.joint_names)} joints "
                f"({int(bad.any(axis=1).sum())} points)")

    def _check_joint_index_range(self) -> None:
        """Every used influence (weight not 0) names a joint of the prim's joint order, at
        every time its influences are authored: UsdSkel only warns, and skins a rigid prim or
        a point with a joint index out of range by nothing."""
        if not self.query.HasJointInfluences():
            return
        indices_pv = self.query.GetJointIndicesPrimvar()
        weights_pv = self.query.GetJointWeightsPrimvar()
        times = sorted({*indices_pv.GetTimeSamples(), *weights_pv.GetTimeSamples()})
        count = len(self.joint_names)
        for time in [Usd.TimeCode.Default(), *map(Usd.TimeCode, times)]:
            indices = np.asarray(indices_pv.Get(time) or [], np.int64)
            weights = np.asarray(weights_pv.Get(time) or [], np.float64)
            used = weights != 0 if len(weights) == len(indices) else np.ones(len(indices), bool)
            bad = used & ((indices < 0) | (indices >= count))
            if bad.any():
                worst = int(indices[bad][np.argmax(np.abs(indices[bad]))])
                at = "" if time.IsDefault() else f" at time {time.GetValue():g}"
                raise self.error(f"primvars:skel:jointIndices{at}: joint index {worst} out of "
                                 f"range for {count} joints ({int(bad.sum())} influences)")

    def _topology(self, num_points: int) -> tuple[str, np.ndarray, np.ndarray]:
        if self.prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(self.prim)
            counts = np.array(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int32)
            indices = np.array(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int32)
            if counts.sum(dtype=np.int64) != len(indices) or (counts < 0).any():
                raise self.error("faceVertexCounts do not add up to faceVertexIndices")
            outside = (indices < 0) | (indices >= num_points)
            if outside.any():
                raise self.error(f"faceVertexIndices: {int(outside.sum())} indices outside "
                                 f"0..{num_points - 1} (e.g. {int(indices[outside][0])})")
            return MESH, counts, indices
        if self.prim.IsA(UsdGeom.Curves):
            counts = UsdGeom.Curves(self.prim).GetCurveVertexCountsAttr().Get() or []
            return CURVES, np.array(counts, dtype=np.int32), np.zeros(0, np.int32)
        return POINTS, np.zeros(0, np.int32), np.zeros(0, np.int32)

    def _normals(self, num_points: int, num_face_vertices: int):
        """Authored normals the bake would skin (vertex/varying, faceVarying on a Mesh)."""
        if not self.prim.IsA(UsdGeom.PointBased):
            return None, None
        attr = UsdGeom.PointBased(self.prim).GetNormalsAttr()
        if not attr.HasAuthoredValue():
            return None, None
        interpolation = UsdGeom.PointBased(self.prim).GetNormalsInterpolation()
        allowed = NORMAL_INTERPOLATIONS + (
            (UsdGeom.Tokens.faceVarying,) if self.prim.IsA(UsdGeom.Mesh) else ())
        if interpolation not in allowed:
            return None, None
        normals = attr.Get(self.sample_times[0])
        if normals is None:
            return None, None
        expected = num_face_vertices if interpolation == UsdGeom.Tokens.faceVarying else num_points
        if len(normals) != expected:
            raise self.error(f"{len(normals)} normals for {expected} {interpolation} elements")
        normals = np.array(normals, dtype=np.float32)
        if not np.isfinite(normals).all():
            raise self.error(f"{int((~np.isfinite(normals)).any(axis=1).sum())} normals are "
                             "not finite")
        return normals, str(interpolation)

    def _joint_parents(self) -> np.ndarray:
        position = {name: i for i, name in enumerate(self.joint_names)}
        parents = []
        for name in self.joint_names:
            parent = str(Sdf.Path(name).GetParentPath())
            parents.append(position.get(parent, -1))
        return np.array(parents, dtype=np.int32)

    def _joint_bind_xforms(self) -> np.ndarray:
        binds = self.skel_query.GetJointWorldBindTransforms()
        if self.mapper is not None:
            binds = self.mapper.RemapTransforms(binds, Vt.Matrix4dArray(len(self.joint_names)))
        return _matrices(binds)



class _BlendShapeDeformer:
    """Blend shapes (with in-betweens) applied in rest space before skinning (usdskel.md §1).

    Points use ``BlendShapeQuery.ComputeDeformedPoints``; normals replay what the C++
    ``ComputeDeformedNormals`` does (not wrapped in Python): the same weighted offsets with the
    shapes' normal offsets, then ``GfVec3f::Normalize``.
    """

    def __init__(self, query: UsdSkel.SkinningQuery, skel_query: UsdSkel.SkeletonQuery):
        prim = query.GetPrim()
        self.anim = skel_query.GetAnimQuery()
        self.blend_query = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
        self.mapper = query.GetBlendShapeMapper()
        self.shape_count = len(query.GetBlendShapeOrder() or [])
        self.point_indices = self.blend_query.ComputeBlendShapePointIndices()
        self.point_offsets = self.blend_query.ComputeSubShapePointOffsets()
        self.normal_offsets = self._sub_shape_normal_offsets()
        self.has_normal_offsets = any(len(o) for o in self.normal_offsets)

    @classmethod
    def create(cls, query: UsdSkel.SkinningQuery, skel_query: UsdSkel.SkeletonQuery):
        return cls(query, skel_query) if query.HasBlendShapes() else None

    def _sub_shape_normal_offsets(self) -> list[Vt.Vec3fArray]:
        query = self.blend_query
        offsets = []
        primary_seen: set[int] = set()
        for sub in range(query.GetNumSubShapes()):
            inbetween = query.GetInbetween(sub)
            if inbetween:
                offsets.append(inbetween.GetNormalOffsets() or Vt.Vec3fArray())
                continue
            shape_index = query.GetBlendShapeIndex(sub)
            # Non-inbetween sub-shapes come as (null at weight 0, primary at weight 1).
            if shape_index in primary_seen:
                attr = query.GetBlendShape(shape_index).GetNormalOffsetsAttr()
                offsets.append(attr.Get() or Vt.Vec3fArray())
            else:
                primary_seen.add(shape_index)
                offsets.append(Vt.Vec3fArray())
        return offsets

    def _sub_weights(self, time: Usd.TimeCode):
        weights = self.anim.ComputeBlendShapeWeights(time) if self.anim else None
        if weights is None or len(weights) == 0:
            return None
        if self.mapper is not None:
            weights = self.mapper.Remap(weights, Vt.FloatArray(self.shape_count))
        return self.blend_query.ComputeSubShapeWeights(weights)

    def points(self, points, time: Usd.TimeCode) -> np.ndarray:
        deformed = Vt.Vec3fArray(points)
        sub = self._sub_weights(time)
        if sub is not None:
            self.blend_query.ComputeDeformedPoints(*sub, self.point_indices,
                                                   self.point_offsets, deformed)
        return np.array(deformed, np.float32)

    def normals(self, normals, time: Usd.TimeCode) -> np.ndarray:
        deformed = Vt.Vec3fArray(normals)
        sub = self._sub_weights(time)
        if sub is None or not self.has_normal_offsets:
            return np.array(deformed, np.float32)
        self.blend_query.ComputeDeformedPoints(*sub, self.point_indices,
                                               self.normal_offsets, deformed)
        return _gf_normalize(np.array(deformed, np.float32))


def _gf_normalize(vectors: np.ndarray) -> np.ndarray:
    """``GfVec3f::Normalize``: float32 length, then a double reciprocal multiply."""
    x, y, z = vectors[:, 0], vectors[:, 1], vectors[:, 2]
    length = np.sqrt(x * x + y * y + z * z, dtype=np.float32)
    length = np.where(length > np.float32(1e-10), length, np.float32(1e-10))
    return (vectors.astype(np.float64) * (1.0 / length.astype(np.float64))[:, None]).astype(
        np.float32)

"""What a bake did, as data: the CLI prints its summary and writes it as ``--report`` JSON."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .solver import FrameDiagnostics

# What ``--fail-on`` can turn into a non-zero exit: the summary's count each one reads.
QC_CHECKS = ("flips", "unconverged", "uncorrected", "harm")
ILL_POSED = "ill-posed: "  # the reason's prefix for what the precompute leaves alone


@dataclass
class MeshReport:
    prim_path: str
    kind: str
    points: int
    faces: int
    frames: int
    skinning_method: str
    corrected: bool = False
    uncorrected_reason: str | None = None
    regions: list[dict] = field(default_factory=list)
    constraints: list[dict] = field(default_factory=list)
    per_frame: list[dict] = field(default_factory=list)
    output: dict = field(default_factory=dict)  # what the writer chose (glTF correctives)
    # The look checks (volskin_cli.harm): per figure the worst value and its time, and the
    # frames where a figure passed its limit.
    harm: dict = field(default_factory=dict)
    # What the precompute left as skinned (method.md §4.7): shells with why, and flat zones.
    left_alone: list[dict] = field(default_factory=list)
    flat_zones: list[str] = field(default_factory=list)
    # The worst of each figure over the frames, and the frames where a check fired (the first
    # LISTED of each); ``per_frame`` holds every frame's detail only when asked for.
    quality: dict = field(default_factory=lambda: empty_quality())

    def record(self, time: float, solved: FrameDiagnostics, harm: dict, keep: bool) -> None:
        """Fold one corrected frame's diagnostics into :attr:`quality` (and keep them whole,
        as JSON, in :attr:`per_frame` with ``keep``; only then are they turned into dicts:
        a character of many small meshes made thousands a second)."""
        if keep:
            self.per_frame.append({"time": time, **solved.to_dict(), "harm": harm})
        q = self.quality
        q["flipped_faces"] += solved.flipped_faces
        # A frame left as skinned (within float32 noise of its rest volumes) ran no
        # iteration: its solver flag says unconverged, but nothing was attempted.
        if not solved.converged and solved.iterations > 0:
            _count(q, "unconverged", {"time": time})
        ratio = solved.max_displacement_ratio
        if ratio > q["max_displacement_per_edge"]["ratio"]:
            q["max_displacement_per_edge"] = {"time": time, "ratio": ratio}
        for region in solved.constraints:
            where = {"time": time, "joint": region.joint}
            if not region.corrected:
                if not (region.reason or "").startswith(ILL_POSED):
                    _count(q, "uncorrected", {**where, "reason": region.reason})
                continue
            after = _finite(abs(region.rel_error_after))
            if region.limited:
                _count(q, "limited", {**where, "rel_error_after": after})
                q["largest_limited_residual"] = max(q["largest_limited_residual"], after)
                continue
            before = _finite(abs(region.rel_error_before))
            if before >= q["worst_volume_error_before"]["rel_error"]:
                q["worst_volume_error_before"] = {**where, "rel_error": before}
            if after >= q["worst_volume_error_after"]["rel_error"]:
                q["worst_volume_error_after"] = {**where, "rel_error": after}


def _finite(value: float) -> float:
    """A volume error as the report keeps it: 0 where it is not finite (V̄ = 0)."""
    return value if math.isfinite(value) else 0.0


LISTED = 20  # frames listed per kind of check that fired, per mesh


def empty_quality() -> dict:
    return {"flipped_faces": 0, "unconverged_frames": 0, "unconverged": [],
            "uncorrected_constraint_frames": 0, "uncorrected": [],
            "limited_volume_frames": 0, "limited": [], "largest_limited_residual": 0.0,
            "max_displacement_per_edge": {"ratio": 0.0},
            "worst_volume_error_before": {"rel_error": 0.0},
            "worst_volume_error_after": {"rel_error": 0.0}}


_COUNTS = {"unconverged": "unconverged_frames", "uncorrected": "uncorrected_constraint_frames",
           "limited": "limited_volume_frames"}


def _count(quality: dict, kind: str, where: dict) -> None:
    quality[_COUNTS[kind]] += 1
    if len(quality[kind]) < LISTED:
        quality[kind].append(where)


def merge_quality(into: dict, other: dict) -> dict:
    """Two chunks' :attr:`MeshReport.quality` of one mesh as one."""
    out = dict(into)
    out["flipped_faces"] += other["flipped_faces"]
    for kind, total in _COUNTS.items():
        out[total] += other[total]
        out[kind] = [*into[kind], *other[kind]][:LISTED]
    out["largest_limited_residual"] = max(into["largest_limited_residual"],
                                          other["largest_limited_residual"])
    for key, value in (("max_displacement_per_edge", "ratio"),
                       ("worst_volume_error_before", "rel_error"),
                       ("worst_volume_error_after", "rel_error")):
        if other[key][value] > into[key][value]:
            out[key] = other[key]
    return out


def harm_summary(tracker, times) -> dict:
    """A :class:`volskin_cli.harm.HarmTracker`'s summary with frames turned into times."""
    summary = tracker.summary()

    def timed(entry: dict) -> dict:
        out = {k: v for k, v in entry.items() if k != "frame"}
        return {**out, "time": float(times[entry["frame"]])}

    return {"worst": {name: timed(w) for name, w in summary["worst"].items()},
            "fired": [timed(f) for f in summary["fired"]]}


def merge_harm(into: dict, other: dict) -> dict:
    """Two chunks' harm summaries of one mesh as one (the worst of each, every frame fired)."""
    if not into:
        return other
    worst = dict(into.get("worst", {}))
    for name, entry in other.get("worst", {}).items():
        if entry["value"] > worst.get(name, {"value": -1.0})["value"]:
            worst[name] = entry
    return {"worst": worst, "fired": [*into.get("fired", []), *other.get("fired", [])]}


@dataclass
class BakeReport:
    source: str
    target: str
    method: str
    settings: dict
    meshes: list[MeshReport] = field(default_factory=list)
    rigid_prims: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)  # outputs left alone: up to date, verified
    seconds: float = 0.0

    @property
    def frames(self) -> int:
        return sum(m.frames for m in self.meshes)

    def summary(self) -> dict:
        """Worst cases over all meshes, regions and frames, and where they happened."""

        def worst(key: str, value: str) -> dict:
            best = {value: 0.0}
            for mesh in self.meshes:
                entry = mesh.quality[key]
                if entry[value] > best[value] or (entry[value] == best[value] and len(entry) > 1):
                    best = {"prim_path": mesh.prim_path, **entry}
            return best

        def listed(kind: str) -> list[dict]:
            return [{"prim_path": m.prim_path, **e} for m in self.meshes
                    for e in m.quality[kind]][:LISTED]

        total = {key: sum(m.quality[key] for m in self.meshes)
                 for key in ("flipped_faces", *_COUNTS.values())}
        return {
            "meshes": len(self.meshes), "rigid_prims": len(self.rigid_prims),
            "frames": self.frames,
            "worst_volume_error_before": worst("worst_volume_error_before", "rel_error"),
            "worst_volume_error_after": worst("worst_volume_error_after", "rel_error"),
            "uncorrected_constraint_frames": total["uncorrected_constraint_frames"],
            "uncorrected": listed("uncorrected"),
            "uncorrected_meshes": [m.prim_path for m in self.meshes if m.uncorrected_reason],
            "flipped_faces": total["flipped_faces"],
            "unconverged_frames": total["unconverged_frames"],
            "max_displacement_per_edge": worst("max_displacement_per_edge", "ratio"),
            "limited_volume_frames": total["limited_volume_frames"],
            "largest_limited_residual": max(
                (m.quality["largest_limited_residual"] for m in self.meshes), default=0.0),
            "harm": self.harm_worst(), "harm_checks_failed": len(self.harm_failures()),
            "left_alone": [{"prim_path": m.prim_path, **entry} for m in self.meshes
                           for entry in m.left_alone],
            "seconds": round(self.seconds, 3),
        }

    def harm_worst(self) -> dict:
        """Per look figure, the worst over every mesh and where."""
        out: dict = {}
        for mesh in self.meshes:
            for name, entry in mesh.harm.get("worst", {}).items():
                if entry["value"] > out.get(name, {"value": -1.0})["value"]:
                    out[name] = {"prim_path": mesh.prim_path, **entry}
        return out

    def harm_failures(self) -> list[str]:
        """One warning per mesh and look figure past its limit (volskin_cli.harm), naming the
        worst frame and how many frames passed the limit."""
        from .harm import FIGURES, FORMATS, WORDS

        lines = []
        for mesh in self.meshes:
            fired = mesh.harm.get("fired", [])
            for name in FIGURES:
                frames = [f for f in fired if f["figure"] == name]
                if not frames:
                    continue
                worst = max(frames, key=lambda f: f["value"])
                shown = FORMATS[name].format
                measured = mesh.harm["worst"][name]
                if name == "pop":
                    against = [f"plain skinning: {shown(measured['plain'])}"]
                else:
                    against = ([f"the kernel alone: {shown(measured['kernel'])}"]
                               if measured["kernel"] > 0 else [])
                bracket = "; ".join([*against, f"limit {shown(measured['limit'])}",
                                     f"{len(frames)} frame(s) past it"])
                lines.append(f"{mesh.prim_path}: at time {worst['time']:g} "
                             + WORDS[name].format(shown(worst["value"])) + f" ({bracket})")
        return lines

    def left_alone_warnings(self) -> list[str]:
        """One line per kind of what the precompute left as skinned, naming where."""
        kinds: dict[str, list[str]] = {}
        for mesh in self.meshes:
            for entry in mesh.left_alone:
                kinds.setdefault(entry["reason"].removeprefix(ILL_POSED), []).append(
                    f"{mesh.prim_path} (shell {entry['shell']})")
            if mesh.flat_zones:
                kinds.setdefault("a flat joint zone, given no volume (its rest volume is "
                                 "tiny for its area)", []).extend(
                    f"{mesh.prim_path} ({zone})" for zone in mesh.flat_zones)
        lines = []
        for why, where in kinds.items():
            listed = ", ".join(where[:5]) + (f" and {len(where) - 5} more" if len(where) > 5
                                             else "")
            lines.append(f"left as skinned, {len(where)} piece(s): {why}: {listed}")
        return lines

    def qc_counts(self) -> dict[str, int]:
        """Per ``--fail-on`` check, how many times the bake failed it: face-frames flipped
        against the skinned surface, frames the solver left unconverged, and constraint-frames
        plus whole meshes left uncorrected."""
        s = self.summary()
        return {"flips": s["flipped_faces"], "unconverged": s["unconverged_frames"],
                "uncorrected": s["uncorrected_constraint_frames"] + len(s["uncorrected_meshes"]),
                "harm": s["harm_checks_failed"]}

    def qc_failures(self, checks) -> list[str]:
        """One phrase per check in ``checks`` (names from ``QC_CHECKS``) the bake failed."""
        counts = self.qc_counts()
        words = {"flips": "flipped face-frames", "unconverged": "unconverged frames",
                 "uncorrected": "uncorrected constraint-frames or meshes",
                 "harm": "look checks past their limits"}
        return [f"{counts[c]} {words[c]}" for c in QC_CHECKS if c in checks and counts[c]]

    def summary_line(self) -> str:
        s = self.summary()
        if not self.meshes and self.kept:
            return (f"volskin: {self.target}: up to date, nothing to do: {len(self.kept)} "
                    f"file(s) verified in {s['seconds']:.2f} s, left alone (--skip-existing)")
        line = (f"volskin: baked {s['meshes']} mesh(es), {s['rigid_prims']} rigid prim(s), "
                f"{s['frames']} mesh-frames in {s['seconds']:.2f} s -> {self.target}")
        if self.kept:
            line += f"; {len(self.kept)} file(s) up to date, left alone (--skip-existing)"
        if self.method != "none":
            line += (f"; worst constraint volume error "
                     f"{s['worst_volume_error_before']['rel_error']:.2%} before, "
                     f"{s['worst_volume_error_after']['rel_error']:.1e} after")
            counts = self.qc_counts()
            line += (f"; {counts['flips']} flipped face-frames, {counts['unconverged']} "
                     f"unconverged frames, {counts['uncorrected']} uncorrected "
                     f"constraint-frames or meshes, largest displacement "
                     f"{s['max_displacement_per_edge']['ratio']:.2f} local edge lengths")
            if s["limited_volume_frames"]:
                line += (f"; {s['limited_volume_frames']} shell-frames held back by the "
                         f"displacement limit (largest residual "
                         f"{s['largest_limited_residual']:.1e})")
        return line

    def to_dict(self, *, stable: bool = False) -> dict:
        """The report as JSON data. ``stable``: what compares equal across identical runs
        (no wall-clock seconds, the target by its file name only)."""
        data = asdict(self)
        data["summary"] = self.summary()
        if stable:
            del data["seconds"], data["summary"]["seconds"]
            data["target"] = Path(self.target).name
            data["kept"] = [Path(path).name for path in self.kept]
        return data

    def to_json(self, *, stable: bool = False) -> str:
        return json.dumps(self.to_dict(stable=stable), indent=2, sort_keys=False) + "\n"

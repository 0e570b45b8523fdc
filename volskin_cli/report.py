"""What a bake did, as data: the CLI prints its summary and writes it as ``--report`` JSON."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

# What ``--fail-on`` can turn into a non-zero exit: the summary's count each one reads.
QC_CHECKS = ("flips", "unconverged", "uncorrected")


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


@dataclass
class BakeReport:
    source: str
    target: str
    method: str
    settings: dict
    meshes: list[MeshReport] = field(default_factory=list)
    rigid_prims: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def frames(self) -> int:
        return sum(m.frames for m in self.meshes)

    def summary(self) -> dict:
        """Worst cases over all meshes, regions and frames, and where they happened."""
        worst_before = {"rel_error": 0.0}
        worst_after = {"rel_error": 0.0}
        uncorrected: list[dict] = []
        flipped = unconverged = 0
        displacement = {"ratio": 0.0}
        for mesh in self.meshes:
            for frame in mesh.per_frame:
                flipped += frame.get("flipped_faces", 0)
                # A frame left as skinned (within float32 noise of its rest volumes) ran no
                # iteration: its solver flag says unconverged, but nothing was attempted.
                unconverged += not frame.get("converged", True) and frame.get("iterations", 0) > 0
                ratio = frame.get("max_displacement_ratio") or 0.0
                if ratio > displacement["ratio"]:
                    displacement = {"prim_path": mesh.prim_path, "time": frame["time"],
                                    "ratio": ratio}
                for region in frame.get("constraints", []):
                    where = {"prim_path": mesh.prim_path, "time": frame["time"],
                             "joint": region["joint"]}
                    if not region["corrected"]:
                        uncorrected.append({**where, "reason": region["reason"]})
                        continue
                    before = abs(region["rel_error_before"] or 0.0)
                    after = abs(region["rel_error_after"] or 0.0)
                    if before >= worst_before["rel_error"]:
                        worst_before = {**where, "rel_error": before}
                    if after >= worst_after["rel_error"]:
                        worst_after = {**where, "rel_error": after}
        return {
            "meshes": len(self.meshes), "rigid_prims": len(self.rigid_prims),
            "frames": self.frames, "worst_volume_error_before": worst_before,
            "worst_volume_error_after": worst_after,
            "uncorrected_constraint_frames": len(uncorrected), "uncorrected": uncorrected[:20],
            "uncorrected_meshes": [m.prim_path for m in self.meshes if m.uncorrected_reason],
            "flipped_faces": flipped, "unconverged_frames": unconverged,
            "max_displacement_per_edge": displacement, "seconds": round(self.seconds, 3),
        }

    def qc_counts(self) -> dict[str, int]:
        """Per ``--fail-on`` check, how many times the bake failed it: face-frames flipped
        against the skinned surface, frames the solver left unconverged, and constraint-frames
        plus whole meshes left uncorrected."""
        s = self.summary()
        return {"flips": s["flipped_faces"], "unconverged": s["unconverged_frames"],
                "uncorrected": s["uncorrected_constraint_frames"] + len(s["uncorrected_meshes"])}

    def qc_failures(self, checks) -> list[str]:
        """One phrase per check in ``checks`` (names from ``QC_CHECKS``) the bake failed."""
        counts = self.qc_counts()
        words = {"flips": "flipped face-frames", "unconverged": "unconverged frames",
                 "uncorrected": "uncorrected constraint-frames or meshes"}
        return [f"{counts[c]} {words[c]}" for c in QC_CHECKS if c in checks and counts[c]]

    def summary_line(self) -> str:
        s = self.summary()
        line = (f"volskin: baked {s['meshes']} mesh(es), {s['rigid_prims']} rigid prim(s), "
                f"{s['frames']} mesh-frames in {s['seconds']:.2f} s -> {self.target}")
        if self.method != "none":
            line += (f"; worst constraint volume error "
                     f"{s['worst_volume_error_before']['rel_error']:.2%} before, "
                     f"{s['worst_volume_error_after']['rel_error']:.1e} after")
            counts = self.qc_counts()
            line += (f"; {counts['flips']} flipped face-frames, {counts['unconverged']} "
                     f"unconverged frames, {counts['uncorrected']} uncorrected "
                     f"constraint-frames or meshes, largest displacement "
                     f"{s['max_displacement_per_edge']['ratio']:.2f} local edge lengths")
        return line

    def to_dict(self, *, stable: bool = False) -> dict:
        """The report as JSON data. ``stable``: what compares equal across identical runs
        (no wall-clock seconds, the target by its file name only)."""
        data = asdict(self)
        data["summary"] = self.summary()
        if stable:
            del data["seconds"], data["summary"]["seconds"]
            data["target"] = Path(self.target).name
        return data

    def to_json(self, *, stable: bool = False) -> str:
        return json.dumps(self.to_dict(stable=stable), indent=2, sort_keys=False) + "\n"

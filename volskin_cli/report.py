"""What a bake did, as data: the CLI prints its summary and writes it as ``--report`` JSON."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field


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
        flipped = 0
        for mesh in self.meshes:
            for frame in mesh.per_frame:
                flipped += frame.get("flipped_faces", 0)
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
            "flipped_faces": flipped, "seconds": round(self.seconds, 3),
        }

    def summary_line(self) -> str:
        s = self.summary()
        line = (f"volskin: baked {s['meshes']} mesh(es), {s['rigid_prims']} rigid prim(s), "
                f"{s['frames']} mesh-frames in {s['seconds']:.2f} s -> {self.target}")
        if self.method != "none":
            line += (f"; worst constraint volume error "
                     f"{s['worst_volume_error_before']['rel_error']:.2%} before, "
                     f"{s['worst_volume_error_after']['rel_error']:.1e} after")
            if s["uncorrected_constraint_frames"]:
                line += f"; {s['uncorrected_constraint_frames']} constraint-frames left uncorrected"
        return line

    def to_dict(self) -> dict:
        data = asdict(self)
        data["summary"] = self.summary()
        return data

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=False) + "\n"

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
    regions: list[dict] = field(default_factory=list)
    per_frame: list[dict] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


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
        """Worst cases over all meshes, regions and frames."""
        worst_before = worst_after = 0.0
        uncorrected = 0
        flipped = 0
        for mesh in self.meshes:
            for frame in mesh.per_frame:
                worst_before = max(worst_before, frame.get("max_rel_error_before", 0.0))
                worst_after = max(worst_after, frame.get("max_rel_error_after", 0.0))
                uncorrected += len(frame.get("uncorrected", []))
                flipped += frame.get("flipped_faces", 0)
        return {
            "meshes": len(self.meshes), "rigid_prims": len(self.rigid_prims),
            "frames": self.frames, "max_rel_volume_error_before": worst_before,
            "max_rel_volume_error_after": worst_after, "uncorrected_region_frames": uncorrected,
            "flipped_faces": flipped, "seconds": round(self.seconds, 3),
        }

    def summary_line(self) -> str:
        s = self.summary()
        line = (f"volskin: baked {s['meshes']} mesh(es), {s['rigid_prims']} rigid prim(s), "
                f"{s['frames']} mesh-frames in {s['seconds']:.2f} s -> {self.target}")
        if self.method != "none":
            line += (f"; worst region volume error {s['max_rel_volume_error_before']:.2%} before, "
                     f"{s['max_rel_volume_error_after']:.1e} after")
        return line

    def to_dict(self) -> dict:
        data = asdict(self)
        data["summary"] = self.summary()
        return data

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=False) + "\n"

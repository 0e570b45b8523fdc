"""``volskin preview``: see what the correction does, as a picture (needs matplotlib).

One PNG with four panels for a chosen frame: plain skinning and the corrected result side by
side, both coloured by how far the correction moved each point; the region map; and every
region's volume over the frames, plain against corrected.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._atomic import atomic_outputs
from .bake import (
    BakeOptions,
    bake_mesh,
    check_outputs,
    check_source,
    is_correctable,
    prepare_scene_mesh,
    read_input,
)
from .errors import InputError, OutputError, UnsupportedError
from .skinning import NativeSkinner


@dataclass
class PreviewData:
    """What the picture shows, for one mesh at one frame (all in the mesh's own space)."""

    prim_path: str
    time: float
    triangles: np.ndarray
    plain: np.ndarray
    corrected: np.ndarray
    face_regions: np.ndarray
    region_joints: tuple[str, ...]
    times: np.ndarray
    volumes_plain: np.ndarray      # (T, R)
    volumes_corrected: np.ndarray  # (T, R)
    rest_volumes: np.ndarray       # (R,)


def preview(source: Path, frame: float, out: Path, options: BakeOptions = BakeOptions()) -> None:
    """Write the preview PNG of ``source`` at ``frame`` to ``out``."""
    if out.suffix.lower() != ".png":
        raise OutputError(out, "the preview is a PNG: name it *.png")
    check_source(source)
    check_outputs([out], [source])
    render_preview(compute_preview(source, frame, options, out=out), out)


def compute_preview(source: Path, frame: float, options: BakeOptions = BakeOptions(), *,
                    out: Path | None = None) -> PreviewData:
    """Bake the first correctable mesh of ``source`` and collect what the preview draws."""
    scene = read_input(source, options)
    if out is not None:
        check_outputs([out], scene.files)
    mesh = next((m for m in scene.meshes if is_correctable(m)), None)
    if mesh is None:
        raise InputError(source, "nothing to preview: no skinned polygon mesh")
    index = np.flatnonzero(np.isclose(mesh.times, frame))
    if not len(index):
        raise InputError(source, f"frame {frame:g} is not baked (baked frames "
                                 f"{mesh.times[0]:g} to {mesh.times[-1]:g})")
    pre = prepare_scene_mesh(mesh, options.settings)
    cache, report = bake_mesh(mesh, options, pre, lambda: None)
    skinner = NativeSkinner(mesh)
    f = int(index[0])
    plain = skinner.to_mesh_space(skinner.skin_points(f), f)
    before = np.array([[r["volume_before"] for r in fr["regions"]] for fr in report.per_frame])
    after = np.array([[r["volume_after"] for r in fr["regions"]] for fr in report.per_frame])
    counts, indices = mesh.face_vertex_counts, mesh.face_vertex_indices
    fans = np.maximum(counts - 2, 0)
    face_of_triangle = np.repeat(np.arange(len(counts)), fans)
    first = np.repeat(np.concatenate([[0], np.cumsum(counts)[:-1]]), fans)
    k = np.arange(len(first)) - np.repeat(np.cumsum(fans) - fans, fans) + 1
    corners = np.stack([first, first + k, first + k + 1], axis=1)
    return PreviewData(
        prim_path=mesh.prim_path, time=float(mesh.times[f]), triangles=indices[corners],
        plain=plain.astype(np.float64), corrected=cache.points[f].astype(np.float64),
        face_regions=pre.face_regions[face_of_triangle], region_joints=pre.region_joints,
        times=mesh.times, volumes_plain=before, volumes_corrected=after,
        rest_volumes=np.asarray(pre.rest_volumes))


def render_preview(data: PreviewData, target: Path) -> None:
    """Draw ``data`` into a PNG at ``target`` (atomically)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    except ImportError:
        raise UnsupportedError(target, "preview needs matplotlib: pip install "
                                       "'volskin[preview]'") from None
    moved = np.linalg.norm(data.corrected - data.plain, axis=1)
    face_moved = moved[data.triangles].mean(axis=1)
    scale = max(face_moved.max(), 1e-12)
    low, high = data.plain.min(axis=0), data.plain.max(axis=0)
    centre, radius = (low + high) / 2, (high - low).max() / 2

    figure = plt.figure(figsize=(14, 10), dpi=80)
    cmap = plt.get_cmap("inferno")
    region_cmap = plt.get_cmap("tab20")
    panels = [
        (data.plain, cmap(face_moved / scale), "plain skinning (colour: where volskin moves it)"),
        (data.corrected, cmap(face_moved / scale), "volskin corrected (colour: displacement)"),
        (data.corrected, region_cmap(np.maximum(data.face_regions, 0) % 20), "regions"),
    ]
    for number, (points, colors, title) in enumerate(panels, 1):
        axes = figure.add_subplot(2, 2, number, projection="3d")
        axes.add_collection3d(Poly3DCollection(points[data.triangles], facecolors=colors,
                                               edgecolors=(0, 0, 0, 0.08), linewidths=0.2))
        for set_limits, c in zip((axes.set_xlim, axes.set_ylim, axes.set_zlim), centre):
            set_limits(c - radius, c + radius)
        axes.set_box_aspect((1, 1, 1))
        axes.view_init(elev=90, azim=-90)  # looking down -Z onto the XY plane of the bend
        axes.set_axis_off()
        axes.set_title(title)
    plot = figure.add_subplot(2, 2, 4)
    for r, joint in enumerate(data.region_joints):
        color = region_cmap(r % 20)
        rest = data.rest_volumes[r]
        plot.plot(data.times, data.volumes_plain[:, r] / rest, "--", color=color,
                  label=f"{joint} plain")
        plot.plot(data.times, data.volumes_corrected[:, r] / rest, "-", color=color,
                  label=f"{joint} volskin")
    plot.axvline(data.time, color="grey", linewidth=0.8)
    plot.set_xlabel("frame")
    plot.set_ylabel("region volume / rest volume")
    plot.set_title("region volumes over the frames")
    plot.legend(fontsize=7, ncol=2)
    figure.suptitle(f"{data.prim_path} at frame {data.time:g}: max displacement "
                    f"{moved.max():.4g}")
    figure.tight_layout()
    with atomic_outputs([target]) as (temporary,):
        figure.savefig(temporary, format="png")
    plt.close(figure)

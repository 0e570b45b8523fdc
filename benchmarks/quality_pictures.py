"""Side-by-side pictures for the quality benchmark: every configuration at one frame.

Top row: the surface, Lambert-shaded, triangles drawn back to front in an orthographic view.
Bottom row: the correction's normal component D·n per local edge length (red outward, blue
inward, one symmetric scale for the whole picture), over the same shading.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import quality_measures as qm
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.collections import PolyCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure


def view_basis(forward: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3, 3) rows: screen right, screen up, towards the viewer."""
    back = -forward / np.linalg.norm(forward)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(back, right), back])


def _draw(ax, points: np.ndarray, tris: np.ndarray, basis: np.ndarray, colors: np.ndarray,
          limits: tuple) -> None:
    screen = points @ basis.T
    corners = screen[tris]
    normal = qm.triangle_normals(points, tris)
    length = np.linalg.norm(normal, axis=1)
    facing = (normal @ basis[2]) / np.where(length > 0, length, 1)
    light = 0.3 + 0.7 * np.abs(facing)  # two-sided, light from the camera
    order = np.argsort(corners[:, :, 2].mean(axis=1))  # far first
    shaded = np.clip(colors[order] * light[order, None], 0, 1)
    ax.add_collection(PolyCollection(corners[order, :, :2], facecolors=shaded,
                                     edgecolors="none", antialiaseds=False))
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_aspect("equal")
    ax.set_axis_off()


def draw_comparison(path: Path, title: str, rest: np.ndarray, tris: np.ndarray,
                    frames: dict[str, np.ndarray], plain: np.ndarray, edge: np.ndarray,
                    forward: np.ndarray, up: np.ndarray) -> None:
    """One PNG: a column per configuration in ``frames`` (name -> (W, 3) welded points)."""
    basis = view_basis(np.asarray(forward, float), np.asarray(up, float))
    normals = qm.vertex_normals(plain, tris)
    values = {name: np.einsum("ij,ij->i", p - plain, normals) / edge
              for name, p in frames.items()}
    face_values = {name: v[tris].mean(axis=1) for name, v in values.items()}
    scale = max([np.percentile(np.abs(v), 99) for v in face_values.values()] + [1e-6])
    everything = np.concatenate(list(frames.values())) @ basis.T
    low, high = everything.min(axis=0), everything.max(axis=0)
    pad = 0.04 * (high - low)[:2].max()
    limits = ((low[0] - pad, high[0] + pad), (low[1] - pad, high[1] + pad))
    aspect = (limits[1][1] - limits[1][0]) / (limits[0][1] - limits[0][0])
    # Wide subjects (a straight tube) get a row per configuration, others a column each.
    wide = aspect < 0.6
    count = len(frames)
    panel_w = 4.2 if wide else 2.4
    panel_h = panel_w * min(max(aspect, 0.2), 2.2)
    shape = (count, 2) if wide else (2, count)
    fig = Figure(figsize=(shape[1] * panel_w + 1.2, shape[0] * panel_h + 0.9),
                 layout="constrained")
    axes = fig.subplots(*shape, squeeze=False)
    if wide:
        axes = axes.T  # axes[kind, configuration] either way
    cmap = colormaps["coolwarm"]
    grey = np.full((len(tris), 3), 0.82)
    for k, (name, points) in enumerate(frames.items()):
        _draw(axes[0, k], points, tris, basis, grey, limits)
        colors = cmap(0.5 + 0.5 * np.clip(face_values[name] / scale, -1, 1))[:, :3]
        _draw(axes[1, k], points, tris, basis, colors, limits)
        if wide:
            axes[0, k].text(-0.02, 0.5, name, transform=axes[0, k].transAxes, fontsize=11,
                            ha="right", va="center")
        else:
            axes[0, k].set_title(name, fontsize=11)
    mappable = ScalarMappable(cmap=cmap, norm=Normalize(-scale, scale))
    bar = fig.colorbar(mappable, ax=axes[1, :].tolist(), fraction=0.05 if wide else 0.02,
                       shrink=0.6 if wide else 1.0)
    bar.set_label("D·n / local edge length (red outward)", fontsize=9)
    fig.suptitle(title, fontsize=12)
    fig.savefig(path, dpi=110)

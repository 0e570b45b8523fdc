"""The bake's own look checks: the rows of issue 26's harm table it can measure without dual
quaternions (method.md §6.9). Numerical only: no I/O.

Against the plain linear skin of the same frame (the points the normals' kernel skins,
:meth:`volskin_cli.skinning.NativeSkinner.skin_with_reference`), on the welded vertices:

- **spike**: the largest |D| over a vertex's mean edge length in the plain frame, D = bake −
  plain;
- **pop**: the edge jitter, the largest |e(t+1) − 2 e(t) + e(t−1)| / |e_plain(t)| over edges
  e, compared with plain skinning's own (whose fast motion counts alike for both);
- **flips**: the share of triangles whose normal turns by more than 90° against plain
  skinning's.

The table's spike and flips limits grant dual quaternions' own figure (times 1.25 and 1.5):
a twist kept round moves points many edges from the pinched linear skin, and turns the
triangles the pinch had folded. The bake grants the same to its kernel's uncorrected points
instead: a limit the kernel alone would break is not the correction's harm. Like the table,
and like pop against plain skinning's jitter, each figure is the worst over the frames baked
together, its limit from the kernel's worst over them. With linear skinning that grants
nothing; the hybrid kernel moves every point from the linear skin by a share of dual
quaternions' move, so its spike is never more than theirs and the spike's limit never more
lenient than the table's. A partial blend can turn a triangle over that neither kernel
turns, so for the flips that holds as measured on every rig tried, not by construction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Beyond these a bake warns (and ``--fail-on harm`` fails): the harm table's limits (issue
# 26), with the kernel's own figure where the table has dual quaternions'. The pop limit is
# plain skinning's own jitter times POP_FACTOR or plus POP_SLACK, whichever is more.
SPIKE_EDGES = 2.0
SPIKE_FACTOR = 1.25  # of the kernel's own worst spike
POP_FACTOR = 1.5
POP_SLACK = 0.25
FLIP_SHARE = 0.002
FLIP_FACTOR = 1.5  # of the kernel's own worst flips
FIGURES = ("spike", "pop", "flips")
# A warning line: the figure, then in brackets what it is measured against (the kernel's own
# figure where it is not 0; plain skinning's jitter), the limit and how often it was passed.
WORDS = {"spike": "the correction reaches {} local edge lengths",
         "pop": "edges jitter by {} of their length",
         "flips": "{} of the triangles turn over against plain skinning"}
FORMATS = {"spike": "{:.2f}", "pop": "{:.2f}", "flips": "{:.2%}"}


def spike_limit(kernel: float) -> float:
    """The spike a bake may reach when the kernel's own points reach ``kernel``."""
    return max(SPIKE_EDGES, SPIKE_FACTOR * kernel)


def flip_limit(kernel: float) -> float:
    """The share of flipped triangles a bake may have when the kernel's own have ``kernel``."""
    return max(FLIP_SHARE, FLIP_FACTOR * kernel)


@dataclass
class HarmTracker:
    """The figures of one mesh, frame after frame in order (:class:`HarmChecks` works them
    out)."""

    triangles: np.ndarray  # (T, 3) welded
    edges: np.ndarray  # (E, 2) welded vertex pairs
    spikes: list = field(default_factory=list)  # (bake's, the kernel's) a frame
    flips: list = field(default_factory=list)  # (bake's, the kernel's) a frame
    jitter: list = field(default_factory=list)  # (frame, bake's, plain's)

    @classmethod
    def of(cls, triangles: np.ndarray, counts: np.ndarray, indices: np.ndarray,
           weld_map: np.ndarray) -> HarmTracker:
        """From the welded ``triangles`` and the polygons (``counts``, ``indices`` over input
        points; their edges, not a triangulation's diagonals, are the mesh's edges)."""
        counts = np.asarray(counts, np.int64)
        starts = np.cumsum(counts) - counts
        corner = np.arange(int(counts.sum()))
        face = np.repeat(np.arange(len(counts)), counts)
        following = np.where(corner + 1 < starts[face] + counts[face], corner + 1, starts[face])
        welded = np.asarray(weld_map)[np.asarray(indices, np.int64)]
        pairs = np.sort(np.stack([welded, welded[following]], axis=1), axis=1)
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        # Sorted unique pairs through one integer key each (np.unique over rows sorts them
        # as records: 0.45 s for a 100k-point mesh, a quarter of a short bake's start).
        count = int(pairs.max()) + 1 if len(pairs) else 1
        keys = np.unique(pairs[:, 0] * count + pairs[:, 1])
        edges = np.stack([keys // count, keys % count], axis=1)
        return cls(np.asarray(triangles), edges)

    def summary(self) -> dict:
        """Per figure the worst frame and value, what it is measured against (the kernel's
        worst; for pop plain skinning's) and the limit that gives, and every frame past it."""
        worst, fired = {}, []
        for name, values, limit in (("spike", self.spikes, spike_limit),
                                    ("flips", self.flips, flip_limit)):
            if not values:
                continue
            kernel = max(k for _, k in values)
            allowed = limit(kernel)
            frame = int(np.argmax([value for value, _ in values]))
            worst[name] = {"value": values[frame][0], "frame": frame, "kernel": kernel,
                           "limit": allowed}
            fired += [{"figure": name, "frame": f, "value": value, "kernel": kernel}
                      for f, (value, _) in enumerate(values) if value > allowed]
        if self.jitter:
            plain = max(p for _, _, p in self.jitter)
            limit = max(POP_FACTOR * plain, plain + POP_SLACK)
            frame, value, _ = max(self.jitter, key=lambda j: j[1])
            worst["pop"] = {"value": value, "frame": frame, "plain": plain, "limit": limit}
            fired += [{"figure": "pop", "frame": f, "value": v, "plain": plain}
                      for f, v, _ in self.jitter if v > limit]
        return {"worst": worst, "fired": sorted(fired, key=lambda f: f["frame"])}


class HarmChecks:
    """The look checks of meshes baked together, frame after frame in order, in one compiled
    pass a frame over all of them (a character of many parts paid a pass per part); each
    mesh's figures go to its own :class:`HarmTracker`. Three frames' edges are kept for pop.
    """

    def __init__(self, trackers: list[HarmTracker]):
        self.trackers = trackers
        self._layout: tuple | None = None
        self._recent: list = []

    def add(self, moved: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]]
            ) -> list[dict]:
        """Record the next frame's (W, 3) welded baked, plain and kernel points of every mesh
        (the kernel's None where they are plain's); returns each mesh's figures (the pop one
        frame late: it needs the frame after)."""
        from . import _kernels

        points, plain = (_as_one([row[side] for row in moved]) for side in (0, 1))
        if self._layout is None:
            self._layout = self._join([len(row[0]) for row in moved])
        with_kernel = any(row[2] is not None for row in moved)
        kernel = (_as_one([row[1] if row[2] is None else row[2] for row in moved])
                  if with_kernel else plain)
        spikes, shares, kernel_spikes, kernel_shares, bake_edges, plain_edges = self._figures(
            points, plain, kernel, with_kernel)
        figures = [{"spike": spike, "flips": share, "spike_kernel": kernel_spike,
                    "flips_kernel": kernel_share}
                   for spike, share, kernel_spike, kernel_share in zip(
                       spikes, shares, kernel_spikes, kernel_shares)]
        self._recent.append((bake_edges, plain_edges))
        frame = len(self.trackers[0].spikes) if self.trackers else 0
        pops = None
        if len(self._recent) == 3:
            (b0, p0), (b1, p1), (b2, p2) = self._recent
            edge_starts, pops = self._layout[4], []
            for e0, e1, e2 in ((b0, b1, b2), (p0, p1, p2)):
                worst = np.empty(len(self.trackers))
                _kernels.edge_jitter(e0, e1, e2, p1, edge_starts, worst)
                pops.append(worst.tolist())
            self._recent.pop(0)
        for k, (tracker, figure) in enumerate(zip(self.trackers, figures)):
            tracker.spikes.append((figure["spike"], figure["spike_kernel"]))
            tracker.flips.append((figure["flips"], figure["flips_kernel"]))
            if pops is not None:
                figure["pop"], figure["pop_plain"] = pops[0][k], pops[1][k]
                tracker.jitter.append((frame - 1, pops[0][k], pops[1][k]))
        return figures

    def _figures(self, points: np.ndarray, plain: np.ndarray, kernel: np.ndarray,
                 with_kernel: bool) -> tuple:
        """Per mesh the spike and the share of flipped triangles of the joined ``points``
        against ``plain``, and of ``kernel`` (0 unless ``with_kernel``), and both frames' edge
        vectors."""
        from . import _kernels

        edges, count, triangles, vertex_starts, edge_starts, triangle_starts = self._layout
        n = len(self.trackers)
        bake_edges, plain_edges = np.empty((len(edges), 3)), np.empty((len(edges), 3))
        spikes, turned = np.empty(n), np.empty(n, np.int64)
        kernel_spikes, kernel_turned = np.empty(n), np.empty(n, np.int64)
        _kernels.harm_frame(_kernels.frozen(points), _kernels.frozen(plain),
                            _kernels.frozen(kernel), edges, count, triangles, vertex_starts,
                            edge_starts, triangle_starts, with_kernel, bake_edges, plain_edges,
                            spikes, turned, kernel_spikes, kernel_turned)
        sizes = np.diff(triangle_starts)
        shares = [np.divide(flipped, sizes, out=np.zeros(n), where=sizes > 0).tolist()
                  for flipped in (turned, kernel_turned)]
        return (spikes.tolist(), shares[0], kernel_spikes.tolist(), shares[1], bake_edges,
                plain_edges)

    def _join(self, vertices: list[int]) -> tuple:
        """Every mesh's edges and triangles over the joined points, read-only and unsigned
        (one compiled form per bake), and where each mesh's rows start."""
        from . import _kernels
        from .volume import unsigned

        offsets = np.cumsum([0, *vertices])
        edges = np.concatenate([t.edges.reshape(-1, 2) + o
                                for t, o in zip(self.trackers, offsets)]).astype(np.int64)
        triangles = np.concatenate([np.asarray(t.triangles).reshape(-1, 3) + o
                                    for t, o in zip(self.trackers, offsets)]).astype(np.int64)
        count = _kernels.frozen(np.bincount(edges.ravel(), minlength=int(offsets[-1])))
        starts = [unsigned(np.cumsum([0, *sizes]).astype(np.int64)) for sizes in (
            vertices, [len(t.edges) for t in self.trackers],
            [len(t.triangles) for t in self.trackers])]
        return (unsigned(np.ascontiguousarray(edges)), count,
                unsigned(np.ascontiguousarray(triangles)), *starts)


def _as_one(arrays: list[np.ndarray]) -> np.ndarray:
    """The meshes' (W, 3) points as one float64 array (one mesh's as it is: no copy)."""
    if len(arrays) == 1:
        return np.asarray(arrays[0], np.float64)
    return np.concatenate([np.asarray(a, np.float64) for a in arrays])

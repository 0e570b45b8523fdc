"""Frame specs in the FrameSet syntax farms use (OpenCue, Nuke, fileseq; farm.md §1).

``1001``, ``1001-1100``, ``1-100x2`` (step), ``1-10y3`` (fill: what ``x3`` skips),
``1-100:3`` (stagger: every frame once), comma-joined lists, negative and fractional frames.
The result is sorted and de-duplicated, so output never depends on the order of the spec.
"""

from __future__ import annotations

import re

_NUMBER = r"-?\d+(?:\.\d+)?"
_TERM = re.compile(
    rf"^(?P<start>{_NUMBER})(?:-(?P<end>{_NUMBER})(?:(?P<op>[xy:])(?P<step>{_NUMBER}))?)?$")


MAX_FRAMES = 1_000_000


class FrameSpecError(ValueError):
    """A malformed frame spec; the message says which part is wrong."""


def _inclusive_range(start: float, end: float, step: float) -> list[float]:
    count = int((end - start) / step + 1e-9) + 1
    if count > MAX_FRAMES:
        raise FrameSpecError(f"{start:g}-{end:g} has {count:,} frames (at most {MAX_FRAMES:,})")
    return [round(start + i * step, 9) for i in range(count)]


def parse_frames(spec: str) -> tuple[float, ...]:
    """Parse ``spec`` into sorted unique frame numbers; raise ``FrameSpecError`` if malformed."""
    frames: set[float] = set()
    if not spec.strip():
        raise FrameSpecError("empty frame spec")
    for term in spec.split(","):
        match = _TERM.match(term.strip())
        if not match:
            raise FrameSpecError(f"cannot parse {term.strip()!r}")
        start = float(match["start"])
        if match["end"] is None:
            frames.add(start)
            continue
        end = float(match["end"])
        if end < start:
            raise FrameSpecError(f"{term.strip()!r}: end is before start")
        step = float(match["step"]) if match["step"] else 1.0
        if step <= 0:
            raise FrameSpecError(f"{term.strip()!r}: step must be positive")
        stepped = _inclusive_range(start, end, step)
        if match["op"] == "y":
            frames.update(set(_inclusive_range(start, end, 1.0)) - set(stepped))
        else:  # "x" and plain ranges; ":" (stagger) only changes order, and we sort
            frames.update(_inclusive_range(start, end, 1.0) if match["op"] == ":" else stepped)
    return tuple(sorted(frames))

"""Frame specs in the FrameSet syntax farms use (OpenCue, Nuke, fileseq; farm.md §1).

``1001``, ``1001-1100``, ``1-100x2`` (step), ``1-10y3`` (fill: what ``x3`` skips),
``1-100:3`` (stagger: every frame once), comma-joined lists, negative and fractional frames.
The result is sorted and de-duplicated, so output never depends on the order of the spec.

One global cap bounds every bake's frame count, requested or default (``MAX_FRAMES``,
``--max-frames`` to raise it). Counts are computed arithmetically before any frame list is
built, so a short spec or a huge time range is refused without allocating it.
"""

from __future__ import annotations

import math
import re

_NUMBER = r"-?\d+(?:\.\d+)?"
_TERM = re.compile(
    rf"^(?P<start>{_NUMBER})(?:-(?P<end>{_NUMBER})(?:(?P<op>[xy:])(?P<step>{_NUMBER}))?)?$")

MAX_FRAMES = 100_000
STAGE = "stage"  # ``--frames stage``: the stage's integer frames (glTF: the animation's range)
NEAR_DUPLICATE = 1e-4  # time codes closer than this are the same frame, sampled twice


class FrameSpecError(ValueError):
    """A malformed frame spec, or one over the frame cap; the message says which part."""


def range_count(start: float, end: float, step: float) -> float:
    """How many frames ``start, start + step, … ≤ end`` holds (inf when not computable)."""
    span = (end - start) / step
    return math.floor(span + 1e-9) + 1 if math.isfinite(span) else math.inf


def frame_cap_problem(count: float, max_frames: int = MAX_FRAMES) -> str | None:
    """The reason ``count`` frames are refused under the cap, or None when they fit."""
    if count <= max_frames:
        return None
    amount = f"{int(count):,}" if math.isfinite(count) else "an unbounded number of"
    return f"{amount} frames exceed the limit of {max_frames:,} (raise it with --max-frames)"


def _inclusive_range(start: float, end: float, step: float) -> list[float]:
    return [round(start + i * step, 9) for i in range(int(range_count(start, end, step)))]


def _terms(spec: str) -> list[tuple[str, float, float, float, str | None]]:
    """(text, start, end, step, op) per comma-joined term, checked but not expanded."""
    if not spec.strip():
        raise FrameSpecError("empty frame spec")
    terms = []
    for term in spec.split(","):
        text = term.strip()
        match = _TERM.match(text)
        if not match:
            raise FrameSpecError(f"cannot parse {text!r}")
        start = float(match["start"])
        end = float(match["end"]) if match["end"] is not None else start
        if not (math.isfinite(start) and math.isfinite(end)):
            raise FrameSpecError(f"{text[:40]!r}: frame number too large")
        if end < start:
            raise FrameSpecError(f"{text!r}: end is before start")
        step = float(match["step"]) if match["step"] else 1.0
        if not step > 0:
            raise FrameSpecError(f"{text!r}: step must be positive")
        terms.append((text, start, end, step, match["op"]))
    return terms


def parse_frames(spec: str, max_frames: int = MAX_FRAMES) -> tuple[float, ...]:
    """Parse ``spec`` into sorted unique frame numbers; raise ``FrameSpecError`` if malformed
    or if its terms hold more than ``max_frames`` frames (counted before de-duplication)."""
    terms = _terms(spec)
    total = 0.0
    for _, start, end, step, op in terms:
        total += range_count(start, end, 1.0 if op in (":", "y") else step)
    problem = frame_cap_problem(total, max_frames)
    if problem:
        raise FrameSpecError(f"{spec.strip()[:40]!r}: {problem}")
    frames: set[float] = set()
    for _, start, end, step, op in terms:
        if op == "y":  # the whole frames that ``x`` would skip, without listing ``x``'s
            frames.update(f for f in _inclusive_range(start, end, 1.0)
                          if round(start + round((f - start) / step) * step, 9) != f)
        else:  # "x" and plain ranges; ":" (stagger) only changes order, and we sort
            frames.update(_inclusive_range(start, end, 1.0 if op == ":" else step))
    if not frames:
        raise FrameSpecError(f"{spec.strip()[:40]!r} selects no frames")
    return tuple(sorted(frames))


def stage_frames(start: float, end: float, max_frames: int = MAX_FRAMES) -> tuple[float, ...]:
    """The whole time codes in ``[start, end]`` (``--frames stage``), counted before built."""
    low, high = math.ceil(start - 1e-9), math.floor(end + 1e-9)
    problem = frame_cap_problem(max(high - low + 1, 0), max_frames)
    if problem:
        raise FrameSpecError(f"stage frames {low}-{high}: {problem}")
    return tuple(float(f) for f in range(low, high + 1))


def near_duplicates(times) -> tuple[int, float, float] | None:
    """How many sorted ``times`` lie within ``NEAR_DUPLICATE`` of the one before, and the
    first such pair; None when there are none."""
    ordered = sorted(set(map(float, times)))
    pairs = [(a, b) for a, b in zip(ordered, ordered[1:]) if b - a < NEAR_DUPLICATE]
    return (len(pairs), *pairs[0]) if pairs else None


def near_duplicate_warning(times) -> str | None:
    """What a default frame set with near-duplicate time codes costs, and the way out."""
    found = near_duplicates(times)
    if found is None:
        return None
    count, first, second = found
    total = len(set(map(float, times)))
    return (f"the default frame set holds {count} time code(s) within {NEAR_DUPLICATE:g} of "
            f"another (e.g. {second:.9g} next to {first:.9g}): {total} frames are baked where "
            f"{total - count} would do; --frames stage bakes the stage's whole frames")


def _number(frame: float) -> str:
    return f"{frame:.9f}".rstrip("0").rstrip(".")


def format_frames(frames) -> str:
    """A frame spec that ``parse_frames`` reads back as ``frames``: runs of one step become
    ``a-b`` or ``a-bxk``, the rest single frames (to 9 decimals, as ``parse_frames`` rounds).
    A static input's single default time (NaN) is ``static``."""
    ordered = sorted({float(f) for f in frames if not math.isnan(float(f))})
    if not ordered:
        return "static"
    terms, i = [], 0
    while i < len(ordered):
        j = i
        if i + 2 < len(ordered):
            step = round(ordered[i + 1] - ordered[i], 9)
            while (j + 1 < len(ordered)
                   and abs(round(ordered[j + 1] - ordered[j], 9) - step) < 1e-9
                   and round(ordered[i] + (j + 1 - i) * step, 9) == ordered[j + 1]):
                j += 1
        if j - i >= 2:
            suffix = "" if step == 1 else f"x{_number(step)}"
            terms.append(f"{_number(ordered[i])}-{_number(ordered[j])}{suffix}")
            i = j + 1
        else:
            terms.append(_number(ordered[i]))
            i += 1
    return ",".join(terms)


def chunk_specs(frames, size: int) -> list[str]:
    """The frames in order, cut into consecutive chunks of ``size``, one spec per chunk."""
    ordered = sorted(set(map(float, frames)))
    return [format_frames(ordered[k:k + size]) for k in range(0, len(ordered), size)]

"""A cap on the memory taken while a file is decoded or written, so a decoding bomb fails
instead of the machine.

A 700-byte usdc can declare a compressed array of billions of elements; usd-core decodes it
when the value is read, and no API tells its size first. Under a data-segment limit
(``RLIMIT_DATA``: heap and private writable mappings, not address space reserved but unused)
the allocation fails instead: usd-core turns it into an error on the file, numpy and pygltflib
into a ``MemoryError``. The limit is held only while files are decoded or written: OpenBLAS,
loaded with scipy for the solve, retries a failed allocation forever, so the numerical phase
must never run under it (its arrays are bounded by the frame cap instead). Linux enforces the
limit; elsewhere it is advisory.

Also here, the bake's other memory policy: the allocator setting that keeps a frame's freed
temporaries for the next frame.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import sys
from collections.abc import Iterator

DEFAULT_SHARE = 0.8  # of physical memory: the default cap leaves room for the rest of the node
MINIMUM = 512 << 20  # below what the process holds before any input, usd-core can crash
_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def parse_size(text: str) -> int | None:
    """Bytes from ``512M``, ``16G``, ``2.5G`` or a plain byte count; ``none`` means no cap."""
    if text.strip().lower() in ("none", "unlimited"):
        return None
    match = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([KMGT]?)(?:i?B)?\s*", text, re.I)
    if match is None or float(match[1]) <= 0:
        raise ValueError(f"{text!r} is not a size (e.g. 512M, 16G, or none)")
    size = int(float(match[1]) * _UNITS[match[2].upper()])
    if size < MINIMUM:
        raise ValueError(f"{text!r} is below the {describe(MINIMUM)} a bake needs to run at all")
    return size


def physical_memory() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def default_cap() -> int | None:
    total = physical_memory()
    return None if total is None else int(total * DEFAULT_SHARE)


@contextlib.contextmanager
def capped(limit: int | None) -> Iterator[None]:
    """Hold this process's data limit at ``limit`` bytes (never above a limit already set)
    for the block, then give the previous limit back."""
    try:
        import resource
    except ImportError:  # not POSIX: no cap to set
        resource = None
    if limit is None or resource is None:
        yield
        return
    previous = resource.getrlimit(resource.RLIMIT_DATA)
    soft, hard = previous
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    lowered = soft == resource.RLIM_INFINITY or limit < soft
    if lowered:
        resource.setrlimit(resource.RLIMIT_DATA, (limit, hard))
    try:
        yield
    finally:
        if lowered:
            resource.setrlimit(resource.RLIMIT_DATA, previous)


def data_size() -> int | None:
    """This process's data segment (``VmData``, what ``RLIMIT_DATA`` is checked against) in
    bytes, or None where ``/proc`` does not tell."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmData:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def describe(limit: int | None) -> str:
    if limit is None:
        return "no cap"
    for unit in ("T", "G", "M", "K"):
        if limit >= _UNITS[unit]:
            return f"{limit / _UNITS[unit]:.3g} {unit}iB"
    return f"{limit} bytes"


# glibc's mallopt parameters (malloc.h) and the values a bake wants.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_KEEP_FREE_TOP = 1 << 30
_MAP_ABOVE = 32 << 20  # glibc's largest mmap threshold on 64-bit systems


def keep_freed_memory() -> bool:
    """Have glibc's malloc keep the memory a frame frees for the next frame; True if it did.

    A corrected frame allocates some fifty arrays of 1 to 10 MB. By default glibc maps the
    first ones fresh from the kernel and, in the frame threads' arenas, hands freed memory
    straight back, so every frame faults its pages in again: 1.7 million page faults and
    6 s of kernel time in a 480-frame, 100k-point bake on two threads (1.9 s on one), against
    0.35 million and 2 s once freed memory is kept. The memory kept is one frame's working
    set per thread, and the cap (:func:`capped`) still applies. A no-op where the C library
    has no ``mallopt`` (macOS, Windows) or ignores it (musl).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _MAP_ABOVE) and mallopt(_M_TRIM_THRESHOLD,
                                                                  _KEEP_FREE_TOP))

"""What the fuzz suite and the atheris harnesses share: seed inputs, structural mutations, and the
oracle that says whether one outcome is acceptable.

An outcome is acceptable when the bake succeeds and every published number is finite, or when
it fails with a documented error (a ``VolskinError``, which carries its exit code). Anything
else (an unexpected exception, a case running past ``CASE_SECONDS``, a ``MemoryError`` under
the address-space bound) is a fault. A fault is identified by a short signature (exception type
plus the innermost volskin function), so that faults already known and owned elsewhere can be
listed in ``KNOWN_FAULTS`` while any new one fails the suite.
"""

from __future__ import annotations

import base64
import contextlib
import copy
import faulthandler
import json
import math
import re
import resource
import signal
import struct
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from volskin_cli.bake import BakeOptions, bake
from volskin_cli.config import load_settings
from volskin_cli.errors import VolskinError

CASE_SECONDS = 20.0
MEMORY_BOUND = 2 << 30  # bytes of address space a case may add
DOCUMENTED_EXIT_CODES = {0, 2, 64, 65, 66, 69, 73, 74}

# Faults the fuzz suite found and that are not fixed yet, by signature, with an example; any
# other fault fails the suite. Every fault found while issue 13 was built is fixed.
KNOWN_FAULTS: dict[str, str] = {}

# -- seeds ----------------------------------------------------------------------------------


def gltf_seed(path: Path) -> dict:
    return json.loads(path.read_text())


def glb_from_gltf(doc: dict) -> bytes:
    """A GLB holding ``doc`` with its single data-URI buffer as the BIN chunk."""
    doc = json.loads(json.dumps(doc))
    (buffer,) = doc["buffers"]
    blob = base64.b64decode(buffer.pop("uri").split(",", 1)[1])
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    chunks = (struct.pack("<II", len(text), 0x4E4F534A) + text
              + struct.pack("<II", len(blob), 0x004E4942) + blob)
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks


# -- mutations ------------------------------------------------------------------------------
WRONG_VALUES = [None, True, "x", "", [], {}, [1, 2], {"a": 1}, 0, -1, -2**31, 2**31, 2**53 + 1,
                2**64, 10**30, 0.5, -0.0, 1e308, -1e308, float("nan"), float("inf"),
                float("-inf"), 3.4e38, 1e-320]


def json_paths(value, prefix=()) -> list[tuple]:
    """Every path (tuple of keys/indices) into a JSON value, the root first."""
    paths = [prefix]
    if isinstance(value, dict):
        for key, item in value.items():
            paths += json_paths(item, (*prefix, key))
    elif isinstance(value, list):
        for index, item in enumerate(value[:64]):  # long arrays: their head is enough
            paths += json_paths(item, (*prefix, index))
    return paths


def _parent(doc, path):
    node = doc
    for key in path[:-1]:
        node = node[key]
    return node


def mutate_json(doc, path: tuple, kind: str, value=None):
    """Apply one structural mutation at ``path`` in place; return ``doc`` (maybe replaced)."""
    value = copy.deepcopy(value)  # WRONG_VALUES' lists and dicts must never be mutated later
    if not path:
        return value if kind == "replace" else doc
    parent, key = _parent(doc, path), path[-1]
    if kind == "replace":
        parent[key] = value
    elif kind == "delete":
        del parent[key]
    elif kind == "deepen":
        depth = value if isinstance(value, int) and value > 0 else 64
        if depth > 500:  # beyond what json.dumps nests: spliced in as text by dump_json
            parent[key] = f"__DEEP_{depth}__"
        else:
            nested = parent[key]
            for _ in range(depth):
                nested = [nested]
            parent[key] = nested
    elif kind == "duplicate" and isinstance(parent, list):
        parent.insert(key, json.loads(json.dumps(parent[key])))
    elif kind == "grow" and isinstance(parent[key], list):
        parent[key] = parent[key] * 3
    elif kind == "number" and isinstance(parent[key], (int, float)) \
            and not isinstance(parent[key], bool):
        parent[key] = type(parent[key])(parent[key] + (value or 1)) \
            if isinstance(value, (int, float)) and math.isfinite(parent[key] + (value or 1)) \
            else value
    return doc


def dump_json(doc) -> str:
    """JSON text; NaN/Infinity tokens stay (invalid JSON is an input like any other)."""
    return re.sub(r'"__DEEP_(\d+)__"', lambda m: "[" * int(m[1]) + "0" + "]" * int(m[1]),
                  json.dumps(doc))


def mutate_glb(data: bytes, edits: list[tuple[str, int, int]]) -> bytes:
    """Byte-level mutations: ``("flip", offset, bit)``, ``("set32", offset, value)`` (header and
    chunk lengths/types live at 0..20), ``("cut", offset, 0)``, ``("grow", count, byte)``."""
    data = bytearray(data)
    for kind, a, b in edits:
        if not data and kind != "grow":
            continue
        if kind == "flip":
            data[a % len(data)] ^= 1 << (b % 8)
        elif kind == "set32":
            offset = a % max(len(data) - 3, 1)
            data[offset:offset + 4] = struct.pack("<I", b % 2**32)
        elif kind == "cut":
            del data[a % len(data):]
        elif kind == "grow":
            data += bytes([b % 256]) * (a % 4096)
    return bytes(data)


USDA_TOKEN = re.compile(r'-?\d+(?:\.\d*)?(?:e[-+]?\d+)?|[A-Za-z_][\w:.]*|"[^"\n]*"|@[^@]*@|\S')
NUMBER_SWAPS = ["nan", "inf", "-inf", "-1", "0", "1e308", "-1e308", "99999999999999999999",
                "4294967296", "-2147483649", "1e-400", "0x10", "1.5", "-0"]


def usda_tokens(text: str) -> list[re.Match]:
    return list(USDA_TOKEN.finditer(text))


def mutate_usda(text: str, edits: list[tuple[str, int, str]]) -> str:
    """Token mutations: ``("number", i, replacement)`` replaces the i-th number token,
    ``("token", i, other)`` replaces the i-th token by another token of the file,
    ``("delete", i, "")`` and ``("repeat", i, "")`` delete or double it."""
    for kind, index, replacement in edits:
        tokens = usda_tokens(text)
        if kind == "number":
            tokens = [t for t in tokens if re.fullmatch(r"-?\d.*", t.group())]
        if not tokens:
            continue
        match = tokens[index % len(tokens)]
        new = {"number": replacement, "token": replacement, "delete": "",
               "repeat": match.group() + " " + match.group()}[kind]
        text = text[:match.start()] + new + text[match.end():]
    return text


# -- the oracle -----------------------------------------------------------------------------
class CaseTimeout(BaseException):
    """A case ran past ``CASE_SECONDS``."""


@dataclass
class Outcome:
    ok: bool                   # success with finite output, or a documented error
    fault: str | None = None   # signature of a fault (None when ok)
    detail: str = ""           # the error line or the traceback summary


def signature(error: BaseException) -> str:
    """Exception type plus the innermost frame inside volskin_cli (file:function)."""
    frames = [f for f in traceback.extract_tb(error.__traceback__) if "volskin_cli" in f.filename]
    where = f"{Path(frames[-1].filename).stem}.{frames[-1].name}" if frames else "?"
    return f"{type(error).__name__}@{where}"


@contextlib.contextmanager
def bounded(seconds: float = CASE_SECONDS, memory: int = MEMORY_BOUND):
    """Raise CaseTimeout after ``seconds`` (wall clock) and cap the address space. A case stuck
    in native code never sees the alarm: after three times ``seconds`` faulthandler prints
    every thread's stack and ends the process, so a hang fails the run instead of stalling it."""
    def expire(signum, frame):  # noqa: ARG001
        raise CaseTimeout

    previous_handler = signal.signal(signal.SIGALRM, expire)
    previous_limit = resource.getrlimit(resource.RLIMIT_AS)
    with open("/proc/self/statm") as statm:
        in_use = int(statm.read().split()[0]) * resource.getpagesize()
    hard = previous_limit[1]
    soft = in_use + memory if hard == resource.RLIM_INFINITY else min(in_use + memory, hard)
    resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(3 * seconds, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        signal.setitimer(signal.ITIMER_REAL, 0)
        resource.setrlimit(resource.RLIMIT_AS, previous_limit)
        signal.signal(signal.SIGALRM, previous_handler)


def run_case(source: Path, target: Path, method: str = "none") -> Outcome:
    """Bake ``source`` to ``target`` in-process under the bounds; judge the outcome."""
    options = BakeOptions(settings=replace(load_settings(), method=method))
    try:
        with bounded():
            bake(source, target, options)
    except VolskinError as error:
        if target.exists():
            return Outcome(False, "published-on-error", str(error))
        return Outcome(True, None, str(error))
    except CaseTimeout:
        return Outcome(False, f"timeout@{source.suffix.lstrip('.')}", f"over {CASE_SECONDS:g} s")
    except MemoryError as error:
        return Outcome(False, signature(error), "memory past the bound")
    except RecursionError as error:
        return Outcome(False, signature(error), "recursion")
    except Exception as error:  # noqa: BLE001 - that is the point of the oracle
        return Outcome(False, signature(error), _summary(error))
    if not target.is_file():
        return Outcome(False, "success-without-output", str(target))
    problem = non_finite_output(target)
    if problem:
        return Outcome(False, f"non-finite-output@{source.suffix.lstrip('.')}", problem)
    return Outcome(True)


def _summary(error: BaseException) -> str:
    frames = traceback.extract_tb(error.__traceback__)[-3:]
    where = " <- ".join(f"{Path(f.filename).name}:{f.lineno} {f.name}" for f in reversed(frames))
    return f"{type(error).__name__}: {str(error)[:160]} at {where}"


def non_finite_output(target: Path) -> str | None:
    """Where a published file holds a non-finite number, or None."""
    suffix = target.suffix.lower()
    if suffix in (".usda", ".usdc", ".usd"):
        from pxr import Usd, UsdGeom

        stage = Usd.Stage.Open(str(target))
        for prim in stage.Traverse():
            for name in ("points", "normals", "extent"):
                attribute = prim.GetAttribute(name)
                if not attribute:
                    continue
                for time in attribute.GetTimeSamples() or [Usd.TimeCode.Default()]:
                    value = attribute.Get(time)
                    if value is not None and not np.isfinite(np.asarray(value)).all():
                        return f"{prim.GetPath()}.{name} at {time}"
            if prim.IsA(UsdGeom.Xformable):
                for time in UsdGeom.Xformable(prim).GetTimeSamples() or []:
                    matrix = UsdGeom.Xformable(prim).GetLocalTransformation(time)
                    if not np.isfinite(np.asarray(matrix)).all():
                        return f"{prim.GetPath()} transform at {time}"
        return None
    doc, blob = _gltf_parts(target)
    views = doc.get("bufferViews", [])
    for index, accessor in enumerate(doc.get("accessors", [])):
        if accessor.get("componentType") != 5126:
            continue
        refs = [(accessor.get("bufferView"), accessor.get("byteOffset", 0))]
        sparse = accessor.get("sparse")
        if sparse:
            refs.append((sparse["values"]["bufferView"], sparse["values"].get("byteOffset", 0)))
        for view_index, offset in refs:
            if view_index is None:
                continue
            view = views[view_index]
            start = view.get("byteOffset", 0) + offset
            data = np.frombuffer(blob[start:view.get("byteOffset", 0) + view["byteLength"]],
                                 "<f4", count=(view["byteLength"] - offset) // 4)
            if not np.isfinite(data).all():
                return f"accessors[{index}]"
    return None


def _gltf_parts(target: Path) -> tuple[dict, bytes]:
    data = target.read_bytes()
    if data[:4] == b"glTF":
        json_length = struct.unpack_from("<I", data, 12)[0]
        doc = json.loads(data[20:20 + json_length])
        rest = data[20 + json_length:]
        return doc, rest[8:] if len(rest) >= 8 else b""
    doc = json.loads(data)
    uri = unquote(doc["buffers"][0]["uri"])
    return doc, (target.parent / uri).read_bytes()

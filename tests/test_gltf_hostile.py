"""Hostile glTF: URIs that leave the asset's folder, devices and FIFOs, short or padded buffers,
deep and cyclic hierarchies, frame and fps bombs. Each one is a real CLI run: one error line
naming the file and the field, the documented exit code, no output and no temporary file."""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ASSET_GENERATOR, run_cli
from pxr import Usd, UsdGeom
from test_gltf_decoding import strip_file

SKIN_01 = ASSET_GENERATOR / "Animation_Skin_01"
SECRET = b"volskin-test-secret-bytes"


def asset(tmp_path: Path, edit=None, *, bin_name: str | None = "Animation_Skin_01.bin") -> Path:
    """Animation_Skin_01 in ``tmp_path/asset`` (its .bin copied under ``bin_name``)."""
    folder = tmp_path / "asset"
    folder.mkdir(exist_ok=True)
    doc = json.loads(SKIN_01.with_suffix(".gltf").read_text())
    if bin_name is not None:
        (folder / bin_name).write_bytes(SKIN_01.with_suffix(".bin").read_bytes())
    if edit:
        edit(doc, folder)
    path = folder / "skin.gltf"
    path.write_text(json.dumps(doc))
    return path


def outside_bin(tmp_path: Path) -> Path:
    """A valid copy of the buffer outside the asset's folder."""
    path = tmp_path / "outside.bin"
    path.write_bytes(SKIN_01.with_suffix(".bin").read_bytes())
    return path


def bake(source: Path, out: Path, *args, timeout: float = 120):
    return subprocess.run([sys.executable, "-m", "volskin_cli", "bake", str(source), str(out),
                           "--progress", "none", "--method", "none", *map(str, args)],
                          capture_output=True, text=True, stdin=subprocess.DEVNULL,
                          timeout=timeout)


def assert_refused(result, source: Path, out_dir: Path, needle: str, code: int = 65) -> None:
    assert result.returncode == code, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"volskin: error: {source}: "), lines[0]
    assert needle in lines[0], lines[0]
    assert "Traceback" not in result.stderr
    assert list(out_dir.iterdir()) == []


def set_buffer_uri(uri_of):
    def edit(doc, folder):
        doc["buffers"][0]["uri"] = uri_of(folder)
    return edit


def _absolute(tmp_path):
    target = outside_bin(tmp_path)
    return asset(tmp_path, set_buffer_uri(lambda folder: str(target)), bin_name=None)


def _dot_dot(tmp_path):
    outside_bin(tmp_path)
    return asset(tmp_path, set_buffer_uri(lambda folder: "../outside.bin"), bin_name=None)


def _encoded_dot_dot(tmp_path):
    outside_bin(tmp_path)
    return asset(tmp_path, set_buffer_uri(lambda folder: "%2E%2E%2Foutside.bin"), bin_name=None)


def _inner_dot_dot(tmp_path):  # sub/../../outside.bin: starts inside, ends outside
    outside_bin(tmp_path)

    def edit(doc, folder):
        (folder / "sub").mkdir()
        doc["buffers"][0]["uri"] = "sub/%2e%2e/../outside.bin"
    return asset(tmp_path, edit, bin_name=None)


def _symlink_out(tmp_path):
    target = outside_bin(tmp_path)

    def edit(doc, folder):
        (folder / "link.bin").symlink_to(target)
        doc["buffers"][0]["uri"] = "link.bin"
    return asset(tmp_path, edit, bin_name=None)


def _symlinked_folder_out(tmp_path):
    outside_bin(tmp_path)

    def edit(doc, folder):
        (folder / "data").symlink_to(tmp_path)
        doc["buffers"][0]["uri"] = "data/outside.bin"
    return asset(tmp_path, edit, bin_name=None)


def _image_outside(tmp_path):
    secret = tmp_path / "hostname"
    secret.write_bytes(SECRET)
    return asset(tmp_path, lambda doc, folder: doc.update(images=[{"uri": str(secret)}]))


def _dev_zero_link(tmp_path):
    def edit(doc, folder):
        (folder / "zero.bin").symlink_to("/dev/zero")
        doc["buffers"][0]["uri"] = "zero.bin"
    return asset(tmp_path, edit, bin_name=None)


def _directory(tmp_path):
    def edit(doc, folder):
        (folder / "dir.bin").mkdir()
        doc["buffers"][0]["uri"] = "dir.bin"
    return asset(tmp_path, edit, bin_name=None)


def _fifo(tmp_path):
    def edit(doc, folder):
        os.mkfifo(folder / "pipe.bin")
        doc["buffers"][0]["uri"] = "pipe.bin"
    return asset(tmp_path, edit, bin_name=None)


def _image_fifo(tmp_path):
    def edit(doc, folder):
        os.mkfifo(folder / "pipe.png")
        doc["images"] = [{"uri": "pipe.png"}]
    return asset(tmp_path, edit)


def _short_file(tmp_path):
    def edit(doc, folder):
        (folder / "short.bin").write_bytes(SKIN_01.with_suffix(".bin").read_bytes()[:-4])
        doc["buffers"][0]["uri"] = "short.bin"
    return asset(tmp_path, edit, bin_name=None)


REFUSED = [
    (_absolute, "buffers[0].uri: absolute path"),
    (_dot_dot, "buffers[0].uri: '../outside.bin' lies outside the asset's folder"),
    (_encoded_dot_dot, "buffers[0].uri: '../outside.bin' lies outside the asset's folder"),
    (_inner_dot_dot, "lies outside the asset's folder"),
    (_symlink_out, "buffers[0].uri: 'link.bin' lies outside the asset's folder"),
    (_symlinked_folder_out, "lies outside the asset's folder"),
    (_image_outside, "images[0].uri: absolute path"),
    (_dev_zero_link, "buffers[0].uri: 'zero.bin' lies outside the asset's folder"),
    (_directory, "buffers[0].uri: 'dir.bin' is not a regular file"),
    (_fifo, "buffers[0].uri: 'pipe.bin' is not a regular file"),
    (_image_fifo, "images[0].uri: 'pipe.png' is not a regular file"),
    (_short_file, "buffers[0].uri: file 'short.bin' holds 448 bytes, byteLength says 452"),
]


@pytest.mark.parametrize("make, needle", REFUSED, ids=lambda v: getattr(v, "__name__", None))
def test_uris_read_only_regular_files_inside_the_asset_folder(make, needle, tmp_path):
    source = make(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    started = time.monotonic()
    result = bake(source, out / "baked.gltf", timeout=60)  # a FIFO must never block
    assert time.monotonic() - started < 60
    assert_refused(result, source, out, needle)


@pytest.mark.parametrize("make", [_absolute, _dot_dot, _symlink_out, _image_outside])
def test_allow_outside_assets_reads_them(make, tmp_path):
    source = make(tmp_path)
    out = tmp_path / "baked.glb"
    result = bake(source, out, "--allow-outside-assets")
    assert result.returncode == 0, result.stderr
    assert (SECRET in out.read_bytes()) == (make is _image_outside)


def test_allow_outside_assets_still_refuses_devices(tmp_path):
    source = _dev_zero_link(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    result = bake(source, out / "baked.glb", "--allow-outside-assets", timeout=60)
    assert_refused(result, source, out, "'zero.bin' is not a regular file")


def test_symlink_inside_the_folder_and_relative_dot_dot_that_stays_inside(tmp_path):
    def edit(doc, folder):
        (folder / "sub").mkdir()
        (folder / "sub" / "link.bin").symlink_to(folder / "Animation_Skin_01.bin")
        doc["buffers"][0]["uri"] = "sub/../sub/link.bin"
    source = asset(tmp_path, edit)
    result = bake(source, tmp_path / "baked.usda")
    assert result.returncode == 0, result.stderr


def test_a_buffer_file_is_read_only_up_to_its_byte_length(tmp_path):
    """Bytes past ``byteLength`` (here a secret appended to the .bin) never reach the output."""
    def edit(doc, folder):
        data = SKIN_01.with_suffix(".bin").read_bytes()
        (folder / "padded.bin").write_bytes(data + SECRET * 1000)
        doc["buffers"][0]["uri"] = "padded.bin"
    source = asset(tmp_path, edit, bin_name=None)
    out = tmp_path / "baked.glb"
    result = bake(source, out)
    assert result.returncode == 0, result.stderr
    assert SECRET not in out.read_bytes()


def test_the_input_itself_must_be_a_regular_file(tmp_path):
    fifo = tmp_path / "pipe.gltf"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    out.mkdir()
    result = bake(fifo, out / "baked.glb", timeout=60)
    assert_refused(result, fifo, out, "not a regular file", code=66)


# -- hierarchies (item 11) ---------------------------------------------------------------------
def chain_file(tmp_path: Path, depth: int, *, ring: bool = False) -> Path:
    """``strip_file``'s skinned strip with its joint at the end of a ``depth``-node chain, each
    link translating by +0.001 in x; ``ring`` closes the chain into a cycle instead."""
    path, _ = strip_file(tmp_path, 5)
    doc = json.loads(path.read_text())
    first = len(doc["nodes"])
    doc["nodes"] += [{"translation": [0.001, 0, 0], "children": [first + i + 1]}
                     for i in range(depth)]
    doc["nodes"][-1]["children"] = [first if ring else 1]
    doc["scenes"] = [{"nodes": [0] if ring else [0, first]}]
    path.write_text(json.dumps(doc))
    return path


def test_a_5000_deep_node_chain_bakes(tmp_path):
    source = chain_file(tmp_path, 5000)
    out = tmp_path / "out.usda"
    result = run_cli("bake", source, out, "--method", "none", "--fps", "2", "-q")
    assert result.returncode == 0, result.stderr
    stage = Usd.Stage.Open(str(out))
    (mesh,) = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    strip = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float64)
    for frame, shift in enumerate([0.0, 0.5, 1.0]):  # the joint's own key moves +1 x in 1 s
        points = np.array(UsdGeom.Mesh(mesh).GetPointsAttr().Get(frame), np.float64)
        np.testing.assert_allclose(points, strip + [5000 * 0.001 + shift, 0, 0], atol=1e-4)


def test_a_100k_node_cycle_is_found_in_linear_time(tmp_path):
    source = chain_file(tmp_path, 100_000, ring=True)
    out = tmp_path / "out"
    out.mkdir()
    started = time.monotonic()
    result = bake(source, out / "baked.glb")
    assert time.monotonic() - started < 30  # O(N²) took about 25 minutes
    assert_refused(result, source, out, "node hierarchy has a cycle through node")


# -- frames and fps (item 12) ------------------------------------------------------------------
def late_key_file(tmp_path: Path, seconds: float) -> Path:
    path, _ = strip_file(tmp_path, 5)
    doc = json.loads(path.read_text())
    doc["animations"][0]["samplers"][0]["input"] = len(doc["accessors"])
    doc["accessors"].append({"bufferView": 4, "componentType": 5126, "count": 2,
                             "type": "SCALAR"})
    data = np.array([0.0, seconds], "<f4").tobytes()  # the key-time view, in the data URI
    head, payload = doc["buffers"][0]["uri"].split(",", 1)
    raw = bytearray(base64.b64decode(payload))
    start = doc["bufferViews"][4]["byteOffset"]
    raw[start:start + 8] = data
    doc["buffers"][0]["uri"] = f"{head},{base64.b64encode(bytes(raw)).decode()}"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("seconds", [1e5, 1e7, 3e38])
def test_a_far_key_is_capped_before_any_frame_is_built(seconds, tmp_path):
    source = late_key_file(tmp_path, seconds)
    out = tmp_path / "out"
    out.mkdir()
    result = bake(source, out / "baked.glb", timeout=60)
    assert_refused(result, source, out, "frames exceed the limit of")


def test_a_far_key_bakes_with_explicit_frames(tmp_path):
    source = late_key_file(tmp_path, 1e7)
    result = bake(source, tmp_path / "baked.glb", "--frames", "1-3")
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("fps", ["inf", "nan", "-1", "0", "abc"])
def test_fps_must_be_positive_and_finite(fps, tmp_path):
    path, _ = strip_file(tmp_path, 5)
    result = bake(path, tmp_path / "baked.glb", "--fps", fps)
    assert result.returncode == 2, result.stderr
    assert "--fps" in result.stderr and str(path) not in result.stderr
    assert not (tmp_path / "baked.glb").exists()


# -- CUBICSPLINE (item 3) ----------------------------------------------------------------------
def cubic_file(tmp_path: Path, path: str, values: np.ndarray) -> Path:
    """``strip_file`` with its joint's channel replaced by a CUBICSPLINE on ``path`` whose
    (2 keys × [in-tangent, value, out-tangent]) output is ``values``, in a second buffer."""
    source, _ = strip_file(tmp_path, 5)
    doc = json.loads(source.read_text())
    data = np.asarray(values, "<f4").tobytes()
    doc["buffers"].append({"uri": "data:application/gltf-buffer;base64,"
                           + base64.b64encode(data).decode(), "byteLength": len(data)})
    doc["bufferViews"].append({"buffer": 1, "byteLength": len(data)})
    doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5126,
                             "count": 6, "type": "VEC4" if path == "rotation" else "VEC3"})
    doc["animations"][0]["samplers"][0].update(output=len(doc["accessors"]) - 1,
                                               interpolation="CUBICSPLINE")
    doc["animations"][0]["channels"][0]["target"]["path"] = path
    source.write_text(json.dumps(doc))
    return source


def test_a_nan_cubicspline_tangent_is_refused(tmp_path):
    values = np.zeros((6, 3))
    values[2, 1] = np.nan  # the first key's out-tangent
    source = cubic_file(tmp_path, "translation", values)
    out = tmp_path / "out"
    out.mkdir()
    assert_refused(bake(source, out / "baked.glb"), source, out,
                   "animations[0].samplers[0].output (accessor 6): key values or tangents are "
                   "not finite")


def test_a_cubicspline_rotation_through_zero_is_refused(tmp_path):
    """q and -q with zero tangents: the Hermite value at t = 0.5 s is the zero quaternion."""
    values = np.zeros((6, 4))
    values[1] = [0, 0, 0, 1]
    values[4] = [0, 0, 0, -1]
    source = cubic_file(tmp_path, "rotation", values)
    out = tmp_path / "out"
    out.mkdir()
    assert_refused(bake(source, out / "baked.glb", "--fps", "2"), source, out,
                   "nodes[1]: transform is not finite at 0.5 s")


def test_prepare_honours_the_folder_rule_and_the_flag(tmp_path):
    source = _dot_dot(tmp_path)
    rig = tmp_path / "rigs" / "skin.rig"
    rig.parent.mkdir()
    refused = run_cli("prepare", source, rig)
    assert_refused(refused, source, rig.parent, "lies outside the asset's folder")
    allowed = run_cli("prepare", source, rig, "--allow-outside-assets", "-q")
    assert allowed.returncode == 0, allowed.stderr
    assert rig.exists()

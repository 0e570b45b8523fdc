"""Do no harm (issue 26): the referee's rows by hand, the pose-stress suite on four rigs, the
bake's own look checks, and what the precompute leaves alone."""

from __future__ import annotations

import json
import sys

import meshgen
import numpy as np
import pytest
from conftest import DATA, KHRONOS, REPO, SAMPLES
from pxr import Usd

sys.path.insert(0, str(REPO / "benchmarks"))
import harm_measures as hm  # noqa: E402
import stress  # noqa: E402

from volskin_cli.options import RegionOptions  # noqa: E402
from volskin_cli.regions import prepare_mesh  # noqa: E402
from volskin_cli.solver import correct_frame  # noqa: E402

FOX = DATA / "gltf" / "characters" / "Fox.glb"


def test_the_rows_by_hand():
    """Each row on cases whose value is known without the code under test."""
    plain = np.zeros((3, 4, 3))
    plain[:, :, 0] = [0, 1, 2, 3]  # four points on a line, edges of length 1
    edges = np.array([[0, 1], [1, 2], [2, 3]])
    moved = plain.copy()
    moved[1, 2, 1] = 0.5  # one point lifted half an edge at the middle frame
    ratio = hm.displacement_per_edge(moved, plain, edges)
    assert hm.spike(ratio) == pytest.approx(0.5)
    assert hm.spread(ratio) == pytest.approx(np.percentile([0, 0, 0.5, 0], 99))
    # The lift comes and goes in one frame: its edges' second difference is 2 × 0.5 / 1.
    assert hm.edge_jitter(moved, plain, edges) == pytest.approx(1.0)
    # A rigid rotation of the whole line counts alike for the output and plain skinning.
    angle = np.radians([0.0, 30.0, 75.0])
    turned = np.stack([np.stack([p * np.cos(a), p * np.sin(a), 0 * p], axis=1)
                       for p, a in zip(plain[:, :, 0], angle)])
    assert hm.edge_jitter(turned, turned, edges) > 0
    # Flips: one of two triangles turned over.
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    square = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]])
    folded = square.copy()
    folded[0, 3] = [1.0, 0.2, 0.0]  # past the diagonal: the second triangle turns over
    assert hm.flipped_share(folded, square, tris) == 0.5


def test_capped_zones_add_up_and_volume_left_reads_the_mesh():
    """Two zones of a closed box, capped at their shared ring by one centre (method.md §4.4),
    add up to the box's volume; squashing the box by 10 % is a 10 % change."""
    box = meshgen.box((1.0, 1.0, 2.0))
    tris = np.array([t[1:] for t in meshgen.fan_triangles(box)])
    points = box.points
    labels = (points[tris].mean(axis=1)[:, 2] > 1.0).astype(int)
    patches = hm.capped_patches(tris, labels)
    total = sum(hm.capped_volume(points[None], p)[0] for p in patches.values())
    assert total == pytest.approx(2.0) == hm.closed_volume(points[None], tris)[0]
    squashed = points * [1.0, 1.0, 0.9]
    left, change = hm.volume_left(squashed[None], squashed[None], points, tris)
    assert change == pytest.approx(0.1) and left == pytest.approx(10.0)


def test_the_stress_animation_is_smooth_bounded_and_seeded(tmp_path):
    """The pose-stress glTF moves a few joints far and the rest a little, smoothly, the same
    for the same seed: every joint's rotation away from its rest stays within the bend and
    twist amplitudes, and the largest one reaches most of the way there."""
    import pygltflib

    first = stress.stress_gltf(KHRONOS / "RiggedFigure.gltf", tmp_path / "a", 3, 2.0)
    again = stress.stress_gltf(KHRONOS / "RiggedFigure.gltf", tmp_path / "b", 3, 2.0)
    assert first.read_bytes() == again.read_bytes()
    gltf = pygltflib.GLTF2().load(str(first))
    animation = gltf.animations[0]
    rest = {j: np.array(gltf.nodes[j].rotation or [0, 0, 0, 1.0]) for j in gltf.skins[0].joints}
    blob = gltf.binary_blob()

    def values(accessor, width):
        view = gltf.bufferViews[gltf.accessors[accessor].bufferView]
        return np.frombuffer(blob, np.float32, gltf.accessors[accessor].count * width,
                             view.byteOffset).reshape(-1, width)

    times = values(animation.samplers[0].input, 1).ravel()
    assert np.allclose(np.diff(times), 1 / 24) and times[-1] == pytest.approx(2.0)
    largest = 0.0
    for channel in animation.channels:
        q = values(animation.samplers[channel.sampler].output, 4).astype(np.float64)
        r = rest[channel.target.node]
        # angle of rest⁻¹ · q: 2 acos |⟨rest, q⟩|
        angle = np.degrees(2 * np.arccos(np.clip(np.abs(q @ r), 0, 1)))
        assert angle.max() <= stress.BEND_DEGREES + stress.TWIST_DEGREES + 1e-3
        steps = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=1)), 0,
                                                 1)))
        assert steps.max() < 30  # band-limited: no jump between frames at 24 fps
        largest = max(largest, angle.max())
    assert largest > 60


@pytest.mark.parametrize(("name", "source"), [
    ("CesiumMan", KHRONOS / "CesiumMan.gltf"), ("RiggedFigure", KHRONOS / "RiggedFigure.gltf"),
    ("Fox", FOX), ("elbow", SAMPLES / "elbow.usda")])
def test_random_poses_stay_bounded_and_the_bake_reads_its_own_harm(name, source, tmp_path):
    """A seeded second of random poses. Measured by the referee against plain skinning and dual
    quaternions of the same frames, the default bake is finite and no point moves further
    than the harm table's spike row allows (the displacement is saturated by construction);
    every held volume no limit held back is exact; and the bake's own look checks (what it
    warns on) read the same spike, pop and flips as the referee. The other rows on random
    poses are the benchmark's (``benchmarks/stress.py``; README)."""
    if source.suffix == ".usda":
        moved = stress.stress_usd(source, tmp_path / name, 5, 1.0)
    else:
        moved = stress.stress_gltf(source, tmp_path / name, 5, 1.0)
    rigs = stress.mesh_rigs(moved, [])
    points, reports = {}, {}
    for config, args in (("plain", stress.CONFIGS["plain"]), ("DQS", stress.CONFIGS["DQS"]),
                         ("default", [])):
        out = tmp_path / f"{name}.{config}.usdc"
        reports[config] = stress.run_bake(moved, out, args)
        stage = Usd.Stage.Open(str(out))
        points[config] = {rig.prim_path: stress.read_points(stage, rig) for rig in rigs}
    report = reports["default"]
    for rig, mesh in zip(rigs, report["meshes"]):
        values = stress.mesh_rows(rig, {c: points[c][rig.prim_path] for c in points}, None)
        bake = values["default"]
        assert bake["finite"]
        assert stress.passes("spike", bake["spike"], values), (bake["spike"], values["DQS"])
        worst = mesh["harm"]["worst"]
        # The bake measures its own float64 points, the referee the stored float32 ones.
        for figure in ("spike", "pop", "flips"):
            assert worst[figure]["value"] == pytest.approx(bake[figure], rel=2e-3, abs=2e-4)
        assert worst["pop"]["plain"] == pytest.approx(values["plain"]["pop"], rel=2e-3,
                                                      abs=2e-4)
        for frame in mesh["per_frame"]:
            for shell in frame["constraints"]:
                if shell["corrected"] and not shell["limited"] and frame["iterations"]:
                    assert abs(shell["rel_error_after"]) < 1e-9


def test_a_bake_past_a_limit_warns_even_quietly_and_can_fail(tmp_path, cli):
    """Holding every joint zone of the Fox exactly (``--hold each``) turns triangles over
    against plain skinning, which the referee sees too: the bake warns once per figure past
    its limit, naming the prim and time, even with -q, and ``--fail-on harm`` makes it exit 3
    with the output written; the default bake of the same frames passes."""
    out, plain = tmp_path / "each.usdc", tmp_path / "plain.usdc"
    result = cli("bake", FOX, out, "--animation", "Walk", "--hold", "each", "-q",
                 "--report", tmp_path / "r.json")
    assert result.returncode == 0, result.stderr
    flips = [line for line in result.stderr.splitlines() if "turn over" in line]
    assert len(flips) == 1 and "/scene/fox/fox1_p0: at time " in flips[0], result.stderr
    cli("bake", FOX, plain, "--animation", "Walk", "--method", "none", "-q", check=True)
    rig = stress.mesh_rigs(FOX, ["--animation", "Walk"])[0]
    share = hm.flipped_share(stress.read_points(Usd.Stage.Open(str(out)), rig),
                             stress.read_points(Usd.Stage.Open(str(plain)), rig), rig.tris)
    report = json.loads((tmp_path / "r.json").read_text())
    assert share > 0.002
    assert report["summary"]["harm"]["flips"]["value"] == pytest.approx(share, abs=1e-9)
    failed = cli("bake", FOX, out, "--animation", "Walk", "--hold", "each", "-q",
                 "--fail-on", "harm")
    assert failed.returncode == 3 and out.is_file()
    assert "look checks past their limits" in failed.stderr.splitlines()[-1]
    calm = cli("bake", FOX, tmp_path / "calm.usdc", "--animation", "Walk", "-q",
               "--fail-on", "harm")
    assert calm.returncode == 0, calm.stderr


@pytest.mark.parametrize(("source", "args"), [
    (SAMPLES / "candy_wrapper.usda", []), (FOX, ["--animation", "Walk"])],
    ids=["candy_wrapper", "FoxWalk"])
def test_the_look_checks_grant_the_kernel_its_own_figures(source, args, tmp_path, cli):
    """The candy wrapper twists 180°: kept round, its points move 5.7 local edges from the
    pinched linear skin and the pinch's folded triangles turn back, as dual quaternions do
    (the harm table's spike and flips rows grant dual quaternions' own figure). The bake
    grants its kernel's uncorrected points the same and stays quiet there, which the referee
    justifies: the kernel's figures, measured on the hybrid kernel's own bake, are what the
    report names, no more than dual quaternions' at any frame, and the default bake passes
    both rows against dual quaternions. The Fox (welded: 1,728 points, 290 places) checks the
    kernel's points are welded as the bake's are."""
    result = cli("bake", source, tmp_path / "default.usdc", *args, "-q", "--report",
                 tmp_path / "r.json", "--fail-on", "harm")
    assert result.returncode == 0 and result.stderr == "", result.stderr
    rig = stress.mesh_rigs(source, args)[0]
    points = {}
    for name, extra in (("plain", ["--method", "none"]), ("DQS", stress.CONFIGS["DQS"]),
                        ("kernel", ["--method", "none", "--skinning", "hybrid"])):
        cli("bake", source, tmp_path / f"{name}.usdc", *args, "-q", *extra, check=True)
        points[name] = stress.read_points(Usd.Stage.Open(str(tmp_path / f"{name}.usdc")), rig)
    points["default"] = stress.read_points(Usd.Stage.Open(str(tmp_path / "default.usdc")), rig)
    plain = points["plain"]
    spikes = {name: hm.displacement_per_edge(x, plain, rig.edges).max(axis=1)
              for name, x in points.items()}
    flips = {name: np.array([hm.flipped_share(x[t:t + 1], plain[t:t + 1], rig.tris)
                             for t in range(len(plain))]) for name, x in points.items()}
    assert (spikes["kernel"] <= spikes["DQS"] + 1e-6).all()
    assert (flips["kernel"] <= flips["DQS"]).all()
    if source.name == "candy_wrapper.usda":
        assert spikes["kernel"].max() > 4 and flips["kernel"].max() > 0.01  # past fixed limits
    else:
        assert len(rig.rest) < rig.mesh.num_points and spikes["kernel"].max() > 0.1
    values = stress.mesh_rows(rig, points, None)
    assert stress.passes("spike", values["default"]["spike"], values)
    assert stress.passes("flips", values["default"]["flips"], values)
    worst = json.loads((tmp_path / "r.json").read_text())["meshes"][0]["harm"]["worst"]
    # The limits come from the kernel's worst over the frames, as the table's from DQS's.
    assert worst["spike"]["kernel"] == pytest.approx(spikes["kernel"].max(), rel=2e-3)
    assert worst["spike"]["limit"] == pytest.approx(max(2.0, 1.25 * worst["spike"]["kernel"]))
    assert worst["flips"]["kernel"] == pytest.approx(flips["kernel"].max(), abs=1e-9)
    assert worst["flips"]["limit"] == pytest.approx(max(0.002, 1.5 * worst["flips"]["kernel"]))


def _tube_and_pieces():
    """A bent two-bone tube with three separate pieces on its second joint: a flat plate, a
    box whose stored weights sum to 1.6, and a small box on no joint zone of its own."""
    tube = meshgen.cylinder(12, 16, length=4.0, n_joints=2, blend=1.0)
    pieces = [meshgen.box((1.0, 1.0, 0.01), (3.0, 0.5, 0.0)),   # flat: V / A^1.5 ≈ 0.0035
              meshgen.box((0.5, 0.5, 0.5), (3.0, 2.5, 0.0)),
              meshgen.box((0.1, 0.1, 0.1), (3.0, 2.0, 0.0))]
    points, counts, indices = [tube.points], [tube.counts], [tube.indices]
    joints, weights = [tube.joint_indices], [tube.joint_weights]
    offset = len(tube.points)
    for k, piece in enumerate(pieces):
        points.append(piece.points)
        counts.append(piece.counts)
        indices.append(piece.indices + offset)
        offset += len(piece.points)
        joint = np.zeros((len(piece.points), tube.joint_indices.shape[1]), int)
        weight = np.zeros_like(joint, dtype=float)
        joint[:, :2] = [0, 1]
        weight[:, :2] = [0.5, 0.5] if k != 1 else [0.8, 0.8]
        joints.append(joint)
        weights.append(weight)
    return tube, (np.vstack(points), np.concatenate(counts), np.concatenate(indices),
                  np.vstack(joints), np.vstack(weights))


def test_ill_posed_pieces_are_left_alone_with_their_reason():
    """The precompute leaves a flat plate, a piece whose weights were rescaled by 1.6 and a
    small piece no joint zone spans as skinned, each with its reason; the tube still gets its
    volume back exactly, and the pieces do not move."""
    tube, (points, counts, indices, joints, weights) = _tube_and_pieces()
    sums = weights.sum(axis=1)
    pre = prepare_mesh(points, counts, indices, joints, weights / sums[:, None],
                       joint_names=tube.joint_names, joint_bind_xforms=tube.bind_xforms,
                       joint_parents=tube.parents, options=RegionOptions(), weight_sums=sums)
    reasons = pre.shell_left_alone
    assert reasons[0] is None and len(reasons) == 4
    assert "flat" in reasons[1] and "rescaled" in reasons[2] and "small piece" in reasons[3]
    rot = [meshgen.rotation((0, 0, 1), a) for a in (0.0, 1.2)]
    xforms = meshgen.chain_skinning_xforms(tube.bind_xforms, tube.parents, rot)
    skinned = meshgen.skin(points, joints, weights / sums[:, None], xforms)
    out, diag = correct_frame(pre, skinned)
    held = diag.constraints[0]
    assert held.corrected and abs(held.rel_error_after) < 1e-9
    pieces = slice(len(tube.points), None)
    np.testing.assert_array_equal(out[pieces], skinned[pieces])
    assert [c.reason.split(":")[0] for c in diag.constraints[1:]] == ["ill-posed"] * 3
    assert diag.uncorrected and all(r.startswith("ill-posed") for r in diag.uncorrected.values())


def test_what_is_left_alone_is_reported_once_per_kind(tmp_path, cli):
    """End to end, from a USD file: one warning line per kind (with -q too), the report lists
    every piece left alone, and they are not counted as uncorrected constraint-frames."""
    sys.path.insert(0, str(SAMPLES))
    from make_samples import Character, write_character

    source = write_character(tmp_path / "arm.usda", Character(bones=2, bend_degrees=90.0,
                                                              frames=4))
    stage = Usd.Stage.Open(str(source))
    from pxr import Gf, UsdGeom, UsdSkel, Vt

    arm = UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Arm"))
    points = list(arm.GetPointsAttr().Get())
    counts = list(arm.GetFaceVertexCountsAttr().Get())
    indices = list(arm.GetFaceVertexIndicesAttr().Get())
    plate = meshgen.box((0.5, 0.5, 0.005), (1.0, 0.6, 0.0))
    start = len(points)
    points += [Gf.Vec3f(*p) for p in plate.points]
    counts += list(plate.counts)
    indices += [int(i) + start for i in plate.indices]
    counts = [int(c) for c in counts]
    arm.GetPointsAttr().Set(Vt.Vec3fArray(points))
    arm.GetFaceVertexCountsAttr().Set(Vt.IntArray(counts))
    arm.GetFaceVertexIndicesAttr().Set(Vt.IntArray(indices))
    binding = UsdSkel.BindingAPI(arm.GetPrim())
    size = binding.GetJointIndicesPrimvar().GetElementSize()
    joint_indices = list(binding.GetJointIndicesPrimvar().Get())
    joint_weights = list(binding.GetJointWeightsPrimvar().Get())
    for _ in plate.points:  # half on each joint, across the bend
        joint_indices += [0, 1] + [0] * (int(size) - 2)
        joint_weights += [0.5, 0.5] + [0.0] * (int(size) - 2)
    binding.GetJointIndicesPrimvar().Set(Vt.IntArray(joint_indices))
    binding.GetJointWeightsPrimvar().Set(Vt.FloatArray(joint_weights))
    stage.GetRootLayer().Save()
    result = cli("bake", source, tmp_path / "out.usdc", "-q", "--report", tmp_path / "r.json")
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if "left as skinned" in line]
    assert len(lines) == 1 and "flat" in lines[0] and "/Character/Arm (shell 1)" in lines[0]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["meshes"][0]["left_alone"] == [
        {"shell": 1, "reason": "ill-posed: flat (its rest volume is tiny for its area)"}]
    assert report["summary"]["uncorrected_constraint_frames"] == 0

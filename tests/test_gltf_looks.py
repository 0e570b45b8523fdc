"""USD → glTF looks: UVs and display colours cross per corner, the point cache follows the split.

References: usd-core's own ``Primvar.ComputeFlattened`` for the authored values,
``UsdSkel.BakeSkinning`` for the points, the spec's TEXCOORD convention (origin top left:
``(s, 1 − t)``), the glTF file read by the independent ``gltf_reference``, and the Khronos
validator.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import OPENUSD, run_cli
from gltf_reference import Reference, validator_errors
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, Vt

ARM = "/World/arm/Arm"


def _arm_stage(path, author) -> Usd.Stage:
    """skinnedArm referenced under /World/arm, with ``author(mesh)`` adding primvars over it."""
    stage = Usd.Stage.CreateNew(str(path))
    arm = stage.DefinePrim("/World/arm")
    arm.GetReferences().AddReference(str(OPENUSD / "skinnedArm.usda"))
    author(UsdGeom.Mesh(stage.GetPrimAtPath(ARM)))
    stage.GetRootLayer().Save()
    return stage


def _corner_values(mesh: UsdGeom.Mesh, name: str) -> np.ndarray:
    """(corners, C): the primvar per face corner, from usd-core's ComputeFlattened."""
    primvar = UsdGeom.PrimvarsAPI(mesh).GetPrimvar(name)
    flat = np.array(primvar.ComputeFlattened(), np.float64)
    flat = flat.reshape(len(flat), -1)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    interpolation = primvar.GetInterpolation()
    if interpolation == UsdGeom.Tokens.faceVarying:
        return flat
    if interpolation == UsdGeom.Tokens.uniform:
        return np.repeat(flat, counts, axis=0)
    if interpolation == UsdGeom.Tokens.constant:
        return np.repeat(flat[:1], len(indices), axis=0)
    return flat[indices]


def _fan_corners(counts: np.ndarray) -> np.ndarray:
    """(F', 3) corner numbers of each polygon's triangle fan from its first corner."""
    rows, start = [], 0
    for count in counts:
        rows += [(start, start + j, start + j + 1) for j in range(1, count - 1)]
        start += count
    return np.array(rows)


def _seamed(mesh: UsdGeom.Mesh) -> None:
    """st faceVarying and indexed (each face its own unit square: seams at every edge),
    vertex normals, a vertex-interpolated second UV set, displayColor per face (indexed),
    constant opacity."""
    counts = mesh.GetFaceVertexCountsAttr().Get()
    api = UsdGeom.PrimvarsAPI(mesh)
    square = [(0, 0), (1, 0), (1, 1), (0, 1)]
    st_values = [Gf.Vec2f(0.1 * f + 0.05 * u, 0.5 * v) for f in range(len(counts))
                 for u, v in square]
    st = api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                           UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray(st_values))
    st.SetIndices(Vt.IntArray(list(range(sum(counts)))))
    points = len(mesh.GetPointsAttr().Get())
    mesh.GetNormalsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(1, i / points, 0) for i in range(points)]))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    uv2 = api.CreatePrimvar("uvDetail", Sdf.ValueTypeNames.TexCoord2fArray,
                            UsdGeom.Tokens.vertex)
    uv2.Set(Vt.Vec2fArray([Gf.Vec2f(i / points, 1 - i / points) for i in range(points)]))
    colour = api.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray,
                               UsdGeom.Tokens.uniform)
    colour.Set(Vt.Vec3fArray([Gf.Vec3f(1, 0, 0), Gf.Vec3f(0, 0.5, 1)]))
    colour.SetIndices(Vt.IntArray([f % 2 for f in range(len(counts))]))
    opacity = api.CreatePrimvar("displayOpacity", Sdf.ValueTypeNames.FloatArray,
                                UsdGeom.Tokens.constant)
    opacity.Set(Vt.FloatArray([0.25]))


def test_uvs_and_colours_cross_per_corner_and_the_cache_follows_the_split(tmp_path):
    """Every output triangle corner has its source corner's UVs (v flipped) and colour, and its
    source point's BakeSkinning position at every frame; the split adds vertices only at seams;
    the validator reports no errors."""
    stage = _arm_stage(tmp_path / "shot.usda", _seamed)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(ARM))
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    st, uv2 = _corner_values(mesh, "st"), _corner_values(mesh, "uvDetail")
    colour = np.c_[_corner_values(mesh, "displayColor"),
                   _corner_values(mesh, "displayOpacity")]

    run_cli("bake", tmp_path / "shot.usda", tmp_path / "out.glb", "--method", "none",
            "--progress", "none", "-q", check=True)
    assert validator_errors(tmp_path / "out.glb") == []
    out = Reference(tmp_path / "out.glb")
    (primitive,) = out.gltf.meshes[0].primitives
    attributes = primitive.attributes
    triangles = out.accessor(primitive.indices).reshape(-1, 3).astype(int)
    corners = _fan_corners(counts)
    assert triangles.shape == corners.shape
    vertex, corner = triangles.ravel(), corners.ravel()
    np.testing.assert_array_equal(out.accessor(attributes.TEXCOORD_0)[vertex],
                                  np.c_[st[corner, 0], 1 - st[corner, 1]].astype(np.float32))
    np.testing.assert_array_equal(out.accessor(attributes.TEXCOORD_1)[vertex],
                                  np.c_[uv2[corner, 0], 1 - uv2[corner, 1]].astype(np.float32))
    np.testing.assert_array_equal(out.accessor(attributes.COLOR_0)[vertex],
                                  colour[corner].astype(np.float32))
    rest_normals = np.array(mesh.GetNormalsAttr().Get(), np.float64)[indices[corner]]
    rest_normals /= np.linalg.norm(rest_normals, axis=1, keepdims=True)
    np.testing.assert_allclose(out.accessor(attributes.NORMAL)[vertex], rest_normals,
                               atol=1e-6)
    # One vertex per distinct (point, st, colour): each face corner has its own st here.
    assert out.gltf.accessors[attributes.POSITION].count == len(indices)

    baked_layer = Sdf.Layer.CreateAnonymous(".usda")
    baked_layer.TransferContent(stage.GetRootLayer())
    baked = Usd.Stage.Open(baked_layer)
    assert UsdSkel.BakeSkinning(baked.Traverse())
    points_attr = UsdGeom.Mesh(baked.GetPrimAtPath(ARM)).GetPointsAttr()
    times = points_attr.GetTimeSamples()
    base = out.accessor(attributes.POSITION)
    assert len(primitive.targets) == len(times)
    for target, time in zip(primitive.targets, times):
        shown = (base + out.accessor(target["POSITION"]))[vertex]
        expected = np.array(points_attr.Get(time), np.float64)[indices[corner]]
        np.testing.assert_allclose(shown, expected, rtol=0, atol=1e-5)


def _vertex_st(mesh: UsdGeom.Mesh) -> None:
    points = len(mesh.GetPointsAttr().Get())
    api = UsdGeom.PrimvarsAPI(mesh)
    api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        Vt.Vec2fArray([Gf.Vec2f(i / points, 0.25) for i in range(points)]))


def test_vertex_primvars_split_nothing(tmp_path):
    """UVs per point need no extra vertex: the output keeps the source's point count."""
    stage = _arm_stage(tmp_path / "shot.usda", _vertex_st)
    points = len(UsdGeom.Mesh(stage.GetPrimAtPath(ARM)).GetPointsAttr().Get())
    run_cli("bake", tmp_path / "shot.usda", tmp_path / "out.glb", "--method", "none",
            "--progress", "none", "-q", check=True)
    out = Reference(tmp_path / "out.glb")
    attributes = out.gltf.meshes[0].primitives[0].attributes
    assert out.gltf.accessors[attributes.POSITION].count == points
    np.testing.assert_allclose(out.accessor(attributes.TEXCOORD_0)[:, 1], 0.75)


def test_primvars_of_other_shapes_are_left_alone(tmp_path):
    """A single (not array) texCoord and 3-component texture coordinates have no glTF
    TEXCOORD: baked without them."""
    def author(mesh):
        api = UsdGeom.PrimvarsAPI(mesh)
        api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2f,
                          UsdGeom.Tokens.constant).Set(Gf.Vec2f(0.5, 0.5))
        api.CreatePrimvar("uvw", Sdf.ValueTypeNames.TexCoord3fArray,
                          UsdGeom.Tokens.constant).Set([Gf.Vec3f(0, 0, 0)])

    _arm_stage(tmp_path / "shot.usda", author)
    run_cli("bake", tmp_path / "shot.usda", tmp_path / "out.glb", "--progress", "none", "-q",
            check=True)
    assert Reference(tmp_path / "out.glb").gltf.meshes[0].primitives[0].attributes \
        .TEXCOORD_0 is None


@pytest.mark.parametrize("problem, expected", [
    ("size", "primvars:st: 3 values for 40 faceVarying elements"),
    ("index", "primvars:st: 1 indices outside 0..3"),
])
def test_a_malformed_uv_primvar_is_refused_naming_it(problem, expected, tmp_path):
    def author(mesh):
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
        if problem == "size":
            st.Set(Vt.Vec2fArray([Gf.Vec2f(0, 0)] * 3))
        else:
            st.Set(Vt.Vec2fArray([Gf.Vec2f(0, 0)] * 4))
            st.SetIndices(Vt.IntArray([0, 1, 2, 3] * 9 + [0, 1, 2, 4]))

    _arm_stage(tmp_path / "shot.usda", author)
    result = run_cli("bake", tmp_path / "shot.usda", tmp_path / "out.glb", "--progress",
                     "none")
    assert result.returncode == 65
    assert result.stderr.strip().splitlines()[-1].endswith(expected)
    assert ARM in result.stderr
    assert not (tmp_path / "out.glb").exists()
    # A USD output carries the input's primvars as they are: they are not read, so not refused.
    assert run_cli("bake", tmp_path / "shot.usda", tmp_path / "out.usdc", "-q").returncode == 0


def _png(path, rgba) -> bytes:
    """A 4×4 PNG of one colour, written by matplotlib; returns the file's bytes."""
    import matplotlib.image

    matplotlib.image.imsave(path, np.tile(np.asarray(rgba, float), (4, 4, 1)))
    return path.read_bytes()


def _texture(stage, material, name, file, st_input, **inputs) -> UsdShade.Shader:
    texture = UsdShade.Shader.Define(stage, f"{material.GetPath()}/{name}")
    texture.CreateIdAttr("UsdUVTexture")
    texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(file)
    texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_input)
    for key, value in inputs.items():
        kind = Sdf.ValueTypeNames.Float4 if key in ("scale", "bias") else \
            Sdf.ValueTypeNames.Token
        texture.CreateInput(key, kind).Set(value)
    for output, kind in (("rgb", Sdf.ValueTypeNames.Float3), ("r", Sdf.ValueTypeNames.Float),
                         ("g", Sdf.ValueTypeNames.Float), ("b", Sdf.ValueTypeNames.Float),
                         ("a", Sdf.ValueTypeNames.Float)):
        texture.CreateOutput(output, kind)
    return texture


def _looks_stage(tmp_path, separate_files: bool) -> tuple[Usd.Stage, dict[str, bytes]]:
    """The seamed arm with a bound UsdPreviewSurface: every mappable input textured or set,
    plus clearcoat (no glTF place); ``separate_files``: metallic and roughness in two images."""
    files = {name: _png(tmp_path / f"{name}.png", rgba) for name, rgba in (
        ("colour", (1, 0.5, 0, 0.5)), ("packed", (0, 0.3, 0.8, 1)), ("metal", (0, 0, 1, 1)),
        ("normal", (0.5, 0.5, 1, 1)), ("ao", (0.7, 0.7, 0.7, 1)))}
    stage = _arm_stage(tmp_path / "shot.usda", _seamed)
    material = UsdShade.Material.Define(stage, "/World/Looks/skin")
    surface = UsdShade.Shader.Define(stage, "/World/Looks/skin/surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    frame = material.CreateInput("frame:stPrimvarName", Sdf.ValueTypeNames.Token)
    frame.Set("st")
    readers = {}
    for varname in ("st", "uvDetail"):
        reader = UsdShade.Shader.Define(stage, f"/World/Looks/skin/read_{varname}")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        varname_input = reader.CreateInput("varname", Sdf.ValueTypeNames.Token)
        if varname == "st":
            varname_input.ConnectToSource(frame)
        else:
            varname_input.Set(varname)
        readers[varname] = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    colour = _texture(stage, material, "colour", "./colour.png", readers["st"],
                      wrapS="repeat", wrapT="mirror", scale=Gf.Vec4f(0.5, 0.5, 0.5, 1))
    packed = _texture(stage, material, "packed", "./packed.png", readers["st"])
    metal = _texture(stage, material, "metal", "./metal.png", readers["st"]) \
        if separate_files else packed
    normal = _texture(stage, material, "normal", "./normal.png", readers["uvDetail"],
                      wrapS="clamp", wrapT="clamp", scale=Gf.Vec4f(2, 2, 2, 1),
                      bias=Gf.Vec4f(-1, -1, -1, 0))
    ao = _texture(stage, material, "ao", "./ao.png", readers["st"])
    for name, kind, texture, output in (
            ("diffuseColor", Sdf.ValueTypeNames.Color3f, colour, "rgb"),
            ("opacity", Sdf.ValueTypeNames.Float, colour, "a"),
            ("roughness", Sdf.ValueTypeNames.Float, packed, "g"),
            ("metallic", Sdf.ValueTypeNames.Float, metal, "b"),
            ("normal", Sdf.ValueTypeNames.Normal3f, normal, "rgb"),
            ("occlusion", Sdf.ValueTypeNames.Float, ao, "r")):
        surface.CreateInput(name, kind).ConnectToSource(texture.GetOutput(output))
    surface.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.1, 0.2, 0.3))
    surface.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.4)
    surface.CreateInput("clearcoat", Sdf.ValueTypeNames.Float).Set(0.3)
    prim = stage.GetPrimAtPath(ARM)
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)
    stage.GetRootLayer().Save()
    return stage, files


def _image_bytes(out: Reference, texture_info) -> tuple[bytes, dict]:
    texture = out.gltf.textures[texture_info.index]
    image = out.gltf.images[texture.source]
    view = out.gltf.bufferViews[image.bufferView]
    data = out.blob(view.buffer)[view.byteOffset or 0:(view.byteOffset or 0) + view.byteLength]
    return data, out.gltf.samplers[texture.sampler]


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_a_bound_preview_surface_becomes_a_metallic_roughness_material(suffix, tmp_path):
    """Every UsdPreviewSurface input glTF has a place for lands there (glTF 2.0 §materials):
    the images are the texture files byte for byte, embedded; wrap modes, texture coordinate
    sets, factors and the alpha mode as authored; clearcoat is named in one warning."""
    _, files = _looks_stage(tmp_path, separate_files=False)
    target = tmp_path / f"out{suffix}"
    result = run_cli("bake", tmp_path / "shot.usda", target, "--method", "none", "--progress",
                     "none", check=True)
    warnings = [line for line in result.stderr.splitlines() if "material" in line]
    assert warnings == ["volskin: warning: 1 material(s) use a UsdPreviewSurface input glTF "
                        "has no place for: clearcoat"]
    assert validator_errors(target) == []
    out = Reference(target)
    (primitive,) = out.gltf.meshes[0].primitives
    material = out.gltf.materials[primitive.material]
    assert material.name == "skin"
    pbr = material.pbrMetallicRoughness
    assert pbr.baseColorFactor == [0.5, 0.5, 0.5, 1.0]
    assert (pbr.metallicFactor, pbr.roughnessFactor) == (1.0, 1.0)
    assert (material.alphaMode, material.alphaCutoff) == ("MASK", pytest.approx(0.4))
    assert material.emissiveFactor == pytest.approx([0.1, 0.2, 0.3])
    repeat, mirror, clamp = 10497, 33648, 33071
    for info, name, texcoord, wraps in (
            (pbr.baseColorTexture, "colour", 0, (repeat, mirror)),
            (pbr.metallicRoughnessTexture, "packed", 0, (repeat, repeat)),
            (material.normalTexture, "normal", 1, (clamp, clamp)),
            (material.occlusionTexture, "ao", 0, (repeat, repeat))):
        data, sampler = _image_bytes(out, info)
        assert data == files[name]
        assert (sampler.wrapS, sampler.wrapT) == wraps
        assert (info.texCoord or 0) == texcoord
    assert (material.normalTexture.scale or 1.0) == 1.0
    assert not list(tmp_path.glob(".volskin.tmp-*"))


def test_metallic_and_roughness_from_two_files_are_named_in_one_warning(tmp_path):
    _looks_stage(tmp_path, separate_files=True)
    result = run_cli("bake", tmp_path / "shot.usda", tmp_path / "out.glb", "--method", "none",
                     "--progress", "none", check=True)
    warnings = [line for line in result.stderr.splitlines() if "different files" in line]
    assert len(warnings) == 1 and "packed.png + metal.png" in warnings[0]
    out = Reference(tmp_path / "out.glb")
    pbr = out.gltf.materials[0].pbrMetallicRoughness
    assert _image_bytes(out, pbr.metallicRoughnessTexture)[0] == \
        (tmp_path / "packed.png").read_bytes()
    assert validator_errors(tmp_path / "out.glb") == []


def _box(stage, path) -> UsdGeom.Mesh:
    box = UsdGeom.Mesh.Define(stage, path)
    box.CreatePointsAttr([Gf.Vec3f(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    box.CreateFaceVertexCountsAttr([4] * 6)
    box.CreateFaceVertexIndicesAttr([0, 1, 3, 2, 4, 6, 7, 5, 0, 4, 5, 1, 2, 3, 7, 6, 0, 2, 6,
                                     4, 1, 5, 7, 3])
    return box


def _scene(mesh: UsdGeom.Mesh) -> None:
    """Beside the arm: a static box under an animated /World/props, with UVs and a material,
    and a box bound rigidly to the Hand joint."""
    stage = mesh.GetPrim().GetStage()
    props = UsdGeom.Xform.Define(stage, "/World/props")
    translate = props.AddTranslateOp()
    translate.Set(Gf.Vec3d(0, 0, 0), 1)
    translate.Set(Gf.Vec3d(3, 1, 0), 10)
    box = _box(stage, "/World/props/box")
    box.AddRotateYOp().Set(30.0)
    UsdGeom.PrimvarsAPI(box).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying).Set(
        Vt.Vec2fArray([Gf.Vec2f(u, v) for _ in range(6) for u, v in
                       ((0, 0), (1, 0), (1, 1), (0, 1))]))
    material = UsdShade.Material.Define(stage, "/World/Looks/paint")
    surface = UsdShade.Shader.Define(stage, "/World/Looks/paint/surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.2, 0.4, 0.6))
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.25)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(box.GetPrim()).Bind(material)
    watch = _box(stage, "/World/arm/Watch")
    binding = UsdSkel.BindingAPI.Apply(watch.GetPrim())
    binding.CreateSkeletonRel().SetTargets(["/World/arm/Skel"])
    binding.CreateJointIndicesPrimvar(constant=True).Set([2])
    binding.CreateJointWeightsPrimvar(constant=True).Set([1.0])


def test_static_and_rigid_meshes_cross_as_placed_nodes(tmp_path):
    """The static box and the rigidly bound box land where usd-core puts them at every frame
    (ComputeLocalToWorldTransform; for the rigid one after UsdSkel.BakeSkinning), in metres;
    the static one keeps its UVs and material; the validator reports no errors."""
    stage = _arm_stage(tmp_path / "shot.usda", _scene)
    result = run_cli("bake", tmp_path / "shot.usda", tmp_path / "out.glb", "--method", "none",
                     "--progress", "none", check=True)
    assert "warning" not in result.stderr
    assert validator_errors(tmp_path / "out.glb") == []
    out = Reference(tmp_path / "out.glb")
    nodes = {node.name: i for i, node in enumerate(out.gltf.nodes)}
    box = out.gltf.meshes[out.gltf.nodes[nodes["box"]].mesh]
    material = out.gltf.materials[box.primitives[0].material]
    assert material.pbrMetallicRoughness.baseColorFactor == pytest.approx([0.2, 0.4, 0.6, 1])
    assert material.pbrMetallicRoughness.roughnessFactor == 0.25
    assert box.primitives[0].attributes.TEXCOORD_0 is not None
    baked_layer = Sdf.Layer.CreateAnonymous(".usda")
    baked_layer.TransferContent(stage.GetRootLayer())
    baked = Usd.Stage.Open(baked_layer)
    assert UsdSkel.BakeSkinning(baked.Traverse())
    metres = UsdGeom.GetStageMetersPerUnit(stage)
    times = UsdGeom.Mesh(baked.GetPrimAtPath(ARM)).GetPointsAttr().GetTimeSamples()
    assert len(times) >= 2
    for name, path, source in (("box", "/World/props/box", stage),
                               ("Watch", "/World/arm/Watch", baked)):
        mesh = UsdGeom.Mesh(source.GetPrimAtPath(path))
        points = np.array(mesh.GetPointsAttr().Get(), np.float64)
        (primitive,) = out.gltf.meshes[out.gltf.nodes[nodes[name]].mesh].primitives
        for time in times:
            world = np.array(mesh.ComputeLocalToWorldTransform(time))
            expected = (points @ world[:3, :3] + world[3, :3]) * metres
            shown = out.world_positions(nodes[name], 0, (time - 1) / 24)
            if primitive.attributes.TEXCOORD_0 is None:
                np.testing.assert_allclose(shown, expected, atol=1e-6)
            else:  # split at the UV seams: compare each vertex with its own point
                for vertex in shown:
                    assert np.abs(expected - vertex).max(axis=1).min() < 1e-6
    moved = out.world_positions(nodes["Watch"], 0, (times[-1] - 1) / 24) - \
        out.world_positions(nodes["Watch"], 0, 0)
    assert np.abs(moved).max() > 1e-3  # the rigid box follows its joint


def test_split_vertices_decode_to_the_same_bytes_in_farm_chunks(tmp_path):
    """Issue 13 item 17 with seams: the split depends on topology and UVs only, so frames
    1-4 and 5-10 baked apart decode to the bytes of one 1-10 bake."""
    from test_gltf_write import assert_chunks_decode_as_the_whole

    _arm_stage(tmp_path / "shot.usda", _seamed)
    whole, first, second = (tmp_path / f"{n}.glb" for n in ("whole", "first", "second"))
    for target, frames in ((whole, "1-10"), (first, "1-4"), (second, "5-10")):
        run_cli("bake", tmp_path / "shot.usda", target, "--frames", frames, "--progress",
                "none", "-q", check=True)
    assert_chunks_decode_as_the_whole(whole, first, second, frames=10)


def _cameras_and_lights(mesh: UsdGeom.Mesh) -> None:
    from pxr import UsdLux

    stage = mesh.GetPrim().GetStage()
    camera = UsdGeom.Camera.Define(stage, "/World/shot/cam")
    camera.AddTranslateOp().Set(Gf.Vec3d(0, 100, 500))
    camera.CreateFocalLengthAttr(50)
    camera.CreateHorizontalApertureAttr(36)
    camera.CreateVerticalApertureAttr(24)
    camera.CreateClippingRangeAttr(Gf.Vec2f(1, 1000))
    ortho = UsdGeom.Camera.Define(stage, "/World/shot/top")
    ortho.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    ortho.CreateHorizontalApertureAttr(200)
    ortho.CreateVerticalApertureAttr(100)
    UsdLux.DistantLight.Define(stage, "/World/lights/sun").CreateIntensityAttr(3)
    spot = UsdLux.SphereLight.Define(stage, "/World/lights/spot")
    spot.CreateColorAttr(Gf.Vec3f(1, 0.5, 0.25))
    spot.CreateIntensityAttr(2)
    spot.CreateExposureAttr(1)
    shaping = UsdLux.ShapingAPI.Apply(spot.GetPrim())
    shaping.CreateShapingConeAngleAttr(30)
    shaping.CreateShapingConeSoftnessAttr(0.5)
    UsdLux.RectLight.Define(stage, "/World/lights/panel")


def test_cameras_and_lights_cross_where_gltf_has_them(tmp_path):
    """USD cameras become glTF cameras (yfov = 2·atan(vertical aperture / 2·focal length),
    clipping in metres, orthographic magnifications = half the apertures) on nodes placed like
    the prims; distant and sphere lights (shaped: spot) become KHR_lights_punctual lights;
    a rect light is named in one warning."""
    import math

    stage = _arm_stage(tmp_path / "shot.usda", _cameras_and_lights)
    result = run_cli("bake", tmp_path / "shot.usda", tmp_path / "out.glb", "--method", "none",
                     "--progress", "none", check=True)
    assert [line for line in result.stderr.splitlines() if "warning" in line] == [
        "volskin: warning: 1 light(s) of a kind KHR_lights_punctual lacks (it has directional, "
        "point and spot) are not written: RectLight"]
    assert validator_errors(tmp_path / "out.glb") == []
    out = Reference(tmp_path / "out.glb")
    metres = UsdGeom.GetStageMetersPerUnit(stage)
    nodes = {node.name: node for node in out.gltf.nodes}
    assert "panel" not in nodes
    perspective = out.gltf.cameras[nodes["cam"].camera]
    assert perspective.type == "perspective"
    assert perspective.perspective.yfov == pytest.approx(2 * math.atan(24 / 100))
    assert perspective.perspective.aspectRatio == pytest.approx(1.5)
    assert (perspective.perspective.znear, perspective.perspective.zfar) == \
        pytest.approx((1 * metres, 1000 * metres))
    top = out.gltf.cameras[nodes["top"].camera]
    assert (top.orthographic.xmag, top.orthographic.ymag) == pytest.approx((10 * metres,
                                                                            5 * metres))
    index = {node.name: i for i, node in enumerate(out.gltf.nodes)}
    world = out.global_(index["cam"], 0, 0.0)
    assert world[:3, 3] == pytest.approx(np.array([0, 100, 500]) * metres)
    lights = out.gltf.extensions["KHR_lights_punctual"]["lights"]
    sun = lights[nodes["sun"].extensions["KHR_lights_punctual"]["light"]]
    assert (sun["type"], sun["intensity"]) == ("directional", 3)
    spot = lights[nodes["spot"].extensions["KHR_lights_punctual"]["light"]]
    assert (spot["type"], spot["intensity"], spot["color"]) == ("spot", 4, [1, 0.5, 0.25])
    assert spot["spot"]["outerConeAngle"] == pytest.approx(math.radians(30))
    assert spot["spot"]["innerConeAngle"] == pytest.approx(math.radians(15))

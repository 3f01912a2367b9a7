"""USD answers (USDZ and usda) of /v1/noise/mesh and /v1/bake, read back with usd-core.

Every answer passes usd-core's own validators (the whole UsdValidation registry: stage
metadata, composition, UsdGeom and UsdShade rules, and for USDZ the package rules), and
USDZ answers the ARKit profile's rules as well: a binary root layer first in the package,
only usd and png files, ARKit's prim types and UsdPreviewSurface shaders, bound materials.
Expectations come from the uploaded files and the service's own values/PNG answers.
"""

from __future__ import annotations

import io
import json
import os
import zipfile

import numpy as np
import pytest
from svc_helpers import assert_problem, decode_image, from_npy

pxr = pytest.importorskip("pxr", reason="usd-core is not installed")
from pxr import Gf, Usd, UsdGeom, UsdShade, UsdValidation  # noqa: E402

HERE = os.path.join(os.path.dirname(__file__), "..", "fixtures", "blender")
NOISE = {"frequency": 2.0, "impulses": 8.0, "seed": 3}
NPY = "application/x-npy"
USDZ = "model/vnd.usdz+zip"
USDA = "model/vnd.usda"
# the ARKit profile's prim types and shaders (usdchecker --arkit's lists)
ARKIT_PRIM_TYPES = {"", "Scope", "Xform", "Camera", "Shader", "Material", "Mesh", "Sphere",
                    "Cube", "Cylinder", "Cone", "Capsule", "GeomSubset", "Points", "SkelRoot",
                    "Skeleton", "SkelAnimation", "BlendShape", "SpatialAudio"}  # fmt: skip
READER_TYPES = ("float", "float2", "float3", "float4", "int", "string", "normal", "point",
                "vector", "matrix")  # fmt: skip
ARKIT_SHADERS = {"UsdPreviewSurface", "UsdUVTexture", "UsdTransform2d"} | {
    f"UsdPrimvarReader_{t}" for t in READER_TYPES
}


def data(name: str) -> bytes:
    with open(os.path.join(HERE, name), "rb") as f:
        return f.read()


def post(client, route, name, params=None, accept=None, body=None):
    form = {"params": json.dumps(params)} if params is not None else {}
    headers = {"accept": accept} if accept else {}
    files = {"mesh": (name, data(name) if body is None else body)}
    return client.post(route, files=files, data=form, headers=headers)


def validation_errors(stage) -> list[str]:
    """Every error (not warning) of every validator usd-core registers, on the stage."""
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert len(validators) > 20  # the registry's plugins loaded
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return [
        f"{e.GetName()}: {e.GetMessage()}"
        for e in errors
        if e.GetType() == UsdValidation.ValidationErrorType.Error
    ]


def arkit_errors(content: bytes, stage) -> list[str]:
    """The ARKit profile's rules on a USDZ package and its stage."""
    out = []
    infos = zipfile.ZipFile(io.BytesIO(content)).infolist()
    if not infos[0].filename.endswith(".usdc"):
        out.append(f"root layer {infos[0].filename} is not usdc")
    for info in infos:
        if os.path.splitext(info.filename)[1] not in (".usdc", ".usda", ".usd", ".png", ".jpg"):
            out.append(f"{info.filename}: not a file type ARKit reads")
        if info.compress_type != zipfile.ZIP_STORED:
            out.append(f"{info.filename}: compressed")
        data_start = info.header_offset + 30 + len(info.filename) + len(info.extra)
        if data_start % 64:
            out.append(f"{info.filename}: data not 64-byte aligned")
    has_materials = any(p.IsA(UsdShade.Material) for p in stage.Traverse())
    for prim in stage.Traverse():
        if prim.GetTypeName() not in ARKIT_PRIM_TYPES:
            out.append(f"{prim.GetPath()}: prim type {prim.GetTypeName()}")
        if prim.IsA(UsdShade.Shader):
            shader_id = UsdShade.Shader(prim).GetIdAttr().Get()
            if shader_id not in ARKIT_SHADERS:
                out.append(f"{prim.GetPath()}: shader {shader_id}")
        if prim.IsA(UsdGeom.Gprim) and has_materials:
            if not prim.HasAPI(UsdShade.MaterialBindingAPI):
                out.append(f"{prim.GetPath()}: no material binding")
    return out


def open_answer(content: bytes, ext: str, tmp_path):
    """The answer's stage (opened from a file of its own, as a user's tools would)."""
    path = tmp_path / f"answer{len(list(tmp_path.iterdir()))}.{ext}"
    path.write_bytes(content)
    stage = Usd.Stage.Open(str(path))
    assert stage is not None
    return stage


def checked(r, ext: str, tmp_path):
    """The answer's stage once every validator (and for USDZ the ARKit rules) passed."""
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == {"usdz": USDZ, "usda": USDA}[ext]
    stage = open_answer(r.content, ext, tmp_path)
    assert validation_errors(stage) == []
    if ext == "usdz":
        assert arkit_errors(r.content, stage) == []
    else:
        assert r.content.startswith(b"#usda 1.0")
    return stage


def meshes_of(stage) -> list:
    return [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]


def obj_corner_uvs(name: str) -> np.ndarray:
    """(corners, 2) the `vt` of each face corner of an OBJ, in the file's order."""
    lines = data(name).decode().splitlines()
    vt = np.array([[float(x) for x in ln.split()[1:3]] for ln in lines if ln.startswith("vt ")])
    corners = [
        int(c.split("/")[1]) - 1 for ln in lines if ln.startswith("f ") for c in ln.split()[1:]
    ]
    return vt[corners]


def obj_file_vertices(name: str) -> int:
    return sum(1 for line in data(name).decode().splitlines() if line.startswith("v "))


@pytest.mark.parametrize("ext", ["usda", "usdz"])
def test_mesh_answer_is_valid_usd_with_the_values_at_file_vertices(client, ext, tmp_path):
    """Suzanne's OBJ: one mesh over the file's vertices (UV seams face-varying, not split),
    its polygons as the file has them, `primvars:noise` the .npy answer's values."""
    name = "suzanne.obj"
    values = from_npy(post(client, "/v1/noise/mesh", name, {"noise": NOISE}, NPY).content)
    r = post(client, "/v1/noise/mesh", name, {"noise": NOISE}, USDZ if ext == "usdz" else USDA)
    stage = checked(r, ext, tmp_path)
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/Root"
    (mesh,) = meshes_of(stage)
    points = np.asarray(mesh.GetPointsAttr().Get())
    assert len(points) == obj_file_vertices(name) == len(values)
    faces = [line for line in data(name).decode().splitlines() if line.startswith("f ")]
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    np.testing.assert_array_equal(counts, [len(f.split()) - 1 for f in faces])
    pv = UsdGeom.PrimvarsAPI(mesh)
    noise = pv.GetPrimvar("noise")
    assert noise.GetInterpolation() == "vertex"
    np.testing.assert_array_equal(np.asarray(noise.Get()), values)
    st = pv.GetPrimvar("st")
    assert st.GetInterpolation() == "faceVarying" and st.IsIndexed()
    np.testing.assert_allclose(np.asarray(st.ComputeFlattened()), obj_corner_uvs(name), atol=1e-6)
    assert mesh.GetNormalsInterpolation() == "faceVarying"
    normals = np.asarray(mesh.GetNormalsAttr().Get())
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    assert pv.GetPrimvar("displayColor").GetInterpolation() == "vertex"
    assert mesh.GetSubdivisionSchemeAttr().Get() == "none"


def test_mesh_answer_keeps_names_and_transforms(client, tmp_path):
    """A glTF's nodes come as Xforms with their names; each object's points, through its
    prims' transforms, land where the file's world vertices are (the .npy's order)."""
    import trimesh

    name = "two_objects_shared.glb"
    r = post(client, "/v1/noise/mesh", name, {"noise": NOISE, "mode": "solid"}, USDZ)
    stage = checked(r, "usdz", tmp_path)
    scene = trimesh.load(io.BytesIO(data(name)), file_type="glb")
    node_names = {n for n in scene.graph.nodes_geometry}
    meshes = meshes_of(stage)
    assert {m.GetPrim().GetParent().GetName() for m in meshes} == node_names
    world = scene.to_geometry().vertices  # trimesh's world vertices, all objects
    got = []
    for m in meshes:
        to_world = np.asarray(m.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
        p = np.asarray(m.GetPointsAttr().Get(), dtype=np.float64)
        got.append(p @ to_world[:3, :3] + to_world[3, :3])  # USD's row vectors
    got = np.concatenate(got)
    assert len(got) == len(from_npy(post(client, "/v1/noise/mesh", name, {}, NPY).content))
    np.testing.assert_allclose(
        np.unique(np.round(got, 4), axis=0), np.unique(np.round(world, 4), axis=0), atol=1e-4
    )


def test_z_up_ply_keeps_z_and_other_ups_turn_to_y(client, tmp_path):
    """A PLY is +z up: upAxis Z, no root transform. up +x has no USD axis: upAxis Y and the
    root turns +x to +y (reported); the gradient primvar turns with it."""
    r = post(client, "/v1/noise/mesh", "cylinder.ply", {"noise": NOISE}, USDA)
    stage = checked(r, "usda", tmp_path)
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    assert not UsdGeom.Xformable(stage.GetPrimAtPath("/Root")).GetOrderedXformOps()
    params = {"noise": NOISE, "mode": "solid", "output": "gradient", "up": "+x"}
    r = post(client, "/v1/noise/mesh", "cylinder.ply", params, USDZ)
    stage = checked(r, "usdz", tmp_path)
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    assert "up +x written as +y" in r.headers["x-gabortex-mesh-changes"]
    root = UsdGeom.Xformable(stage.GetPrimAtPath("/Root"))
    m = np.asarray(root.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    np.testing.assert_allclose(np.array([1.0, 0, 0, 0]) @ m, [0, 1, 0, 0], atol=1e-12)
    grad = from_npy(post(client, "/v1/noise/mesh", "cylinder.ply", params, NPY).content)
    (mesh,) = meshes_of(stage)
    got = np.asarray(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("gradient").Get())
    np.testing.assert_allclose(got, grad @ m[:3, :3], atol=1e-5)


def test_point_cloud_is_usdgeom_points(client, tmp_path):
    r = post(client, "/v1/noise/mesh", "cloud.ply", {"noise": NOISE, "mode": "solid"}, USDZ)
    stage = checked(r, "usdz", tmp_path)
    values = from_npy(
        post(client, "/v1/noise/mesh", "cloud.ply", {"noise": NOISE, "mode": "solid"}, NPY).content
    )
    (points,) = [UsdGeom.Points(p) for p in stage.Traverse() if p.IsA(UsdGeom.Points)]
    assert len(points.GetPointsAttr().Get()) == len(values)
    noise = UsdGeom.PrimvarsAPI(points).GetPrimvar("noise").Get()
    np.testing.assert_array_equal(np.asarray(noise), values)
    assert not meshes_of(stage)


def package_file(content: bytes, stage, shader) -> bytes:
    """The bytes of the package file a UsdUVTexture's `file` names."""
    asset = UsdShade.Shader(shader).GetInput("file").Get().path
    return zipfile.ZipFile(io.BytesIO(content)).read(asset)


@pytest.mark.parametrize("normal", [False, True])
def test_bake_usdz_has_the_glb_textures_in_a_preview_surface(client, normal, tmp_path):
    """A bake as USDZ: the mesh over its file vertices with the atlas UVs, bound to a
    UsdPreviewSurface whose diffuseColor texture is the 8-bit grey bake (the PNG answer's
    pixels) and, with normal_map, whose normal is the normal map (raw, scale 2, bias -1)."""
    name = "cylinder.obj"
    params = {"noise": NOISE, "resolution": 32}
    if normal:
        params["normal_map"] = {"strength": 0.05}
    r = post(client, "/v1/bake", name, params, USDZ)
    stage = checked(r, "usdz", tmp_path)
    (mesh,) = meshes_of(stage)
    assert len(mesh.GetPointsAttr().Get()) == obj_file_vertices(name)
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st").ComputeFlattened()
    assert np.asarray(st).min() >= 0.0 and np.asarray(st).max() <= 1.0
    material, _ = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()
    assert material.GetPath() == "/Root/Looks/noise"
    surface = material.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    diffuse = surface.GetInput("diffuseColor").GetConnectedSources()[0][0].source.GetPrim()
    grey, _ = decode_image(post(client, "/v1/bake", name, params).content, "png")
    texture, _ = decode_image(package_file(r.content, stage, diffuse), "png")
    np.testing.assert_array_equal(texture, np.repeat(grey, 3, axis=2))
    assert bool(surface.GetInput("normal")) == normal
    if normal:
        sources = surface.GetInput("normal").GetConnectedSources()[0]
        nmap = UsdShade.Shader(sources[0].source.GetPrim())
        assert nmap.GetInput("sourceColorSpace").Get() == "raw"
        assert tuple(nmap.GetInput("scale").Get()) == (2, 2, 2, 1)
        assert tuple(nmap.GetInput("bias").Get()) == (-1, -1, -1, 0)
        want, _ = decode_image(
            post(client, "/v1/bake", name, {**params, "map": "normal"}).content, "png"
        )
        got, _ = decode_image(package_file(r.content, stage, nmap.GetPrim()), "png")
        np.testing.assert_array_equal(got, want)


def test_bake_usdz_of_several_objects_keeps_their_transforms(client, tmp_path):
    name = "two_objects_shared.glb"
    r = post(client, "/v1/bake", name, {"noise": NOISE, "resolution": 32}, USDZ)
    stage = checked(r, "usdz", tmp_path)
    meshes = meshes_of(stage)
    assert len(meshes) == 2
    glb = post(client, "/v1/noise/mesh", name, {"noise": NOISE}, USDZ)
    plain_stage = open_answer(glb.content, "usdz", tmp_path)
    plain = {m.GetPath(): m for m in meshes_of(plain_stage)}
    assert set(plain) == {m.GetPath() for m in meshes}
    moved = 0
    for m in meshes:
        t = m.ComputeLocalToWorldTransform(Usd.TimeCode.Default())
        assert Gf.IsClose(t, plain[m.GetPath()].ComputeLocalToWorldTransform(0), 1e-9)
        moved += not Gf.IsClose(t, Gf.Matrix4d(1.0), 1e-9)
    assert moved  # the file's transforms are there, not identities


@pytest.mark.parametrize(
    "params,accept,status,field",
    [
        ({}, USDA, 406, "accept"),
        ({"mipmaps": True}, USDZ, 422, "mipmaps"),
        ({"udim": True}, USDZ, 422, "udim"),
    ],
)
def test_bake_usd_it_cannot_hold_is_a_problem(client, params, accept, status, field):
    r = post(client, "/v1/bake", "cylinder.obj", {"noise": NOISE, "resolution": 8, **params},
             accept)  # fmt: skip
    assert_problem(r, status, field)


def test_an_accept_naming_glb_and_usda_gets_the_glb_bake(client):
    r = post(client, "/v1/bake", "cylinder.obj", {"noise": NOISE, "resolution": 8},
             f"model/gltf-binary, {USDA}")  # fmt: skip
    assert r.status_code == 200 and r.headers["content-type"] == "model/gltf-binary"


def test_usd_answers_are_the_same_bytes_each_time(client):
    """Byte for byte, also across one of the zip's 2-second time steps (each file of a
    package is stamped with one fixed time, not the time it was written)."""
    import time

    a = post(client, "/v1/bake", "cylinder.obj", {"noise": NOISE, "resolution": 8}, USDZ)
    time.sleep(2.1)
    b = post(client, "/v1/bake", "cylinder.obj", {"noise": NOISE, "resolution": 8}, USDZ)
    assert a.status_code == 200 and a.content == b.content
    c = post(client, "/v1/noise/mesh", "suzanne.obj", {"noise": NOISE}, USDZ)
    assert c.content == post(client, "/v1/noise/mesh", "suzanne.obj", {"noise": NOISE},
                             USDZ).content  # fmt: skip


def test_usda_of_a_mesh_too_large_for_text_is_a_406(client, monkeypatch):
    """Past USDA_MAX_CORNERS face corners a text answer is refused (naming Accept) for
    USDZ, which answers the same mesh."""
    from service.answers import encoding

    faces = [ln for ln in data("suzanne.obj").decode().splitlines() if ln.startswith("f ")]
    corners = sum(len(f.split()) - 1 for f in faces)
    monkeypatch.setattr(encoding, "USDA_MAX_CORNERS", corners - 1)
    body = assert_problem(post(client, "/v1/noise/mesh", "suzanne.obj", {}, USDA), 406, "accept")
    assert str(corners) in body["detail"] and USDZ in body["detail"]
    assert post(client, "/v1/noise/mesh", "suzanne.obj", {}, USDZ).status_code == 200
    both = f"{encoding.PLY}, {USDA}"  # PLY is answered first: no text to refuse
    r = post(client, "/v1/noise/mesh", "suzanne.obj", {}, both)
    assert r.status_code == 200 and r.headers["content-type"] == encoding.PLY
    monkeypatch.setattr(encoding, "USDA_MAX_CORNERS", corners)
    assert post(client, "/v1/noise/mesh", "suzanne.obj", {}, USDA).status_code == 200


def test_bake_usdz_as_a_job_is_the_same_package(client):
    """A bake job's result is the USDZ the synchronous answer gives, with its media type."""
    params = {"noise": NOISE, "resolution": 8}
    now = post(client, "/v1/bake", "cylinder.obj", params, USDZ)
    r = post(client, "/v1/bake", "cylinder.obj", {**params, "async": True}, USDZ)
    assert r.status_code == 202, r.text
    job = r.json()
    with client.stream("GET", f"/v1/jobs/{job['id']}/events") as stream:
        lines = list(stream.iter_lines())
    assert "event: done" in lines
    result = client.get(f"/v1/jobs/{job['id']}/result")
    assert result.status_code == 200 and result.headers["content-type"] == USDZ
    assert result.content == now.content


def test_any_node_names_make_valid_prims_with_the_names_as_display_names(client, tmp_path):
    """Names USD cannot take as identifiers (empty, slashes, non-ASCII, a leading digit,
    the root's own, a newline) become valid unique prim names; the file's names stay as
    displayName, and every validator still passes."""
    import pygltflib
    import trimesh

    names = ["", "a/b", "ü名前", "1st", "..", "Root", "Looks", "two\nlines", "x" * 300]
    scene = trimesh.Scene()
    for i, _ in enumerate(names):
        move = trimesh.transformations.translation_matrix([2.0 * i, 0.0, 0.0])
        scene.add_geometry(trimesh.creation.box(), geom_name=f"g{i}", node_name=f"n{i}",
                           transform=move)  # fmt: skip
    doc = pygltflib.GLTF2.load_from_bytes(scene.export(file_type="glb"))
    for node in doc.nodes:
        if node.name and node.name.startswith("n") and node.name[1:].isdigit():
            node.name = names[int(node.name[1:])]
    body = b"".join(doc.save_to_bytes())
    r = post(client, "/v1/noise/mesh", "names.glb", {"mode": "solid"}, USDZ, body)
    stage = checked(r, "usdz", tmp_path)
    xforms = [m.GetPrim().GetParent() for m in meshes_of(stage)]
    assert len({x.GetPath() for x in xforms}) == len(names)
    shown = {x.GetDisplayName() or x.GetName() for x in xforms}
    assert {n for n in names if n} <= shown


def test_ply_normals_and_uvs_are_per_point_as_the_file_has_them(client, tmp_path):
    """A PLY has one normal and UV a vertex: the mesh's normals and st are per point
    (vertex interpolation, no index array), the file's own values in its order."""
    import plyfile

    ply = plyfile.PlyData.read(io.BytesIO(data("cylinder.ply")))["vertex"]
    r = post(client, "/v1/noise/mesh", "cylinder.ply", {"noise": NOISE}, USDZ)
    stage = checked(r, "usdz", tmp_path)
    (mesh,) = meshes_of(stage)
    assert mesh.GetNormalsInterpolation() == "vertex"
    want = np.column_stack([ply["nx"], ply["ny"], ply["nz"]])
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    np.testing.assert_allclose(np.asarray(mesh.GetNormalsAttr().Get()), want, atol=1e-6)
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == "vertex" and not st.IsIndexed()
    np.testing.assert_allclose(np.asarray(st.Get()), np.column_stack([ply["s"], ply["t"]]))

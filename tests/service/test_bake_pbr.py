"""POST /v1/bake's GLB material: each glTF channel a ramp of the noise, KHR_texture_transform
and Draco compression, checked against the plain (EXR) bakes of the same noises and the
glTF conventions written out here (sRGB base colour texture, linear factors, roughness in
G and metallic in B, occlusion in R)."""

from __future__ import annotations

import json

import numpy as np
import pygltflib
import pytest
import trimesh
from gltf_rules import problems
from svc_helpers import assert_problem, decode_image
from test_render_bake import NOISE, post, quad_obj

from warp_kernels import GaborNoise

RES = 32
BLUE_GOLD = {"stops": [{"x": 0.3, "color": [0.1, 0.2, 0.6]}, {"x": 0.7, "color": [0.9, 0.8, 0.1]}]}
ROUGH = {"stops": [{"x": 0.0, "value": 0.2}, {"x": 1.0, "value": 0.9}]}
# the second noise point-sampled (filter false) under a filtered bake: its own settings hold
SECOND = {"frequency": 5.0, "impulses": 8.0, "seed": 3, "filter": False}
METAL = {"stops": [{"x": 0.4, "value": 0.0}, {"x": 0.6, "value": 1.0}], "noise": SECOND}
OCCLUSION = {"stops": [{"x": 0.0, "value": 0.5}, {"x": 1.0, "value": 1.0}]}


def srgb_decode(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def srgb_encode(c):
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def bake(client, params, data=None, name="quad.obj", accept=None):
    r = post(client, "/v1/bake", data or quad_obj(0.1, 0.9), name, params, accept=accept)
    assert r.status_code == 200, r.text
    return r.content


def grey_of(client, noise) -> np.ndarray:
    """The grey value g = clamp(1/2 + v / (6 sigma), 0, 1) of the raw EXR bake of a noise."""
    raw, _ = decode_image(bake(client, {"noise": noise, "resolution": RES, "format": "exr"}), "exr")
    core = {k: v for k, v in noise.items() if k != "filter"}
    sigma = np.sqrt(GaborNoise(**core).variance("solid"))
    return np.clip(0.5 + raw[:, :, 0].astype(np.float64) / (6 * sigma), 0.0, 1.0)


class Glb:
    """A GLB answer's document and its images by name, decoded."""

    def __init__(self, data: bytes):
        self.data = data
        self.gltf = pygltflib.GLTF2.load_from_bytes(data)
        blob = self.gltf.binary_blob()
        self.images = {}
        for image in self.gltf.images:
            view = self.gltf.bufferViews[image.bufferView]
            png = blob[view.byteOffset : view.byteOffset + view.byteLength]
            self.images[image.name] = decode_image(png, "png")[0].astype(np.float64) / 255

    @property
    def material(self):
        (m,) = self.gltf.materials
        return m

    def image_of(self, info) -> np.ndarray:
        name = self.gltf.images[self.gltf.textures[info.index].source].name
        return self.images[name]


def pbr(client, material, **extra) -> Glb:
    return Glb(
        bake(
            client,
            {"noise": NOISE, "resolution": RES, "format": "glb", "material": material, **extra},
        )
    )


def ramp(g, stops, key):
    return np.interp(g, [s["x"] for s in stops], [s[key] for s in stops])


def test_base_color_is_the_colour_ramp_of_the_noise_in_srgb(client):
    glb = pbr(client, {"base_color": BLUE_GOLD})
    g = grey_of(client, NOISE)
    linear = srgb_decode([s["color"] for s in BLUE_GOLD["stops"]])
    mixed = np.stack(
        [
            ramp(
                g,
                [
                    {"x": s["x"], "c": c}
                    for s, c in zip(BLUE_GOLD["stops"], linear[:, k], strict=True)
                ],
                "c",
            )
            for k in range(3)
        ],
        axis=-1,
    )
    want = srgb_encode(mixed)
    texture = glb.image_of(glb.material.pbrMetallicRoughness.baseColorTexture)
    assert np.abs(texture - want).max() <= 0.5 / 255 + 1e-9
    assert glb.material.pbrMetallicRoughness.baseColorFactor == [1.0, 1.0, 1.0, 1.0]
    # both ends reached: the ramp clamps at its first and last stops' colours
    assert (g < 0.3).any() and (g > 0.7).any()
    np.testing.assert_allclose(
        texture[g < 0.3], np.broadcast_to([0.1, 0.2, 0.6], texture[g < 0.3].shape), atol=0.5 / 255
    )
    # linear mixing: halfway between the stops is not the sRGB midpoint
    assert not np.allclose(want, 0.5 * (srgb_encode(linear[0]) + srgb_encode(linear[1])))
    assert glb.material.pbrMetallicRoughness.metallicRoughnessTexture is None
    assert (
        glb.material.pbrMetallicRoughness.roughnessFactor,
        glb.material.pbrMetallicRoughness.metallicFactor,
    ) == (0.8, 0.0)


def test_roughness_metallic_occlusion_share_one_linear_texture(client):
    glb = pbr(client, {"roughness": ROUGH, "metallic": METAL, "occlusion": OCCLUSION})
    m = glb.material
    p = m.pbrMetallicRoughness
    assert p.metallicRoughnessTexture.index == m.occlusionTexture.index
    assert (p.roughnessFactor, p.metallicFactor, m.occlusionTexture.strength) == (1.0, 1.0, 1.0)
    orm = glb.image_of(p.metallicRoughnessTexture)
    g, g2 = grey_of(client, NOISE), grey_of(client, SECOND)
    tol = 0.5 / 255 + 1e-9
    assert np.abs(orm[..., 0] - ramp(g, OCCLUSION["stops"], "value")).max() <= tol
    assert np.abs(orm[..., 1] - ramp(g, ROUGH["stops"], "value")).max() <= tol
    # metallic follows its own noise, baked over the same UVs
    assert np.abs(orm[..., 2] - ramp(g2, METAL["stops"], "value")).max() <= tol
    assert np.abs(orm[..., 2] - ramp(g, METAL["stops"], "value")).max() > 0.2
    # the base colour stays the plain bake's grey noise
    grey = glb.image_of(p.baseColorTexture)
    # under the name the Blender extension reads a bake's noise by
    assert glb.gltf.images[glb.gltf.textures[p.baseColorTexture.index].source].name == "noise"
    assert np.abs(grey[..., 0] - g).max() <= tol


def test_constant_channels_are_linear_factors(client):
    glb = pbr(
        client,
        {
            "base_color": {"stops": [{"x": 0.5, "color": [0.5, 0.25, 1.0]}]},
            "roughness": {"stops": [{"x": 0.0, "value": 0.35}]},
        },
    )
    p = glb.material.pbrMetallicRoughness
    assert p.baseColorTexture is None and p.metallicRoughnessTexture is None
    np.testing.assert_allclose(p.baseColorFactor, [*srgb_decode([0.5, 0.25, 1.0]), 1.0])
    assert (p.roughnessFactor, p.metallicFactor) == (0.35, 0.0)
    assert glb.gltf.images == [] and glb.gltf.textures == [] and problems(glb.data) == []
    # a constant roughness beside a varying metallic: its factor, the texture's G at 1
    glb = pbr(client, {"roughness": {"stops": [{"x": 0.0, "value": 0.35}]}, "metallic": METAL})
    p = glb.material.pbrMetallicRoughness
    assert (p.roughnessFactor, p.metallicFactor) == (0.35, 1.0)
    assert np.all(glb.image_of(p.metallicRoughnessTexture)[..., 1] == 1.0)


def test_texture_transform_on_every_texture(client):
    transform = {"offset": [0.25, 0.5], "rotation": 0.5, "scale": [20.0, 10.0]}
    glb = pbr(
        client,
        {"roughness": ROUGH, "occlusion": OCCLUSION},
        texture_transform=transform,
        normal_map={"strength": 0.05},
    )
    m = glb.material
    infos = [
        m.pbrMetallicRoughness.baseColorTexture,
        m.pbrMetallicRoughness.metallicRoughnessTexture,
        m.normalTexture,
        m.occlusionTexture,
    ]
    for info in infos:
        assert info.extensions == {"KHR_texture_transform": transform}
        assert info.texCoord == 0
    assert glb.gltf.extensionsUsed == ["KHR_texture_transform"]
    assert not glb.gltf.extensionsRequired  # a viewer without it still shows the material
    assert problems(glb.data) == []


def draco_positions(glb: Glb) -> np.ndarray:
    import DracoPy

    (mesh,) = glb.gltf.meshes
    ext = mesh.primitives[0].extensions["KHR_draco_mesh_compression"]
    view = glb.gltf.bufferViews[ext["bufferView"]]
    blob = glb.gltf.binary_blob()
    decoded = DracoPy.decode(blob[view.byteOffset : view.byteOffset + view.byteLength])
    return np.asarray(decoded.points), np.asarray(decoded.faces)


def test_draco_compressed_answer(client):
    data = trimesh.creation.icosphere(3).export(file_type="stl")  # xatlas UVs
    params = {"noise": NOISE, "resolution": 64, "format": "glb", "normal_map": {"strength": 0.1}}
    plain = Glb(bake(client, params, data, "ball.stl"))
    small = Glb(bake(client, {**params, "compress": "draco"}, data, "ball.stl"))
    assert small.gltf.extensionsRequired == ["KHR_draco_mesh_compression"]
    assert "KHR_draco_mesh_compression" in small.gltf.extensionsUsed
    prim = small.gltf.meshes[0].primitives[0]
    assert all(
        small.gltf.accessors[i].bufferView is None
        for i in (prim.attributes.POSITION, prim.attributes.NORMAL, prim.indices)
    )
    points, faces = draco_positions(small)
    a = plain.gltf.accessors[plain.gltf.meshes[0].primitives[0].attributes.POSITION]
    positions = np.frombuffer(
        plain.gltf.binary_blob(),
        "<f4",
        a.count * 3,
        plain.gltf.bufferViews[a.bufferView].byteOffset,
    ).reshape(-1, 3)
    # the same surface within Draco's 14-bit quantization of the extent (2)
    step = 2.0 / 2**14
    d = np.linalg.norm(points[:, None, :] - positions[None, :, :], axis=2).min(axis=1)
    assert d.max() <= step
    assert 3 * len(faces) == plain.gltf.accessors[plain.gltf.meshes[0].primitives[0].indices].count
    # the geometry's bytes shrink (the images are the same PNGs)
    geometry = sum(v.byteLength for v in plain.gltf.bufferViews if v.target is not None)
    compressed = small.gltf.bufferViews[prim.extensions["KHR_draco_mesh_compression"]["bufferView"]]
    print(
        f"geometry {geometry} B plain, {compressed.byteLength} B Draco; "
        f"GLB {len(plain.data)} -> {len(small.data)} B"
    )
    assert compressed.byteLength < geometry / 2  # tangents stay float32: w exactly +-1
    assert plain.images.keys() == small.images.keys()
    assert all(np.array_equal(plain.images[k], small.images[k]) for k in plain.images)
    assert problems(small.data) == [] and problems(plain.data) == []


def test_sixteen_bit_indices_below_65536_vertices(client):
    glb = Glb(bake(client, {"noise": NOISE, "resolution": 8, "format": "glb"}))
    prim = glb.gltf.meshes[0].primitives[0]
    assert glb.gltf.accessors[prim.indices].componentType == pygltflib.UNSIGNED_SHORT


@pytest.mark.parametrize(
    ("material", "extra", "field"),
    [
        (
            {
                "base_color": {
                    "stops": [{"x": 0.5, "color": [0, 0, 0]}, {"x": 0.2, "color": [1, 1, 1]}]
                }
            },
            {},
            "material.base_color.stops[1].x",
        ),
        (
            {"base_color": {"stops": [{"x": 0.5, "color": [0, 1.5, 0]}]}},
            {},
            "material.base_color.stops[0].color",
        ),
        (
            {"base_color": {"stops": [{"x": 1.5, "color": [0, 0, 0]}]}},
            {},
            "material.base_color.stops[0].x",
        ),
        (
            {"base_color": {"stops": [{"x": 0.5, "color": [0, 0]}]}},
            {},
            "material.base_color.stops[0].color",
        ),
        (
            {"roughness": {"stops": [{"x": 0, "value": 0.2}, {"x": 1, "value": -1}]}},
            {},
            "material.roughness.stops[1].value",
        ),
        ({"metallic": {"noise": SECOND}}, {}, "material.metallic.stops"),
        (
            {"metallic": {**METAL, "noise": {**SECOND, "octaves": 99}}},
            {},
            "material.metallic.noise.octaves",
        ),
        (
            {"metallic": {**METAL, "noise": {**SECOND, "colour": 1}}},
            {},
            "material.metallic.noise.colour",
        ),
        ({}, {}, "material.base_color"),
        ({"shininess": ROUGH}, {}, "material.shininess"),
        (
            {"roughness": ROUGH},
            {"texture_transform": {"scale": [0, 1]}},
            "texture_transform.scale[0]",
        ),
        ({"roughness": ROUGH}, {"compress": "zip"}, "compress"),
        ({"roughness": ROUGH}, {"format": "png"}, "material"),
        (None, {"format": "exr", "compress": "draco"}, "compress"),
        (None, {"format": "png", "texture_transform": {"scale": [2, 2]}}, "texture_transform"),
    ],
)
def test_bad_material_options_are_422_naming_the_field(client, material, extra, field):
    params = {"noise": NOISE, "resolution": 8, "format": "glb", **extra}
    if material is not None:
        params["material"] = material
    r = post(client, "/v1/bake", quad_obj(), "quad.obj", params)
    assert_problem(r, 422, field)


def test_accept_glb_takes_the_material_of_a_png_request(client):
    params = {"noise": NOISE, "resolution": 8, "material": {"roughness": ROUGH}}
    glb = Glb(bake(client, params, accept="model/gltf-binary"))
    assert glb.material.pbrMetallicRoughness.metallicRoughnessTexture is not None


def test_every_glb_the_service_writes_is_valid(client):
    """Bakes (plain, normal map, material, Draco, transform, several objects, xatlas UVs)
    and mesh answers (triangles with a degenerate face, a point cloud, a vector output)."""
    quad = quad_obj(0.1, 0.9)
    ball = trimesh.creation.icosphere(2).export(file_type="stl")
    box = trimesh.creation.box()
    moved = trimesh.creation.icosphere(1)
    moved.apply_translation([3, 0, 0])
    two = trimesh.Scene({"box": box, "ball": moved}).export(file_type="glb")
    stretched = trimesh.creation.box(extents=[1.0, 0.3, 0.7123]).export(file_type="stl")
    full = {"base_color": BLUE_GOLD, "roughness": ROUGH, "metallic": METAL, "occlusion": OCCLUSION}
    bakes = [
        (quad, "q.obj", {}),
        (quad, "q.obj", {"normal_map": {"strength": 0.1}}),
        (ball, "b.stl", {"material": full, "normal_map": {"strength": 0.1}}),
        (
            ball,
            "b.stl",
            {"material": full, "compress": "draco", "texture_transform": {"scale": [3, 3]}},
        ),
        (two, "two.glb", {"normal_map": {"strength": 0.1}, "compress": "draco"}),
        (two, "two.glb", {"material": {"roughness": ROUGH}}),
        # extents off Draco's quantization grid: the bounds are the decoded mesh's
        (stretched, "s.stl", {"compress": "draco"}),
    ]
    for data, name, extra in bakes:
        glb = bake(client, {"noise": NOISE, "resolution": 16, "format": "glb", **extra}, data, name)
        assert problems(glb) == [], (name, extra)
    degenerate = quad + b"v 2 0 0\nf 2 5 2\n"  # a zero-area face: no normal of its own
    cloud = b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"
    for data, name, params in [
        (degenerate, "d.obj", {"noise": NOISE}),
        (cloud, "c.obj", {"noise": NOISE, "mode": "solid"}),
        (ball, "b.stl", {"noise": NOISE, "output": "gradient", "mode": "solid"}),
        (two, "two.glb", {"noise": NOISE}),
    ]:
        r = client.post(
            "/v1/noise/mesh",
            files={"mesh": (name, data)},
            data={"params": json.dumps(params)},
            headers={"accept": "model/gltf-binary"},
        )
        assert r.status_code == 200, r.text
        assert problems(r.content) == [], name


def test_thirty_two_bit_indices_past_65535_vertices(client):
    """A 257 x 257 grid (66,049 vertices) as a mesh answer: 32-bit indices, valid."""
    n = 257
    u, v = np.meshgrid(np.arange(n), np.arange(n))
    vertices = np.column_stack([u.ravel(), v.ravel(), np.zeros(n * n)]) / n
    k = (v[:-1, :-1] * n + u[:-1, :-1]).ravel()
    faces = np.concatenate(
        [np.column_stack([k, k + 1, k + n + 1]), np.column_stack([k, k + n + 1, k + n])]
    )
    grid = trimesh.Trimesh(vertices, faces, process=False)
    data = grid.export(file_type="ply")
    r = client.post(
        "/v1/noise/mesh",
        files={"mesh": ("g.ply", data)},
        data={"params": json.dumps({"noise": NOISE})},
        headers={"accept": "model/gltf-binary"},
    )
    assert r.status_code == 200, r.text
    g = pygltflib.GLTF2.load_from_bytes(r.content)
    prim = g.meshes[0].primitives[0]
    assert g.accessors[prim.attributes.POSITION].count == n * n
    assert g.accessors[prim.indices].componentType == pygltflib.UNSIGNED_INT
    assert problems(r.content) == []

"""The `output` field over HTTP: points, mesh attributes, textures and normal maps hold
exactly the core's outputs, and outputs a noise lacks are 422s naming `output`."""

from __future__ import annotations

import io
import json

import numpy as np
import pygltflib
import pytest
import trimesh
from svc_helpers import assert_problem, decode_image, from_npy, npy, rng_points
from test_mesh import export
from test_mesh import tilted_plane as mesh_tilted_plane

from service.meshio.scene import rotation_between_up
from service.work import cost, geometry
from warp_kernels import GaborNoise, analytic
from warp_kernels.noise import OUTPUTS, VECTOR_OUTPUTS

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
NPY = "application/x-npy"


def gabor():
    return GaborNoise(**NOISE)


def post_points(client, body, accept=None):
    headers = {"accept": accept} if accept else {}
    return client.post("/v1/noise/points", json=body, headers=headers)


def as_values(r) -> np.ndarray:
    assert r.status_code == 200, r.text
    if r.headers["content-type"].startswith(NPY):
        return from_npy(r.content)
    return np.asarray(r.json()["values"], dtype=np.float32)


# -- points ---------------------------------------------------------------------------


@pytest.mark.parametrize("output", OUTPUTS)
def test_points_answer_each_output_of_the_core(client, device, output):
    """Filtered solid noise: every output over JSON equals the core's evaluate with the
    same output, bit for bit, in the core's shape ((N,), or (N, 3) for the gradient)."""
    p = rng_points(120, seed=1)
    fp = np.tile(0.03 * np.eye(3)[:, :2], (120, 1, 1))
    body = {"noise": NOISE, "points": p.tolist(), "footprint": fp.tolist(), "output": output}
    r = post_points(client, body)
    got = as_values(r)
    want = gabor().evaluate(p, footprint=fp, mode="solid", device=device, output=output)
    assert got.shape == want.shape == ((120, 3) if output in VECTOR_OUTPUTS else (120,))
    np.testing.assert_array_equal(got, want)
    if output in VECTOR_OUTPUTS:  # JSON: one list of three numbers per point
        assert all(len(row) == 3 for row in r.json()["values"])
    assert np.std(got) > 0.05  # not a constant
    default = as_values(post_points(client, {**body, "output": "value"}))
    if output != "value":
        assert got.shape != default.shape or np.abs(got - default).max() > 1e-2


@pytest.mark.parametrize("output", ["gradient", "phase", "intensity"])
def test_points_planar_and_surface_outputs(client, device, output):
    g = gabor()
    p2 = rng_points(80, 2, seed=2)
    j2 = np.tile(np.diag([0.02, 0.04]), (80, 1, 1))
    body = {"noise": NOISE, "mode": "planar", "points": p2.tolist(), "footprint": j2.tolist()}
    got = as_values(post_points(client, {**body, "output": output}))
    want = g.evaluate(p2, footprint=j2, mode="planar", device=device, output=output)
    np.testing.assert_array_equal(got, want)
    p3, n3 = rng_points(80, seed=3), rng_points(80, seed=4)
    body = {
        "noise": NOISE,
        "mode": "surface",
        "points": p3.tolist(),
        "normals": n3.tolist(),
        "output": output,
    }
    got = as_values(post_points(client, body, accept=NPY))
    want = g.evaluate(p3, normals=n3, mode="surface", device=device, output=output)
    assert got.shape == ((80, 2) if output == "gradient" else (80,))
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("output", ["gradient", "phase"])
def test_octave_sums_and_transforms_keep_their_outputs(client, device, output):
    """Octaves are the core's `Fractal`, a transform its `MappedNoise` (the gradient
    taken back to object space): the answer equals those objects' own outputs."""
    from warp_kernels import Fractal, MappedNoise

    p = rng_points(60, seed=9)
    noise = {
        **NOISE,
        "octaves": 3,
        "gain": 0.6,
        "transform": {"scale": [2.0, 0.5, 1.5], "offset": [0.1, 0.2, 0.3]},
    }
    got = as_values(post_points(client, {"noise": noise, "points": p.tolist(), "output": output}))
    core = MappedNoise(
        Fractal(gabor(), octaves=3, gain=0.6), np.diag([2.0, 0.5, 1.5]), np.array([0.1, 0.2, 0.3])
    )
    np.testing.assert_array_equal(got, core.evaluate(p, device=device, output=output))


def test_points_npy_bodies_carry_the_output(client, device):
    """A raw .npy body (`output` in the query's params) and a multipart body with .npy
    parts both answer the (N, k) array as .npy."""
    g = gabor()
    p = rng_points(300, seed=5).astype(np.float32)
    r = client.post(
        "/v1/noise/points",
        content=npy(p),
        params={"params": json.dumps({"noise": NOISE, "output": "gradient"})},
        headers={"content-type": NPY, "accept": NPY},
    )
    got = as_values(r)
    assert got.shape == (300, 3) and got.dtype == np.float32
    np.testing.assert_array_equal(got, g.evaluate(p, device=device, output="gradient"))

    n = rng_points(300, seed=6)
    params = {"noise": NOISE, "mode": "surface", "output": "gradient"}
    r = client.post(
        "/v1/noise/points",
        data={"params": json.dumps(params)},
        files={"points": ("p.npy", npy(p)), "normals": ("n.npy", npy(n))},
        headers={"accept": NPY},
    )
    got = as_values(r)
    want = g.evaluate(p, normals=n, mode="surface", device=device, output="gradient")
    assert got.shape == (300, 2)
    np.testing.assert_array_equal(got, want)

    params = {"noise": NOISE, "output": "sawtooth"}
    r = client.post(
        "/v1/noise/points",
        data={"params": json.dumps(params)},
        files={"points": ("p.npy", npy(p))},
    )
    np.testing.assert_array_equal(as_values(r), g.evaluate(p, device=device, output="sawtooth"))


def test_points_with_no_points_keep_the_outputs_width(client):
    r = post_points(client, {"points": [], "output": "gradient"}, accept=NPY)
    assert as_values(r).shape == (0, 3)


def test_outputs_a_noise_lacks_or_no_noise_has_are_422_naming_output(client):
    p = [[0.1, 0.2, 0.3]]
    for body in (
        {"points": p, "output": "curl"},
        {"points": p, "output": "normal"},  # a texture's output, not a point's
        {"points": p, "output": 3},
        {"points": p, "noise": {"type": "perlin"}, "output": "phase"},
        {"points": p, "noise": {"type": "perlin", "octaves": 3}, "output": "gradient"},
        {"points": p, "noise": {"type": "wavelet"}, "output": "intensity"},
    ):
        body_ = assert_problem(post_points(client, body), 422, "output")
        if "noise" in body and body["output"] != "normal":
            assert body["noise"]["type"] in body_["detail"]
    r = client.post(
        "/v1/noise/points",
        content=npy(np.zeros((2, 3))),
        params={"params": json.dumps({"output": "curl"})},
        headers={"content-type": NPY},
    )
    assert_problem(r, 422, "output")
    r = client.post(
        "/v1/noise/points",
        data={"params": json.dumps({"noise": {"type": "perlin"}, "output": "phase"})},
        files={"points": ("p.npy", npy(np.zeros((2, 3))))},
    )
    assert_problem(r, 422, "output")


# -- mesh -----------------------------------------------------------------------------


def tilted_plane(n: int = 7):
    """test_mesh's tilted square (exact unit normal), a little finer."""
    return mesh_tilted_plane(n)


def file_vertices(data: bytes, fmt: str) -> np.ndarray:
    loaded = trimesh.load(io.BytesIO(data), file_type=fmt, process=False)
    if isinstance(loaded, trimesh.Scene):
        loaded = list(loaded.dump())[0]
    return np.asarray(loaded.vertices, dtype=np.float64)


def post_mesh(client, data, name, params, accept=None):
    headers = {"accept": accept} if accept else {}
    return client.post(
        "/v1/noise/mesh",
        files={"mesh": (name, data)},
        data={"params": json.dumps(params)},
        headers=headers,
    )


def ply_vertex_data(content: bytes):
    back = trimesh.load(io.BytesIO(content), file_type="ply", process=False)
    return back.metadata["_ply_raw"]["vertex"]["data"]


def glb_attribute(content: bytes, name: str) -> np.ndarray:
    """The first primitive's attribute `name` as (count, width) float32."""
    doc = pygltflib.GLTF2.load_from_bytes(content)
    index = getattr(doc.meshes[0].primitives[0].attributes, name)
    acc = doc.accessors[index]
    view = doc.bufferViews[acc.bufferView]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    blob = doc.binary_blob()
    return np.frombuffer(blob, "<f4", acc.count * width, start).reshape(acc.count, width)


def world_tangent_gradient(points, normal, device):
    """The core's surface gradient (V, 2) turned into world vectors t1 g1 + t2 g2, with
    (t1, t2) = analytic.tangent_frame(normal) (one normal for the whole plane)."""
    normals = np.tile(normal, (len(points), 1))
    g2 = gabor().evaluate(points, normals=normals, mode="surface", device=device, output="gradient")
    t1, t2 = analytic.tangent_frame(normal)
    return g2, g2[:, :1] * t1 + g2[:, 1:] * t2


def test_mesh_values_answers_hold_the_cores_output_arrays(client, device):
    mesh, normal = tilted_plane()
    data = export(mesh, "ply")
    verts = file_vertices(data, "ply")
    r = post_mesh(client, data, "m.ply", {"noise": NOISE, "mode": "solid", "output": "phase"})
    np.testing.assert_array_equal(
        as_values(r), gabor().evaluate(verts, device=device, output="phase")
    )
    r = post_mesh(client, data, "m.ply", {"noise": NOISE, "output": "gradient"}, accept=NPY)
    g2, _ = world_tangent_gradient(verts, normal, device)
    got = as_values(r)
    assert got.shape == (len(verts), 2)
    np.testing.assert_allclose(got, g2, rtol=1e-4, atol=1e-3 * np.abs(g2).max())


def test_ply_answers_name_the_property_after_the_output(client, device):
    mesh, _ = tilted_plane()
    data = export(mesh, "ply")
    verts = file_vertices(data, "ply")
    params = {"noise": NOISE, "mode": "solid", "output": "intensity"}
    r = post_mesh(client, data, "m.ply", params, accept="application/x-ply")
    assert r.status_code == 200, r.text
    raw = ply_vertex_data(r.content)
    assert "noise" not in raw.dtype.names
    want = gabor().evaluate(verts, device=device, output="intensity")
    np.testing.assert_array_equal(raw["intensity"], want)
    # colours: the intensity map clamp(x / (3 sigma), 0, 1), sigma = sqrt(variance)
    sigma = np.sqrt(gabor().variance("solid"))
    grey = np.round(np.clip(want / (3 * sigma), 0, 1) * 255).astype(np.uint8)
    np.testing.assert_array_equal(raw["red"], grey)
    np.testing.assert_array_equal(raw["blue"], grey)


def test_ply_gradient_is_a_world_tangent_vector_in_file_order(client, device):
    """Surface mode: the PLY's gradient_x, _y, _z are t1 g1 + t2 g2 of the core's
    2-component gradient at each file vertex, tangent to the surface (PLY +z in, +z out:
    no turn)."""
    mesh, normal = tilted_plane()
    data = export(mesh, "ply")
    verts = file_vertices(data, "ply")
    r = post_mesh(
        client, data, "m.ply", {"noise": NOISE, "output": "gradient"}, "application/x-ply"
    )
    assert r.status_code == 200, r.text
    raw = ply_vertex_data(r.content)
    got = np.column_stack([raw["gradient_x"], raw["gradient_y"], raw["gradient_z"]])
    g2, want = world_tangent_gradient(verts, normal, device)
    scale = np.abs(want).max()
    np.testing.assert_allclose(got, want, atol=1e-3 * scale)
    np.testing.assert_allclose(got @ normal, 0.0, atol=1e-3 * scale)  # tangent
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), np.linalg.norm(g2, axis=1), rtol=1e-3)
    assert scale > 1.0
    # colours: the slope clamp(|g| / (3 g_rms), 0, 1), g_rms^2 = E|grad n|^2 (surface)
    rms = np.sqrt(gabor().gradient_variance("surface"))
    slope = np.round(np.clip(np.linalg.norm(want, axis=1) / (3 * rms), 0, 1) * 255)
    assert np.abs(raw["red"].astype(float) - slope).max() <= 1
    np.testing.assert_array_equal(raw["red"], raw["green"])
    assert raw["red"].std() > 10


def test_glb_answers_carry_underscore_attributes(client, device):
    """GLB: `_PHASE` (SCALAR) and `_GRADIENT` (VEC3 in the glTF +y-up world: the +z-up
    PLY's vectors turned as its root node turns the positions)."""
    mesh, normal = tilted_plane()
    data = export(mesh, "ply")
    verts = file_vertices(data, "ply")
    params = {"noise": NOISE, "mode": "solid", "output": "phase"}
    r = post_mesh(client, data, "m.ply", params, accept="model/gltf-binary")
    assert r.status_code == 200, r.text
    doc = pygltflib.GLTF2.load_from_bytes(r.content)
    assert getattr(doc.meshes[0].primitives[0].attributes, "_NOISE", None) is None
    got = glb_attribute(r.content, "_PHASE").ravel()
    np.testing.assert_array_equal(got, gabor().evaluate(verts, device=device, output="phase"))

    params = {"noise": NOISE, "mode": "solid", "output": "gradient"}
    r = post_mesh(client, data, "m.ply", params, accept="model/gltf-binary")
    got = glb_attribute(r.content, "_GRADIENT")
    turn = rotation_between_up("+z", "+y")
    np.testing.assert_allclose(turn, [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-12)
    want = gabor().evaluate(verts, device=device, output="gradient") @ turn.T
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)

    r = post_mesh(
        client, data, "m.ply", {"noise": NOISE, "output": "gradient"}, "model/gltf-binary"
    )
    _, world = world_tangent_gradient(verts, normal, device)
    got = glb_attribute(r.content, "_GRADIENT")
    np.testing.assert_allclose(got, world @ turn.T, atol=1e-3 * np.abs(world).max())


def test_mesh_file_vectors_turn_with_the_positions(client, device):
    """An OBJ (+y up) answered as PLY (+z up): the gradient's components turn as the
    positions do, so the vector still points along the noise's rise in the written file."""
    mesh = trimesh.creation.icosphere(1)
    data = export(mesh, "obj")
    verts = file_vertices(data, "obj")
    params = {"noise": NOISE, "mode": "solid", "output": "gradient"}
    r = post_mesh(client, data, "m.obj", params, accept="application/x-ply")
    assert r.status_code == 200, r.text
    assert "up +y written as +z" in r.headers["x-gabortex-mesh-changes"]
    raw = ply_vertex_data(r.content)
    turn = rotation_between_up("+y", "+z")
    written = np.column_stack([raw["x"], raw["y"], raw["z"]])
    np.testing.assert_allclose(written, verts @ turn.T, atol=1e-6)
    got = np.column_stack([raw["gradient_x"], raw["gradient_y"], raw["gradient_z"]])
    want = gabor().evaluate(verts, device=device, output="gradient") @ turn.T
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)


def test_mesh_output_errors(client):
    mesh, _ = tilted_plane(3)
    data = export(mesh, "ply")
    for params in (
        {"output": "curl"},
        {"output": "normal"},
        {"noise": {"type": "perlin"}, "output": "phase"},
        {"noise": {"type": "wavelet"}, "output": "gradient", "mode": "solid"},
    ):
        assert_problem(post_mesh(client, data, "m.ply", params), 422, "output")


# -- textures -------------------------------------------------------------------------


def texels(width, height, extent):
    """Texel centres (H*W, 2), row-major from the top (v grows down), footprints."""
    u0, v0, u1, v1 = extent
    du, dv = (u1 - u0) / width, (v1 - v0) / height
    v, u = np.meshgrid(
        v0 + (np.arange(height) + 0.5) * dv, u0 + (np.arange(width) + 0.5) * du, indexing="ij"
    )
    pts = np.column_stack([u.ravel(), v.ravel()])
    return pts, np.tile(np.diag([0.5 * du, 0.5 * dv]), (len(pts), 1, 1))


def texture(client, **body):
    r = client.post("/v1/texture", json={"noise": NOISE, **body})
    assert r.status_code == 200, r.text
    return r


def test_gradient_texture_is_two_float_channels_of_the_core(client, device):
    ext = [-0.5, 0.25, 1.5, 1.25]
    pts, fp = texels(20, 12, ext)
    want = gabor().evaluate(pts, footprint=fp, mode="planar", device=device, output="gradient")
    for fmt in ("exr", "tiff"):
        r = texture(client, width=20, height=12, extent=ext, format=fmt, output="gradient")
        img, names = decode_image(r.content, fmt)
        assert img.dtype == np.float32 and img.shape == (12, 20, 2)
        if fmt == "exr":
            assert names == ["gradient.u", "gradient.v"]
        np.testing.assert_array_equal(img.reshape(-1, 2), want)


SCALAR_MAPS = {
    "quadrature": lambda x, s: 0.5 + x / (6 * s),
    "intensity": lambda x, s: x / (3 * s),
    "phase": lambda x, s: (x + np.pi) / (2 * np.pi),
    "sawtooth": lambda x, s: (x + 1) / 2,
    "sine": lambda x, s: (x + 1) / 2,
    "square": lambda x, s: (x + 1) / 2,
}


@pytest.mark.parametrize("output", sorted(SCALAR_MAPS))
def test_grey_pngs_of_scalar_outputs_use_their_documented_maps(client, device, output):
    pts, fp = texels(16, 16, [0, 0, 1, 1])
    g = gabor()
    x = g.evaluate(pts, footprint=fp, mode="planar", device=device, output=output)
    sigma = np.sqrt(g.variance("planar"))
    want = np.clip(SCALAR_MAPS[output](x.astype(np.float64), sigma), 0, 1) * 65535
    r = texture(client, width=16, height=16, format="png", bit_depth=16, output=output)
    img, _ = decode_image(r.content, "png")
    assert img.shape == (16, 16, 1) and img.dtype == np.uint16
    assert np.abs(img.ravel().astype(np.float64) - want).max() <= 0.5 + 1e-6
    assert img.std() > 0.02 * 65535
    r = texture(client, width=16, height=16, format="exr", output=output)
    np.testing.assert_array_equal(decode_image(r.content, "exr")[0].ravel(), x)


def expected_normals(gradient: np.ndarray, strength: float) -> np.ndarray:
    """normalize(-s gx, -s gy, 1), x to the image's right (+u) and y to its top: the
    texture's rows go down in v, so gy = -d/dv."""
    gx, gy = gradient[:, 0], -gradient[:, 1]
    n = np.column_stack([-strength * gx, -strength * gy, np.ones(len(gradient))])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


@pytest.mark.parametrize("bits", [8, 16])
def test_normal_map_png_decodes_to_the_cores_gradient(client, device, bits):
    ext = [0.2, -0.3, 1.4, 0.6]
    strength = 0.03
    pts, fp = texels(24, 18, ext)
    grad = gabor().evaluate(pts, footprint=fp, mode="planar", device=device, output="gradient")
    want = expected_normals(grad, strength)
    r = texture(
        client,
        width=24,
        height=18,
        extent=ext,
        format="png",
        bit_depth=bits,
        output="normal",
        strength=strength,
    )
    assert r.headers["content-type"] == "image/png"
    img, _ = decode_image(r.content, "png")
    top = 2**bits - 1
    assert img.shape == (18, 24, 3) and img.dtype == (np.uint8 if bits == 8 else np.uint16)
    decoded = img.reshape(-1, 3).astype(np.float64) / top * 2 - 1
    assert np.abs(decoded - want).max() <= 1.0 / top + 1e-6  # half a step of 0.5 + n / 2
    assert np.abs(want[:, :2]).max() > 0.3  # the strength tilts the normals visibly
    r = texture(client, width=24, height=18, extent=ext, format="png", output="normal")
    steep, _ = decode_image(r.content, "png")  # the default strength 1: steeper normals
    assert steep[:, :, 2].mean() / 255 < img[:, :, 2].mean() / top - 0.05


def test_normal_map_exr_and_tiff_hold_half_n_plus_half(client, device):
    pts, fp = texels(16, 10, [0, 0, 1, 1])
    grad = gabor().evaluate(pts, footprint=fp, mode="planar", device=device, output="gradient")
    want = 0.5 + 0.5 * expected_normals(grad, 0.1)
    for fmt in ("exr", "tiff"):
        r = texture(client, width=16, height=10, format=fmt, output="normal", strength=0.1)
        img, names = decode_image(r.content, fmt)
        assert img.dtype == np.float32 and img.shape == (10, 16, 3)
        assert names == ["R", "G", "B"]
        np.testing.assert_allclose(img.reshape(-1, 3), want, atol=2e-7)


def test_normal_map_strength_zero_is_flat_and_negative_turns_the_relief(client):
    """As a bake's normal_map.strength and a render's bump: the map of -s is that of s with
    its tangential components negated, and 0 is the flat normal (0, 0, 1)."""
    body = {"width": 12, "height": 8, "format": "exr", "output": "normal"}
    up = decode_image(texture(client, **body, strength=0.1).content, "exr")[0] * 2 - 1
    down = decode_image(texture(client, **body, strength=-0.1).content, "exr")[0] * 2 - 1
    flat = decode_image(texture(client, **body, strength=0.0).content, "exr")[0] * 2 - 1
    assert np.abs(up[..., :2]).max() > 0.05
    np.testing.assert_allclose(down, up * np.array([-1.0, -1.0, 1.0]), atol=1e-6)
    np.testing.assert_allclose(flat.reshape(-1, 3), np.tile([0.0, 0.0, 1.0], (96, 1)), atol=1e-6)


def test_normal_map_agrees_with_the_texture_beside_it(client):
    """The normal map against finite differences of the value texture's own pixels
    (columns to the right, rows up the image): OpenGL +Y up means G follows the height's
    fall towards the image's top. Unfiltered, 12 pixels a cycle: central differences are
    within a few per cent of the gradient."""
    noise = {**NOISE, "frequency": 2.0, "filter": False}
    size, ext, s = 72, [0.0, 0.0, 1.0, 1.0], 0.05
    body = {"noise": noise, "width": size, "height": size, "extent": ext}
    h = decode_image(texture(client, **body, format="exr").content, "exr")[0][:, :, 0]
    r = texture(client, **body, format="exr", output="normal", strength=s)
    n = decode_image(r.content, "exr")[0] * 2 - 1
    step = 1.0 / size
    dh_dx = (h[1:-1, 2:] - h[1:-1, :-2]) / (2 * step)  # to the right
    dh_dy = (h[:-2, 1:-1] - h[2:, 1:-1]) / (2 * step)  # up the image: the row above
    fd = np.stack([-s * dh_dx, -s * dh_dy, np.ones_like(dh_dx)], axis=-1)
    fd /= np.linalg.norm(fd, axis=-1, keepdims=True)
    inner = n[1:-1, 1:-1]
    for k in (0, 1):
        corr = np.corrcoef(inner[..., k].ravel(), fd[..., k].ravel())[0, 1]
        assert corr > 0.98, (k, corr)
    assert np.abs(inner - fd).mean() < 0.02


def test_texture_output_errors(client):
    small = {"width": 4, "height": 4}
    for body, field in (
        ({"output": "curl"}, "output"),
        ({"output": "phase", "noise": {"type": "perlin"}}, "output"),
        ({"output": "normal", "noise": {"type": "wavelet"}}, "output"),
        ({"output": "gradient", "noise": {"type": "perlin"}, "format": "exr"}, "output"),
        ({"output": "gradient"}, "format"),  # PNG: one or three channels, not two
        ({"strength": 2.0}, "strength"),  # only with output normal
        ({"output": "phase", "strength": 2.0}, "strength"),
        ({"output": "normal", "strength": "steep"}, "strength"),
        ({"output": "normal", "strength": 1e9}, "strength"),
    ):
        r = client.post("/v1/texture", json={**small, **body})
        detail = assert_problem(r, 422, field)["detail"]
        if body.get("output") == "normal" and field == "output":
            assert "gradient" in detail  # a normal map needs the planar gradient


# -- info, budget, frames -------------------------------------------------------------


def test_info_lists_each_noise_types_outputs(client):
    from service.schemas import NoiseParams
    from service.work import noise_build

    info = client.get("/v1/info").json()
    for kind in info["noise_types"]:
        core = noise_build.build(NoiseParams(type=kind), 3)
        for mode in ("solid", "surface", "planar"):
            assert info["outputs"][kind][mode] == list(core.outputs(mode)), (kind, mode)
        planar = info["outputs"][kind]["planar"]
        normal = ["normal"] if "gradient" in planar else []
        assert info["texture_outputs"][kind] == planar + normal
    assert set(info["outputs"]["gabor"]["surface"]) == set(OUTPUTS)
    assert "normal" in info["texture_outputs"]["gabor"]
    if "perlin" in info["outputs"]:
        assert "phase" not in info["outputs"]["perlin"]["solid"]


def test_openapi_names_the_outputs(client):
    spec = client.get("/openapi.json").json()
    schemas = spec["components"]["schemas"]
    for name in ("PointsParams", "PointsRequest", "MeshParams"):
        assert schemas[name]["properties"]["output"]["enum"] == list(OUTPUTS), name
    tex = schemas["TextureRequest"]["properties"]
    assert tex["output"]["enum"] == [*OUTPUTS, "normal"]
    assert "strength" in tex
    assert "OpenGL" in spec["paths"]["/v1/texture"]["post"]["description"]


class Recording:
    """A noise that records the outputs it is asked for (and answers zeros)."""

    filter = True

    def __init__(self):
        self.asked = []

    def evaluate(
        self, points, normals=None, footprint=None, mode="solid", device=None, *, output="value"
    ):
        self.asked.append(output)
        shape = (len(points), 3) if output == "gradient" else (len(points),)
        return np.zeros(shape, dtype=np.float32)


def test_the_work_probe_times_the_requested_output():
    noise = Recording()
    p = rng_points(5000)
    fetch = lambda a, b: (p[a:b], None, None)  # noqa: E731
    work = cost.Workload(noise, len(p), fetch, "solid", "cpu", "points", "points", None, "gradient")
    cost.plan_chunks(work, max_chunk=1 << 16, budget_s=60.0)
    assert noise.asked and set(noise.asked) == {"gradient"}


def test_stoppable_evaluates_vector_outputs_in_chunks(device):
    g = gabor()
    p = rng_points(700, seed=8)
    wrapped = cost.Stoppable(g, lambda: False, max_chunk=256)
    got = wrapped.evaluate(p, mode="solid", device=device, output="gradient")
    np.testing.assert_array_equal(got, g.evaluate(p, device=device, output="gradient"))
    assert wrapped.outputs("planar") == tuple(g.outputs("planar"))
    assert wrapped.gradient_variance("solid") == g.gradient_variance("solid")


def test_core_tangent_frames_are_the_cores_frame_row_by_row():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(200, 3))
    n[:3] = [[0, 0, 1], [0, 0, -1], [1e-9, 0, -1]]  # the poles, and beside the seam
    t1, t2 = geometry.core_tangent_frames(n * 3.0)  # any length: made unit
    for k in range(len(n)):
        a, b = analytic.tangent_frame(n[k] / np.linalg.norm(n[k]))
        np.testing.assert_allclose(t1[k], a, atol=1e-12)
        np.testing.assert_allclose(t2[k], b, atol=1e-12)
    g = rng.normal(size=(200, 2))
    np.testing.assert_allclose(
        geometry.tangent_vectors(n, g), t1 * g[:, :1] + t2 * g[:, 1:], atol=1e-12
    )

"""POST /v1/render and POST /v1/bake: the library's images over HTTP, formats, filtering,
seam padding, GLB, and bad meshes and cameras answered with problem+json."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import trimesh
from svc_helpers import app_client, assert_problem, decode_image

from service.answers import encoding
from service.bodies import meshes
from warp_kernels import GaborNoise, bake, render, shading
from warp_kernels.camera import THREE_QUARTER, Camera, frame_mesh

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
SMALL = {"width": 64, "height": 48}


def sphere_ply() -> bytes:
    return trimesh.creation.icosphere(2).export(file_type="ply")


def uploaded(data: bytes, fmt: str) -> meshes.UploadedMesh:
    """The mesh exactly as the service parses it."""
    return meshes.read_mesh(data, fmt, 10**7, 10**7)


def post(client, route, data, name, params=None, accept=None, **fields):
    form = {"params": json.dumps(params)} if params is not None else {}
    form.update(fields)
    headers = {"accept": accept} if accept else {}
    return client.post(route, files={"mesh": (name, data)}, data=form, headers=headers)


# PLY and STL files are +z up (what Blender's exporters write): the automatic camera's
# three-quarter view, its up and the default light turn from +y to +z (y -> z, z -> -y)
Z_UP_VIEW = (THREE_QUARTER[0], -THREE_QUARTER[2], THREE_QUARTER[1])
Z_UP_LIGHT = shading.Light((0.45, -0.4, 0.8), 0.85, 0.2)


def library_render(
    device, data: bytes, fmt: str, camera=None, noise=None, **kw
) -> render.RenderResult:
    mesh = uploaded(data, fmt)
    z_up = fmt in ("ply", "stl")
    if camera is None and z_up:
        camera = frame_mesh(
            mesh.vertices, SMALL["width"], SMALL["height"], view=Z_UP_VIEW, up=(0.0, 0.0, 1.0)
        )
    cam = camera or frame_mesh(mesh.vertices, SMALL["width"], SMALL["height"])
    if z_up:
        kw.setdefault("light", Z_UP_LIGHT)
    return render.render(
        mesh.vertices,
        mesh.faces,
        noise if noise is not None else GaborNoise(**NOISE),
        cam,
        vertex_normals=mesh.normals,
        uvs=mesh.uvs,
        device=device,
        **kw,
    )


def test_render_png_equals_the_library_render(client, device):
    data = sphere_ply()
    r = post(client, "/v1/render", data, "ball.ply", {"noise": NOISE, "camera": SMALL})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    timings = json.loads(r.headers["x-gabortex-timings"])
    stages = {"upload", "decode", "estimate", "bvh_build", "ray_cast", "noise", "shade", "encode"}
    assert stages <= set(timings)
    assert all(v >= 0 for v in timings.values())
    got, names = decode_image(r.content, "png")
    assert got.shape == (48, 64, 3) and got.dtype == np.uint8 and names == ["R", "G", "B"]
    want = library_render(device, data, "ply")
    np.testing.assert_array_equal(got, encoding.quantize(want.color, 8))
    # the sphere is in the middle on a white background, and wears varied noise
    assert (got[0, 0] == 255).all() and want.mask[24, 32] == 1.0
    assert got[want.mask == 1].std() > 20


def test_render_exr_tiff_jpeg(client, device):
    data = sphere_ply()
    params = {"noise": NOISE, "camera": SMALL, "mode": "solid"}
    want = library_render(device, data, "ply", mode="solid")
    r = post(client, "/v1/render", data, "ball.ply", {**params, "format": "exr"})
    assert r.status_code == 200 and r.headers["content-type"] == "image/x-exr", r.text
    px, names = decode_image(r.content, "exr")
    assert px.shape == (48, 64, 9) and px.dtype == np.float32
    assert sorted(names) == sorted(["R", "G", "B", "A", "noise", "Z", "N.x", "N.y", "N.z"])
    ch = {n: px[:, :, i] for i, n in enumerate(names)}
    np.testing.assert_array_equal(np.stack([ch["R"], ch["G"], ch["B"]], -1), want.color)
    np.testing.assert_array_equal(ch["noise"], want.value)
    np.testing.assert_array_equal(ch["A"], want.mask)
    covered = want.mask == 1.0
    assert np.isinf(ch["Z"][want.mask == 0]).all() and np.isfinite(ch["Z"][covered]).all()
    np.testing.assert_array_equal(ch["Z"][covered], want.depth[covered])
    normal = np.stack([ch["N.x"], ch["N.y"], ch["N.z"]], -1)
    np.testing.assert_allclose(np.linalg.norm(normal[covered], axis=1), 1.0, atol=1e-5)

    r = post(client, "/v1/render", data, "ball.ply", {**params, "format": "tiff"})
    assert r.status_code == 200 and r.headers["content-type"] == "image/tiff"
    px, _ = decode_image(r.content, "tiff")
    assert px.shape == (48, 64, 3) and px.dtype == np.uint16
    np.testing.assert_array_equal(px, encoding.quantize(want.color, 16))

    r = post(client, "/v1/render", data, "ball.ply", {**params, "format": "jpeg", "quality": 95})
    assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
    px, _ = decode_image(r.content, "jpg")
    assert px.shape == (48, 64, 3) and px.dtype == np.uint8
    err = np.abs(px.astype(float) - encoding.quantize(want.color, 8))
    assert err.mean() < 4.0  # lossy, but the same picture


def test_render_explicit_camera_and_position_only(client, device):
    data = sphere_ply()
    cam = {"position": [0.0, 0.5, 4.0], "look_at": [0.0, 0.0, 0.0], "fov_deg": 30.0, **SMALL}
    r = post(client, "/v1/render", data, "ball.ply", {"noise": NOISE, "camera": cam})
    assert r.status_code == 200, r.text
    # no camera.up: the file's up axis (+z for PLY)
    want = library_render(
        device, data, "ply", Camera((0, 0.5, 4), (0, 0, 0), (0, 0, 1), 30.0, 64, 48)
    )
    np.testing.assert_array_equal(decode_image(r.content, "png")[0], encoding.quantize(want.color))
    # position alone looks at the bounding-box centre (the origin here)
    del cam["look_at"]
    r2 = post(client, "/v1/render", data, "ball.ply", {"noise": NOISE, "camera": cam})
    assert r2.status_code == 200 and r2.content == r.content


def test_render_uv_mode_uses_the_mesh_uvs(client, device):
    data = quad_obj(0.0, 1.0)
    cam = {"position": [0.5, 0.5, 2.0], "look_at": [0.5, 0.5, 0.0], **SMALL}
    r = post(client, "/v1/render", data, "quad.obj", {"noise": NOISE, "mode": "uv", "camera": cam})
    assert r.status_code == 200, r.text
    mesh = uploaded(data, "obj")
    want = render.render(
        mesh.vertices,
        mesh.faces,
        GaborNoise(**NOISE),
        Camera((0.5, 0.5, 2.0), (0.5, 0.5, 0.0), (0, 1, 0), 40.0, 64, 48),
        mode="uv",
        vertex_normals=mesh.normals,
        uvs=mesh.uvs,
        device=device,
    )
    got = decode_image(r.content, "png")[0]
    np.testing.assert_array_equal(got, encoding.quantize(want.color))
    assert got[want.mask == 1].std() > 20


def horizon_plane() -> bytes:
    s = 400.0
    v = [[-s, 0, -s], [s, 0, -s], [s, 0, s], [-s, 0, s]]
    return trimesh.Trimesh(v, [[0, 2, 1], [0, 3, 2]], process=False).export(file_type="ply")


def test_filtering_removes_far_field_aliasing(client):
    """A plane receding to the horizon: against a 128-sample render of the unfiltered noise
    (the same Gaussian pixel filter, sampled), the 1-sample filtered render's error in the
    far field is a small fraction of the 1-sample unfiltered render's."""
    data = horizon_plane()
    cam = {"position": [0, 1.0, 0], "look_at": [0, 0.55, -10], **SMALL}

    def channels(filtered: bool, spp: int):
        noise = {"frequency": 2.0, "impulses": 8.0, "seed": 1, "filter": filtered}
        params = {"noise": noise, "mode": "solid", "camera": cam, "spp": spp, "format": "exr"}
        r = post(client, "/v1/render", data, "plane.ply", params)
        assert r.status_code == 200, r.text
        px, names = decode_image(r.content, "exr")
        return {n: px[:, :, i] for i, n in enumerate(names)}

    ref, unfiltered, filtered = channels(False, 128), channels(False, 1), channels(True, 1)
    far = (ref["A"] == 1) & (ref["Z"] > 10.0)
    near = (ref["A"] == 1) & (ref["Z"] < 3.0)
    assert far.sum() > 100 and near.sum() > 100

    def rmse(img, band):
        return float(np.sqrt(np.mean((img["noise"][band] - ref["noise"][band]) ** 2)))

    assert rmse(filtered, far) < 0.25 * rmse(unfiltered, far)
    # the unfiltered far field is aliased noise as loud as the near field; filtered it fades
    assert filtered["noise"][far].std() < 0.5 * unfiltered["noise"][far].std()
    assert rmse(filtered, near) < 0.1 * ref["noise"][near].std() + rmse(unfiltered, near)


def quad_obj(u0=0.25, u1=0.75) -> bytes:
    """A unit square in the z = 0 plane whose uvs cover [u0, u1]^2 (one chart)."""
    return (
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
        f"vt {u0} {u0}\nvt {u1} {u0}\nvt {u1} {u1}\nvt {u0} {u1}\n"
        "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
    ).encode()


def test_bake_exr_png_and_seam_padding(client, device):
    data = quad_obj()
    mesh = uploaded(data, "obj")
    assert mesh.uvs is not None and len(mesh.uvs) == 4
    params = {"noise": NOISE, "resolution": 32, "padding": 3}
    want = bake.bake(
        mesh.vertices, mesh.faces, GaborNoise(**NOISE), 32, uvs=mesh.uvs, padding=3, device=device
    )
    r = post(client, "/v1/bake", data, "quad.obj", {**params, "format": "exr"})
    assert r.status_code == 200 and r.headers["content-type"] == "image/x-exr", r.text
    assert {"unwrap", "rasterize", "noise", "padding", "encode"} <= set(
        json.loads(r.headers["x-gabortex-timings"])
    )
    tex, _ = decode_image(r.content, "exr")
    assert tex.shape == (32, 32, 1)
    tex = tex[:, :, 0]
    np.testing.assert_array_equal(tex, want.texture)
    # the chart covers texels 8..23 in both axes; padding fills three more rings, no further
    rows = np.flatnonzero(want.mask.any(axis=1))
    assert (rows.min(), rows.max()) == (8, 23)
    ring = want.padded_mask & ~want.mask
    assert ring.sum() == 22 * 22 - 16 * 16
    assert np.all(tex[ring] != 0.0) and np.all(tex[~want.padded_mask] == 0.0)
    # a padded texel is close to the chart's border values (it averages its neighbours)
    assert abs(tex[7, 12] - tex[8, 12]) < 0.5 * np.abs(tex[want.mask]).max()

    r = post(client, "/v1/bake", data, "quad.obj", {**params, "bit_depth": 16})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    png, names = decode_image(r.content, "png")
    assert png.shape == (32, 32, 1) and png.dtype == np.uint16
    sigma = np.sqrt(GaborNoise(**NOISE).variance("solid"))
    np.testing.assert_array_equal(png[:, :, 0], encoding.quantize(encoding.grey(tex, sigma), 16))


def test_bake_glb_with_xatlas_uvs(client):
    data = trimesh.creation.icosphere(1).export(file_type="stl")  # no uvs: xatlas
    params = {"noise": NOISE, "resolution": 64}
    r = post(client, "/v1/bake", data, "ball.stl", params, accept=encoding.GLB)
    assert r.status_code == 200 and r.headers["content-type"] == encoding.GLB, r.text
    scene = trimesh.load(io.BytesIO(r.content), file_type="glb")
    (geom,) = scene.geometry.values()
    material = geom.visual.material
    image = material.baseColorTexture
    assert image is not None and image.size == (64, 64)
    assert geom.visual.uv.shape == (len(geom.vertices), 2)
    assert len(geom.vertices) > 42  # split along the seams xatlas cut
    # the GLB's texture is the PNG bake of the same mesh (the same unwrap is deterministic)
    png = post(client, "/v1/bake", data, "ball.stl", params)
    assert png.status_code == 200
    grey, _ = decode_image(png.content, "png")
    rgb = np.asarray(image.convert("RGB"))
    np.testing.assert_array_equal(rgb, np.repeat(grey, 3, axis=2))
    # uvs in [0, 1], and the covered texels under them are not background grey only
    assert geom.visual.uv.min() >= 0.0 and geom.visual.uv.max() <= 1.0
    assert grey.std() > 10
    r = post(client, "/v1/bake", data, "ball.stl", {**params, "format": "glb"})
    assert r.status_code == 200 and r.content[:4] == b"glTF"


def healthy(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    r = post(client, "/v1/render", sphere_ply(), "ok.ply", {"camera": {"width": 8, "height": 8}})
    assert r.status_code == 200, r.text


@pytest.mark.parametrize(
    "data,name,status,field",
    [
        (b"\x00\x17garbage, not a mesh" * 10, "bad.ply", 422, "mesh"),
        (b"", "empty.obj", 422, "mesh"),
        (b"solid x\nendsolid x\n", "empty.stl", 422, "mesh"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "cloud.obj", 422, "mesh"),
        (sphere_ply(), "ball.xyz", 415, "format"),
        (sphere_ply(), "noextension", 415, "format"),
    ],
)
@pytest.mark.parametrize("route", ["/v1/render", "/v1/bake"])
def test_bad_meshes(client, route, data, name, status, field):
    r = post(client, route, data, name, {"camera": SMALL} if route == "/v1/render" else {})
    assert_problem(r, status, field)
    healthy(client)


@pytest.mark.parametrize(
    "camera,field",
    [
        ({"position": [1, 2, 3], "look_at": [1, 2, 3]}, "camera.look_at"),
        ({"position": [0, 0, 5], "look_at": [0, 0, 0]}, "camera.up"),
        ({"position": [0, 5, 0], "look_at": [0, 0, 0], "up": [0, 1, 0]}, "camera.up"),
        ({"fov_deg": 0}, "camera.fov_deg"),
        ({"fov_deg": 180}, "camera.fov_deg"),
        ({"width": 0}, "camera.width"),
        ({"height": 0}, "camera.height"),
        ({"look_at": [0, 0, 0]}, "camera.position"),
        ({"position": [0, 0, float("nan")]}, "camera.position.2"),
    ],
)
def test_bad_cameras(client, camera, field):
    r = post(client, "/v1/render", sphere_ply(), "ball.ply", {"camera": {**SMALL, **camera}})
    assert_problem(r, 422, field)
    healthy(client)


@pytest.mark.parametrize(
    "params,status,field",
    [
        ({"format": "bmp"}, 415, "format"),
        ({"mode": "uv"}, 422, "mode"),
        ({"mode": "uv", "noise": {"transform": {"scale": 2.0}}}, 422, "noise.transform"),
        ({"spp": 0}, 422, "spp"),
        ({"colormap": {"stops": [{"x": 1, "color": [0, 0, 0]}]}}, 422, "colormap.stops"),
        (
            {"colormap": {"stops": [{"x": 1, "color": [0, 0, 0]}, {"x": 0, "color": [1, 1, 1]}]}},
            422,
            "colormap.stops",
        ),
        ({"light": {"direction": [0, 0, 0]}}, 422, "light.direction"),
        ({"background": [1, 1]}, 422, "background"),
        ({"frobnicate": 1}, 422, "frobnicate"),
    ],
)
def test_bad_render_params(client, params, status, field):
    r = post(client, "/v1/render", sphere_ply(), "ball.ply", {"camera": SMALL, **params})
    assert_problem(r, status, field)


@pytest.mark.parametrize(
    "params,status,field",
    [
        ({"format": "jpeg"}, 415, "format"),
        ({"resolution": 0}, 422, "resolution"),
        ({"padding": 65}, 422, "padding"),
        ({"mode": "uv"}, 422, "mode"),
    ],
)
def test_bad_bake_params(client, params, status, field):
    assert_problem(post(client, "/v1/bake", quad_obj(), "q.obj", params), status, field)


def test_size_limits_are_413():
    with app_client(max_image_pixels=1000, max_render_samples=2000) as c:
        r = post(c, "/v1/render", sphere_ply(), "b.ply", {"camera": {"width": 40, "height": 40}})
        assert_problem(r, 413, "camera.width")
        params = {"camera": {**SMALL, "width": 20}, "spp": 4}
        r = post(c, "/v1/render", sphere_ply(), "b.ply", params)
        assert_problem(r, 413, "spp")
        assert_problem(post(c, "/v1/bake", quad_obj(), "q.obj", {"resolution": 64}), 413)


def exr_channels(data: bytes) -> dict[str, np.ndarray]:
    px, names = decode_image(data, "exr")
    return {n: px[:, :, i] for i, n in enumerate(names)}


def test_render_of_an_octave_sum_equals_the_library_fractal(client, device):
    from warp_kernels import Fractal

    data = sphere_ply()
    params = {"noise": {**NOISE, "octaves": 3, "gain": 0.5}, "camera": SMALL, "format": "exr"}
    r = post(client, "/v1/render", data, "ball.ply", params)
    assert r.status_code == 200, r.text
    ch = exr_channels(r.content)
    want = library_render(
        device, data, "ply", noise=Fractal(GaborNoise(**NOISE), octaves=3, gain=0.5)
    )
    hit = want.mask > 0
    assert hit.sum() > 500
    np.testing.assert_array_equal(ch["noise"], want.value)


@pytest.mark.parametrize("kind", ["perlin", "wavelet"])
def test_renders_of_perlin_and_wavelet_noise(client, device, kind):
    from warp_kernels import PerlinNoise, WaveletNoise

    cls = {"perlin": PerlinNoise, "wavelet": WaveletNoise}[kind]
    data = sphere_ply()
    r = post(
        client,
        "/v1/render",
        data,
        "ball.ply",
        {"noise": {"type": kind, "frequency": 4.0}, "camera": SMALL, "format": "exr"},
    )
    assert r.status_code == 200, r.text
    ch = exr_channels(r.content)
    want = library_render(device, data, "ply", noise=cls(frequency=4.0))
    np.testing.assert_array_equal(ch["noise"], want.value)
    np.testing.assert_array_equal(ch["A"], want.mask)
    assert want.value[want.mask > 0].std() > 0.02


def test_bake_of_wavelet_noise_equals_the_library(client, device):
    from warp_kernels import WaveletNoise

    data = quad_obj()
    mesh = uploaded(data, "obj")
    noise = WaveletNoise(frequency=4.0, octaves=2)
    want = bake.bake(mesh.vertices, mesh.faces, noise, 32, uvs=mesh.uvs, padding=3, device=device)
    params = {
        "noise": {"type": "wavelet", "frequency": 4.0, "octaves": 2},
        "resolution": 32,
        "padding": 3,
        "format": "exr",
    }
    r = post(client, "/v1/bake", data, "quad.obj", params)
    assert r.status_code == 200, r.text
    tex, _ = decode_image(r.content, "exr")
    np.testing.assert_array_equal(tex[:, :, 0], want.texture)
    assert want.texture[want.mask].std() > 0.05


def grey_levels(values, sigma: float, top: int) -> np.ndarray:
    """The documented grey map: round(clamp(1/2 + x / (6 sigma), 0, 1) top)."""
    g = np.clip(0.5 + np.asarray(values, dtype=np.float64) / (6.0 * sigma), 0.0, 1.0)
    return np.round(g * top)


@pytest.mark.parametrize("bits", [8, 16])
def test_bake_png_of_an_octave_sum_uses_the_sums_sigma(client, device, bits):
    """sigma^2 of an octave sum is sum_k gain^(2k) Var_k (Var_k of octave k's frequency);
    the PNG maps the Fractal's texels with it, not with octave 0's alone."""
    from warp_kernels import Fractal

    data = quad_obj()
    mesh = uploaded(data, "obj")
    layers = Fractal(GaborNoise(**NOISE), octaves=3, gain=0.7)
    want = bake.bake(mesh.vertices, mesh.faces, layers, 32, uvs=mesh.uvs, padding=3, device=device)
    sigma = np.sqrt(sum(0.49**k * layer.variance("solid") for k, layer in enumerate(layers.layers)))
    assert sigma > 1.1 * np.sqrt(layers.layers[0].variance("solid"))  # octaves add up
    params = {
        "noise": {**NOISE, "octaves": 3, "gain": 0.7},
        "resolution": 32,
        "padding": 3,
        "format": "png",
        "bit_depth": bits,
    }
    r = post(client, "/v1/bake", data, "quad.obj", params)
    assert r.status_code == 200, r.text
    png, _ = decode_image(r.content, "png")
    np.testing.assert_array_equal(png[:, :, 0], grey_levels(want.texture, sigma, 2**bits - 1))


def rotation(axis, angle: float) -> np.ndarray:
    """Rodrigues: the rotation by `angle` about `axis`."""
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross


def matrix4(a: np.ndarray, t) -> list[list[float]]:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = a, t
    return m.tolist()


@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_render_with_a_matrix_transform_equals_moving_the_scene(client, device, mode):
    """Noise at A p + t for a similarity A = c R: the same noise channel as the mesh and the
    camera moved by x -> A x + t with plain noise (the picture is the same; each hit's
    point, normal R n and footprint A J move with it)."""
    a = 1.7 * rotation([1.0, 2.0, 3.0], 0.7)
    t = np.array([0.3, -1.2, 2.5])
    mesh = trimesh.creation.icosphere(2)
    cam = frame_mesh(mesh.vertices, SMALL["width"], SMALL["height"])
    camera = {
        "position": list(cam.position),
        "look_at": list(cam.look_at),
        "up": list(cam.up),
        "fov_deg": cam.fov_deg,
        **SMALL,
    }
    params = {
        "noise": {**NOISE, "transform": {"matrix": matrix4(a, t)}},
        "camera": camera,
        "mode": mode,
        "format": "exr",
    }
    r = post(client, "/v1/render", mesh.export(file_type="ply"), "ball.ply", params)
    assert r.status_code == 200, r.text
    ch = exr_channels(r.content)
    moved = mesh.copy()
    moved.vertices = mesh.vertices @ a.T + t
    cam_moved = Camera(
        a @ np.asarray(cam.position) + t,
        a @ np.asarray(cam.look_at) + t,
        a @ np.asarray(cam.up),
        cam.fov_deg,
        SMALL["width"],
        SMALL["height"],
    )
    want = library_render(device, moved.export(file_type="ply"), "ply", camera=cam_moved, mode=mode)
    hit = (want.mask > 0) & (ch["A"] > 0)
    assert hit.sum() > 500 and np.mean(want.mask == ch["A"]) > 0.99
    # float32 hits of two different scenes: equal but for pixels on a kernel's cut edge
    assert np.mean(np.abs(ch["noise"][hit] - want.value[hit]) < 1e-3) > 0.98
    assert want.value[hit].std() > 0.1
    plain = library_render(device, mesh.export(file_type="ply"), "ply", camera=cam, mode=mode)
    assert np.mean(np.abs(ch["noise"][hit] - plain.value[hit]) < 1e-3) < 0.2


@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_bake_with_a_matrix_transform_equals_baking_the_moved_mesh(client, device, mode):
    """Any affine map: texel points move to A p + t, footprints to A J (dP/du of the moved
    mesh), normals to A^-T n (the moved mesh's own), so the bake equals the plain bake of
    the mesh moved by A (the same uvs: the same texels)."""
    a = np.array([[1.3, 0.4, -0.2], [-0.5, 0.9, 0.3], [0.2, 0.6, 1.1]])
    t = np.array([2.0, -0.7, 0.4])
    data = quad_obj()
    mesh = uploaded(data, "obj")
    params = {
        "noise": {**NOISE, "transform": {"matrix": matrix4(a, t)}},
        "mode": mode,
        "resolution": 32,
        "padding": 3,
        "format": "exr",
    }
    r = post(client, "/v1/bake", data, "quad.obj", params)
    assert r.status_code == 200, r.text
    tex, _ = decode_image(r.content, "exr")
    moved = mesh.vertices @ a.T + t
    want = bake.bake(
        moved, mesh.faces, GaborNoise(**NOISE), 32, mode, uvs=mesh.uvs, padding=3, device=device
    )
    sigma = np.sqrt(GaborNoise(**NOISE).variance("solid"))
    np.testing.assert_allclose(tex[:, :, 0], want.texture, atol=1e-4 * sigma)
    plain = bake.bake(
        mesh.vertices, mesh.faces, GaborNoise(**NOISE), 32, mode, uvs=mesh.uvs, padding=3,
        device=device,
    )  # fmt: skip
    assert np.abs(plain.texture - want.texture)[want.mask].mean() > 0.1 * sigma


def answers_at_once(client):
    """(mesh, render params, bake params, render answer, bake answer) of a small render
    and bake answered at once (200) by `client`: what the job tests compare against."""
    data = sphere_ply()
    params = {"noise": NOISE, "camera": SMALL}
    bake_params = {"noise": NOISE, "resolution": 16, "format": "exr"}
    sync = post(client, "/v1/render", data, "ball.ply", params)
    sync_bake = post(client, "/v1/bake", data, "ball.ply", bake_params)
    assert sync.status_code == sync_bake.status_code == 200
    return data, params, bake_params, sync, sync_bake


def job_result(c, route, data, body) -> bytes:
    """The result of posting `data` to `route`, which must answer 202 (a job): followed
    through its events to its result."""
    r = post(c, route, data, "ball.ply", body)
    assert r.status_code == 202, r.text
    job = r.json()["id"]
    with c.stream("GET", f"/v1/jobs/{job}/events") as events:
        assert '"state": "done"' in "".join(events.iter_text())
    result = c.get(f"/v1/jobs/{job}/result")
    assert result.status_code == 200
    return result.content


def test_large_meshes_become_jobs_above_async_faces(client, device):
    """GABORTEX_ASYNC_FACES: a render or bake of a mesh with more faces is a job (202) whose
    result is the synchronous answer's bytes (on the same device: a CPU render and a CUDA
    render need not agree to the byte, their BVHs and float arithmetic differ)."""
    data, params, bake_params, sync, sync_bake = answers_at_once(client)  # 320 faces
    with app_client(device=device, async_faces=319) as c:
        for route, body, want in (
            ("/v1/render", params, sync),
            ("/v1/bake", bake_params, sync_bake),
        ):
            assert job_result(c, route, data, body) == want.content
        r = post(c, "/v1/render", trimesh.creation.icosphere(1).export(file_type="ply"),
                 "small.ply", params)  # fmt: skip
        assert r.status_code == 200  # 80 faces: at or below the threshold, no job


def test_renders_and_bakes_estimated_long_become_jobs(client, device):
    """GABORTEX_ASYNC_WORK_S: a render or bake below every size threshold whose cost
    probe estimates more noise seconds is a job (202) with the answer's bytes; under the
    default (10 s) the same requests are answered at once (the `client` fixture's)."""
    data, params, bake_params, sync, sync_bake = answers_at_once(client)
    with app_client(device=device, async_work_s=1e-9) as c:
        for route, body, want in (
            ("/v1/render", params, sync),
            ("/v1/bake", bake_params, sync_bake),
        ):
            assert job_result(c, route, data, body) == want.content


def test_work_beyond_the_budget_of_an_answer_at_once_is_a_job_not_a_413(client, device):
    """A render or bake estimated longer than the budget of an answer at once, but within
    what a job may run, becomes a job (202) with the answer's bytes: the same request with
    `async: true` would be taken. Beyond the job's time limit too it is a 413 naming the
    field (not a 202: no job is started)."""
    data, params, bake_params, sync, sync_bake = answers_at_once(client)
    with app_client(device=device, work_budget_s=1e-9, job_timeout_s=3600) as c:
        assert job_result(c, "/v1/render", data, params) == sync.content
        assert job_result(c, "/v1/bake", data, bake_params) == sync_bake.content
    with app_client(device=device, work_budget_s=1e-9, job_timeout_s=1e-9) as c:
        body = assert_problem(post(c, "/v1/render", data, "ball.ply", params), 413, "camera.width")
        assert "budget" in body["detail"]
        assert_problem(post(c, "/v1/bake", data, "ball.ply", bake_params), 413, "resolution")


def test_a_long_format_is_not_echoed_in_full(client):
    """The `format` part (or a file name's extension) may be as long as the body: the 415
    repeats only its first characters."""
    data = sphere_ply()
    for kw in ({"format": "x" * 1_000_000}, {}):
        name = "ball.ply" if kw else "ball." + "y" * 2_000
        body = assert_problem(post(client, "/v1/render", data, name, {}, **kw), 415, "format")
        assert len(body["detail"]) < 300 and "..." in body["detail"]


def test_size_thresholds_of_jobs_follow_the_device():
    """Unset, a render on CUDA has no face threshold (its BVH build and ray cast take
    milliseconds there) and a larger sample one; CPU renders and every bake keep a million
    faces; a setting applies on every device. /v1/info shows the render's on its device."""
    from service.config import Settings

    unset = Settings()
    assert unset.async_faces_for("cpu") == unset.async_faces_for("cuda:0", "bake") == 1_000_000
    assert unset.async_faces_for("cuda:0") is None
    assert unset.async_samples_for("cpu") == 4_194_304
    assert unset.async_samples_for("cuda:0") == 16_777_216
    given = Settings(async_faces=5, async_samples=7)
    assert given.async_faces_for("cuda:0") == given.async_faces_for("cpu", "bake") == 5
    assert given.async_samples_for("cuda:0") == 7
    with app_client(async_samples=123) as c:
        limits = c.get("/v1/info").json()["limits"]
        assert limits["async_samples"] == 123 and limits["async_faces"] == 1_000_000


def test_two_workers_evaluate_at_once():
    """GABORTEX_WORKERS=2: with one worker held by a blocked job, a request still runs (on
    the other) and answers the core's values; concurrent requests all answer correctly."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    release, started = threading.Event(), threading.Event()

    def held(cancel):
        started.set()
        assert release.wait(60)

    p = np.random.default_rng(4).uniform(-1, 1, (500, 3))
    want = GaborNoise(**NOISE).evaluate(p, device="cpu")
    # a request that wrongly waited for the held worker would time out (503), not hang
    with app_client(workers=2, queue_depth=8, request_timeout_s=5) as c:
        sched = c.app.state.scheduler
        blocked = c.portal.start_task_soon(sched.submit, held)
        try:
            assert started.wait(30)
            r = c.post("/v1/noise/points", json={"noise": NOISE, "points": p.tolist()})
            assert r.status_code == 200, r.text
            np.testing.assert_array_equal(np.float32(r.json()["values"]), want)
        finally:
            release.set()
        blocked.result(30)

        def one(k):
            q = p[k::4]
            r = c.post("/v1/noise/points", json={"noise": NOISE, "points": q.tolist()})
            return r.status_code, np.float32(r.json()["values"]), want[k::4]

        with ThreadPoolExecutor(4) as pool:
            for status, got, expected in pool.map(one, range(4)):
                assert status == 200
                np.testing.assert_array_equal(got, expected)


def test_a_mesh_that_crashes_xatlas_is_a_422_and_the_service_goes_on(client):
    """xatlas (the unwrapper of meshes without uvs) segfaults on trimesh's subdivision-6
    icosphere (upstream jpcy/xatlas#151); the service runs it in a child process and
    promises a 422 naming the mesh, as a request and as a job. Checked against xatlas
    itself here, so that a fixed xatlas turns the promise into a plain 200."""
    import subprocess
    import sys

    mesh = trimesh.creation.icosphere(6)
    child = (
        "import numpy as np, trimesh, xatlas\n"
        "m = trimesh.creation.icosphere(6)\n"
        "a = xatlas.Atlas()\n"
        "a.add_mesh(np.float32(m.vertices), np.uint32(m.faces))\n"
        "p = xatlas.PackOptions(); p.resolution = 32; p.padding = 4\n"
        "a.generate(xatlas.ChartOptions(), p)\n"
    )
    crashes = subprocess.run([sys.executable, "-c", child], capture_output=True).returncode < 0
    data = mesh.export(file_type="ply")
    params = {"noise": NOISE, "resolution": 32}
    r = post(client, "/v1/bake", data, "ball.ply", params)
    if not crashes:
        assert r.status_code == 200, r.text
        return
    body = assert_problem(r, 422, "mesh")
    assert "xatlas crashed" in body["detail"] and "UVs" in body["detail"]
    r = post(client, "/v1/bake", data, "ball.ply", {**params, "async": True})
    assert r.status_code == 202, r.text
    job = r.json()["id"]
    with client.stream("GET", f"/v1/jobs/{job}/events") as events:
        assert '"state": "failed"' in "".join(events.iter_text())
    body = assert_problem(client.get(f"/v1/jobs/{job}/result"), 422, "mesh")
    assert "xatlas crashed" in body["detail"]
    r = post(client, "/v1/bake", sphere_ply(), "ball.ply", params)  # and it goes on serving
    assert r.status_code == 200, r.text


def test_transform_offset_equals_moving_the_mesh_and_camera(client, device):
    """Noise at A p + t: with A = I, the same image as the mesh and camera moved by t."""
    offset = np.array([3.25, -1.5, 7.0])
    mesh = trimesh.creation.icosphere(2)
    cam = frame_mesh(mesh.vertices, SMALL["width"], SMALL["height"])
    camera = {
        "position": list(cam.position),
        "look_at": list(cam.look_at),
        "up": list(cam.up),
        "fov_deg": cam.fov_deg,
        **SMALL,
    }
    params = {
        "noise": {**NOISE, "transform": {"offset": offset.tolist()}},
        "camera": camera,
        "format": "exr",
    }
    r = post(client, "/v1/render", mesh.export(file_type="ply"), "ball.ply", params)
    assert r.status_code == 200, r.text
    ch = exr_channels(r.content)
    moved = mesh.copy()
    moved.apply_translation(offset)
    cam_moved = Camera(
        np.add(cam.position, offset),
        np.add(cam.look_at, offset),
        cam.up,
        cam.fov_deg,
        SMALL["width"],
        SMALL["height"],
    )
    want = library_render(device, moved.export(file_type="ply"), "ply", camera=cam_moved)
    hit = (want.mask > 0) & (ch["A"] > 0)
    assert hit.sum() > 500
    assert np.mean(np.abs(ch["noise"][hit] - want.value[hit]) < 1e-3) > 0.98


def test_bake_of_an_octave_sum_equals_the_library_fractal(client, device):
    from warp_kernels import Fractal

    data = quad_obj()
    mesh = uploaded(data, "obj")
    noise = Fractal(GaborNoise(**NOISE), octaves=2, gain=0.5)
    want = bake.bake(mesh.vertices, mesh.faces, noise, 32, uvs=mesh.uvs, padding=3, device=device)
    params = {
        "noise": {**NOISE, "octaves": 2, "gain": 0.5},
        "resolution": 32,
        "padding": 3,
        "format": "exr",
    }
    r = post(client, "/v1/bake", data, "quad.obj", params)
    assert r.status_code == 200, r.text
    tex, _ = decode_image(r.content, "exr")
    np.testing.assert_array_equal(tex[:, :, 0], want.texture)
    assert want.texture[want.mask].std() > 0.1

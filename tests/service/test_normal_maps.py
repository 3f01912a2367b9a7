"""Normal maps and bump mapping over HTTP: /v1/bake's `normal_map` and `map`, /v1/render's
`bump`.

A baked normal map is read back the way a glTF viewer reads it (the GLB's own NORMAL,
TANGENT and TEXCOORD_0 interpolated at each texel centre, B = w (N x T)) and must be the
bumped normal normalize(n - s grad_s v) of the core's gradient output there, to the 8-bit
quantisation; a flipped green channel or handedness must not pass the same comparison.
A bumped render's normals are normalize(n - b grad_s v) at its hits.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from normal_map_helpers import (
    HERE,
    NOISE,
    angles,
    bumped_normals,
    decode_tangent_space,
    read_glb,
    read_glb_objects,
    sphere_obj,
    surface_samples,
)
from svc_helpers import assert_problem, decode_image

from service.answers import encoding
from warp_kernels import GaborNoise, analytic, interaction, raycast, shading
from warp_kernels.camera import Camera
from warp_kernels.mesh import RayMesh

STRENGTH = 0.03
RES = 64
# one 8-bit step per component of c = 2 rgb / 255 - 1, turned into an angle, with room
# for float32 arithmetic: sqrt(3) / 255 = 0.0068
QUANTISED = 0.012


def post(client, route, data, name, params, accept=None):
    headers = {"accept": accept} if accept else {}
    return client.post(
        route, files={"mesh": (name, data)}, data={"params": json.dumps(params)}, headers=headers
    )


def bake(client, params, mirrored=False, accept=None):
    r = post(client, "/v1/bake", sphere_obj(mirrored), "sphere.obj", params, accept)
    assert r.status_code == 200, r.text
    return r


@pytest.mark.parametrize("mirrored", [False, True], ids=["uvs", "mirrored-uvs"])
@pytest.mark.parametrize("mode", ["solid", "surface"])
def test_baked_normal_map_decodes_to_the_bumped_gradient(client, device, mode, mirrored):
    params = {
        "noise": NOISE,
        "mode": mode,
        "resolution": RES,
        "normal_map": {"strength": STRENGTH},
        "format": "glb",
    }
    r = bake(client, params, mirrored)
    assert "normal_map" in json.loads(r.headers["x-gabortex-timings"])
    glb = read_glb(r.content)
    # TANGENT: unit xyz, w = +-1, orthogonal to the normal; mirrored UVs left-handed
    t, n = glb["tangents"], glb["normals"]
    assert t is not None and t.shape == (len(glb["positions"]), 4)
    np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), 1.0, atol=1e-6)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    assert np.abs(np.sum(t[:, :3] * n, axis=1)).max() < 1e-5
    assert np.all(t[:, 3] == (-1.0 if mirrored else 1.0))
    # the material's normal texture: its own image, scale 1, R x R RGB
    info = glb["normal_info"]
    assert info is not None and info.scale == 1.0 and info.index != 0
    assert glb["normal_image"].shape == (RES, RES, 3)

    s = surface_samples(glb, RES)
    assert len(s["p"]) > 0.3 * RES * RES  # most of the atlas is checked
    want = bumped_normals(GaborNoise(**NOISE), mode, s, STRENGTH, device)
    tilt = angles(want, s["n"])
    assert np.median(tilt) > 0.1, "the strength gives the map relief worth checking"
    rgb = glb["normal_image"][s["rows"], s["cols"]]
    err = angles(decode_tangent_space(rgb, s["t"], s["w"], s["n"]), want)
    assert err.max() < QUANTISED, (err.max(), np.median(err))
    # the same comparison fails for a flipped green channel and for the other handedness
    flipped = rgb.copy()
    flipped[:, 1] = 255 - flipped[:, 1]
    assert np.median(angles(decode_tangent_space(flipped, s["t"], s["w"], s["n"]), want)) > 0.05
    assert np.median(angles(decode_tangent_space(rgb, s["t"], -s["w"], s["n"]), want)) > 0.05


@pytest.mark.parametrize("mode", ["solid", "surface"])
def test_normal_map_of_transformed_objects_in_an_atlas(client, device, mode):
    """Two objects with their own rotations and scales (the crate's is 2, 1, 0.5) share one
    atlas: each decodes, in its world frame, to the bumped gradient normals."""
    with open(os.path.join(HERE, "two_objects_shared.glb"), "rb") as f:
        data = f.read()
    params = {"noise": NOISE, "mode": mode, "resolution": 128, "normal_map": {"strength": 0.03}}
    r = post(client, "/v1/bake", data, "two.glb", {**params, "format": "glb"})
    assert r.status_code == 200, r.text
    objects, image = read_glb_objects(r.content)
    assert sorted(o["name"] for o in objects) == ["Ball", "Crate"]
    scales = [np.linalg.svd(o["matrix"][:3, :3], compute_uv=False) for o in objects]
    assert max(np.ptp(s) for s in scales) > 1.0  # a non-uniform scale is in the test
    for obj in objects:
        s = surface_samples(obj, 128)
        assert len(s["p"]) > 500
        want = bumped_normals(GaborNoise(**NOISE), mode, s, 0.03, device)
        assert np.median(angles(want, s["n"])) > 0.1
        got = decode_tangent_space(image[s["rows"], s["cols"]], s["t"], s["w"], s["n"])
        err = angles(got, want)
        assert err.max() < QUANTISED, (obj["name"], err.max())


def test_normal_map_answers_in_every_format(client, device):
    base = {"noise": NOISE, "resolution": RES, "normal_map": {"strength": STRENGTH}}
    glb = read_glb(bake(client, {**base, "format": "glb"}).content)
    png8, names = decode_image(bake(client, {**base, "map": "normal"}).content, "png")
    assert png8.dtype == np.uint8 and png8.shape == (RES, RES, 3) and names == ["R", "G", "B"]
    np.testing.assert_array_equal(png8, glb["normal_image"])
    png16, _ = decode_image(bake(client, {**base, "map": "normal", "bit_depth": 16}).content, "png")
    exr, names = decode_image(
        bake(client, {**base, "map": "normal", "format": "exr"}).content, "exr"
    )
    tif, _ = decode_image(bake(client, {**base, "map": "normal", "format": "tiff"}).content, "tiff")
    assert exr.dtype == np.float32 and exr.shape == (RES, RES, 3) and names == ["R", "G", "B"]
    np.testing.assert_array_equal(tif, exr)
    np.testing.assert_array_equal(png16, encoding.quantize(exr, 16))
    np.testing.assert_array_equal(png8, encoding.quantize(exr, 8))
    # the colours hold unit vectors, pointing out of the surface; flat where nothing reached
    c = 2.0 * exr.reshape(-1, 3).astype(np.float64) - 1.0
    np.testing.assert_allclose(np.linalg.norm(c, axis=1), 1.0, atol=1e-5)
    assert c[:, 2].min() > 0.0
    # the noise map is unchanged by asking for a normal map beside it
    plain = bake(client, {"noise": NOISE, "resolution": RES}).content
    assert bake(client, base).content == plain
    assert glb["color"].shape == (RES, RES, 3)
    np.testing.assert_array_equal(glb["color"][:, :, 0], decode_image(plain, "png")[0][:, :, 0])


def test_bakes_without_normal_map_have_no_tangents(client):
    glb = read_glb(bake(client, {"noise": NOISE, "resolution": 32, "format": "glb"}).content)
    assert glb["tangents"] is None and glb["normal_info"] is None
    assert len(glb["gltf"].images) == 1


@pytest.mark.parametrize(
    "params,field",
    [
        ({"normal_map": {"strength": 1.0e7}}, "normal_map.strength"),
        ({"normal_map": {"strength": "steep"}}, "normal_map.strength"),
        ({"normal_map": {"strength": True}}, "normal_map.strength"),
        ({"normal_map": {"strenght": 1.0}}, "normal_map.strenght"),
        ({"normal_map": 0.5}, "normal_map"),
        ({"map": "height"}, "map"),
        ({"map": "normal"}, "map"),
        ({"normal_map": {"strength": 0.1}, "noise": {"type": "perlin"}}, "normal_map"),
        ({"normal_map": {"strength": 0.1}, "noise": {"type": "wavelet"}}, "normal_map"),
    ],
)
def test_bad_normal_map_params(client, params, field):
    r = post(client, "/v1/bake", sphere_obj(), "s.obj", {"resolution": 16, **params})
    assert_problem(r, 422, field)


# -- renders ---------------------------------------------------------------------------------

CAMERA = {"position": [0.4, 0.9, 3.2], "look_at": [0.0, 0.0, 0.0], "width": 48, "height": 40}
BUMP = 0.03


def library_camera() -> Camera:
    return Camera(CAMERA["position"], CAMERA["look_at"], (0.0, 1.0, 0.0), 40.0, 48, 40)


def render_exr(client, **params) -> dict:
    body = {"noise": NOISE, "camera": CAMERA, "format": "exr", **params}
    r = post(client, "/v1/render", sphere_obj(), "s.obj", body)
    assert r.status_code == 200, r.text
    pixels, names = decode_image(r.content, "exr")
    assert sorted(names) == sorted(encoding.EXR_RENDER_CHANNELS)
    ch = {name: pixels[:, :, k].reshape(-1) for k, name in enumerate(names)}
    return {
        "color": np.stack([ch["R"], ch["G"], ch["B"]], axis=-1),
        "mask": ch["A"],
        "normal": np.stack([ch["N.x"], ch["N.y"], ch["N.z"]], axis=-1).astype(np.float64),
    }


def hit_context(device: str) -> dict:
    """The texture context of the render's pixel centres, from the library."""
    from service.bodies import meshes

    mesh = meshes.read_mesh(sphere_obj(), "obj", 10**7, 10**7)
    ray_mesh = RayMesh(mesh.vertices, mesh.faces, mesh.normals, mesh.uvs, device=device)
    return raycast.texture_context(ray_mesh, library_camera())


def expected_bumped(device: str, mode: str, bump: float):
    """(hit mask, normalize(n - b grad_s v) at the hits, n) from the core's gradient output,
    filtered with the render's footprints J = 0.5 [dp/dx, dp/dy] (uv: [duv/dx, duv/dy])."""
    ctx = hit_context(device)
    hit = ctx["mask"] == 1
    p, n = ctx["p"][hit].astype(np.float64), ctx["n"][hit].astype(np.float64)
    noise = GaborNoise(**NOISE)
    sub = {k: v[hit] for k, v in ctx.items()}
    if mode == "uv":
        fp = interaction.footprints(sub, "uv")
        g = noise.evaluate(sub["uv"], footprint=fp, mode="planar", device=device, output="gradient")
        dpdx, dpdy = sub["dpdx"].astype(np.float64), sub["dpdy"].astype(np.float64)
        rx = np.sum(g * sub["duvdx"], axis=1)
        ry = np.sum(g * sub["duvdy"], axis=1)
        a00, a01, a11 = (
            np.sum(x * y, axis=1) for x, y in ((dpdx, dpdx), (dpdx, dpdy), (dpdy, dpdy))
        )
        det = a00 * a11 - a01 * a01
        g_s = ((a11 * rx - a01 * ry)[:, None] * dpdx + (a00 * ry - a01 * rx)[:, None] * dpdy) / det[
            :, None
        ]
    elif mode == "solid":
        fp = interaction.footprints(sub, "solid")
        g = noise.evaluate(p, footprint=fp, mode="solid", device=device, output="gradient")
        g_s = g - np.sum(g * n, axis=1, keepdims=True) * n
    else:
        fp = interaction.footprints(sub, "surface")
        g = noise.evaluate(p, n, footprint=fp, mode="surface", device=device, output="gradient")
        frames = [analytic.tangent_frame(row) for row in n]
        g_s = g[:, :1] * np.array([f[0] for f in frames]) + g[:, 1:2] * np.array(
            [f[1] for f in frames]
        )
    want = n - bump * g_s
    return hit, want / np.linalg.norm(want, axis=1, keepdims=True), n


@pytest.mark.parametrize("mode", ["surface", "solid", "uv"])
def test_bumped_render_shades_the_bumped_normals(client, device, mode):
    plain = render_exr(client, mode=mode)
    bumped = render_exr(client, mode=mode, bump=BUMP)
    hit, want, n = expected_bumped(device, mode, BUMP)
    np.testing.assert_array_equal(bumped["mask"] > 0, hit)
    err = angles(bumped["normal"][hit], want)
    assert err.max() < 1e-3, err.max()
    tilt = angles(want, n)
    assert np.median(tilt) > 0.05
    # the colour changes where the normal does (and the light reaches either)
    light = np.array(shading.Light().direction)
    lit = (want @ light > 0.05) & (n @ light > 0.05)
    changed = np.abs(bumped["color"][hit] - plain["color"][hit]).max(axis=1) > 1e-4
    assert changed[lit & (tilt > 0.05)].mean() > 0.95
    assert changed.mean() > 0.5
    # the unbumped render's normals are the mesh's own
    assert angles(plain["normal"][hit], n).max() < 1e-5


def test_bump_zero_is_the_unbumped_render(client):
    body = {"noise": NOISE, "camera": CAMERA}
    plain = post(client, "/v1/render", sphere_obj(), "s.obj", body)
    zero = post(client, "/v1/render", sphere_obj(), "s.obj", {**body, "bump": 0.0})
    bumped = post(client, "/v1/render", sphere_obj(), "s.obj", {**body, "bump": BUMP})
    assert plain.status_code == zero.status_code == bumped.status_code == 200
    assert zero.content == plain.content
    assert bumped.content != plain.content


@pytest.mark.parametrize(
    "params,field",
    [
        ({"bump": 1.0e7}, "bump"),
        ({"bump": -1.0e7}, "bump"),
        ({"bump": "rough"}, "bump"),
        ({"bump": [0.1]}, "bump"),
        ({"bump": 0.1, "noise": {"type": "perlin"}}, "bump"),
    ],
)
def test_bad_bump(client, params, field):
    body = {"camera": {"width": 8, "height": 8}, **params}
    assert_problem(post(client, "/v1/render", sphere_obj(), "s.obj", body), 422, field)


def test_the_cost_probe_of_gradient_work_times_the_gradient_too():
    from service.work import cost

    calls = []

    class Recorder:
        filter = True

        def evaluate(self, points, normals=None, footprint=None, mode="solid", device=None, **kw):
            calls.append(kw.get("output", "value"))
            return np.zeros(len(points), dtype=np.float32)

    probe = cost.with_gradient(Recorder())
    assert probe.filter is True
    out = probe.evaluate(np.zeros((5, 3)), None, None, mode="solid", device="cpu")
    assert out.shape == (5,) and calls == ["gradient", "value"]

"""The client library against a real server: every endpoint, errors, 429 retries, jobs.

Values are compared with the core evaluated here (`warp_kernels.GaborNoise`, the same
CPU kernels the server runs), so a transport that loses precision or reorders fails.
"""

from __future__ import annotations

import asyncio
import io
import json

import gabortex_client as gc
import httpx
import numpy as np
import pytest
import trimesh
from client_helpers import (
    edge_footprints,
    grey,
    library_render,
    load_mesh,
    png_size,
    read_image,
    texture_values,
)

from warp_kernels import GaborNoise

NOISE = {"frequency": 5.0, "impulses": 8.0, "seed": 11}


@pytest.fixture(scope="module")
def gt(server_url):
    with gc.Client(server_url, timeout=120) as c:
        yield c


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "sphere.obj"
    trimesh.creation.icosphere(2, radius=1.0).export(path)
    return path


def test_points_over_json_and_npy_are_the_core_values(gt):
    rng = np.random.default_rng(3)
    p = rng.uniform(-1, 1, (1500, 3))
    want = GaborNoise(**NOISE).evaluate(p, device="cpu")
    np.testing.assert_array_equal(gt.points(p[:20], NOISE), want[:20])  # JSON
    np.testing.assert_array_equal(gt.points(p, gc.Noise(**NOISE)), want)  # .npy (>= 1024)
    np.testing.assert_array_equal(gt.points(p[:20], NOISE, transport="npy"), want[:20])
    fp = np.tile(0.05 * np.eye(3)[:, :2], (50, 1, 1))
    want_f = GaborNoise(**NOISE).evaluate(p[:50], footprint=fp, device="cpu")
    np.testing.assert_array_equal(gt.points(p[:50], NOISE, footprint=fp), want_f)
    n = np.tile([0.0, 0.0, 1.0], (50, 1))
    want_s = GaborNoise(**NOISE).evaluate(p[:50], normals=n, mode="surface", device="cpu")
    np.testing.assert_array_equal(gt.points(p[:50], NOISE, mode="surface", normals=n), want_s)
    # normals and footprints with the points as one structured .npy body
    fp = np.tile(0.05 * np.eye(3)[:, :2], (1500, 1, 1))
    want_sf = GaborNoise(**NOISE).evaluate(
        p, normals=n[[0] * 1500], footprint=fp, mode="surface", device="cpu"
    )
    got = gt.points(p, NOISE, mode="surface", normals=n[[0] * 1500], footprint=fp)
    np.testing.assert_array_equal(got, want_sf)
    q = rng.uniform(-1, 1, (30, 2))
    want_p = GaborNoise(**NOISE).evaluate(q, mode="planar", device="cpu")
    np.testing.assert_array_equal(gt.points(q, NOISE, mode="planar"), want_p)


def test_vertices_as_values_and_as_coloured_meshes(gt, sphere):
    mesh = trimesh.load(sphere, process=False)
    want = GaborNoise(**NOISE).evaluate(np.asarray(mesh.vertices), device="cpu")
    np.testing.assert_array_equal(gt.vertices(sphere, NOISE, mode="solid"), want)
    np.testing.assert_array_equal(gt.vertices(sphere.read_bytes(), NOISE, mode="solid"), want)
    ply = gt.vertices(mesh, NOISE, mode="solid", format="ply")  # a trimesh object in
    assert ply.media_type == "application/x-ply"
    back = trimesh.load(io.BytesIO(ply), file_type="ply", process=False)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-6)  # float32 in the file
    raw = back.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(raw["noise"], want)
    sigma = np.sqrt(GaborNoise(**NOISE).variance("solid"))
    np.testing.assert_array_equal(raw["red"], grey(want, sigma, 255))
    glb = gt.vertices(sphere, NOISE, format="glb", footprint="edges")
    assert glb.media_type == "model/gltf-binary"
    geom = list(trimesh.load(io.BytesIO(glb), file_type="glb", process=False).geometry.values())
    normals, footprint = edge_footprints(mesh)
    filtered = GaborNoise(**NOISE).evaluate(
        np.asarray(mesh.vertices),
        normals=normals,
        footprint=footprint,
        mode="surface",
        device="cpu",
    )
    # the GLB is over the OBJ's split vertices (its distinct v//vn corners, in order of
    # first use): each one's value is its file vertex's, found here by position
    glb_at = {tuple(v): k for k, v in enumerate(np.float32(geom[0].vertices))}
    order = [glb_at[tuple(v)] for v in np.float32(mesh.vertices)]
    got = geom[0].vertex_attributes["_NOISE"].ravel()[order]
    np.testing.assert_allclose(got, filtered, atol=2e-5)
    assert np.abs(filtered).max() < 0.9 * np.abs(want).max()  # the filter did something


def test_texture_sizes_and_formats(gt):
    """Every format decodes to the core's values at the texel centres (raw in EXR and TIFF,
    the documented grey map in PNG)."""
    noise = GaborNoise(**NOISE)
    sigma = np.sqrt(noise.variance("planar"))
    png = gt.texture(NOISE, width=40, height=24, tileable=True)
    assert png.media_type == "image/png" and png_size(png) == (40, 24)
    tiled = texture_values(GaborNoise(**NOISE, period=[1.0, 1.0]), 40, 24)
    np.testing.assert_array_equal(read_image(png, ".png")["Y"], grey(tiled, sigma, 255))
    want = texture_values(noise, 8, 4)
    png16 = gt.texture(NOISE, width=8, height=4, bit_depth=16)
    np.testing.assert_array_equal(read_image(png16, ".png")["Y"], grey(want, sigma, 65535))
    for fmt, suffix in (("exr", ".exr"), ("tiff", ".tif")):
        image = read_image(gt.texture(NOISE, width=8, height=4, format=fmt), suffix)
        np.testing.assert_array_equal(next(iter(image.values())), want)


def test_spectrum_grid_and_variance_are_the_analytic_ones(gt):
    noise = {**NOISE, "spectrum": "anisotropic", "direction": [1.0, 0.0, 0.0]}
    s = gt.spectrum(noise, size=17)
    core = GaborNoise(**noise)
    assert s.variance == pytest.approx(core.variance("planar"), rel=1e-12)
    assert s.variance_truncated == pytest.approx(core.variance("planar", truncated=True))
    assert s.gradient_variance == pytest.approx(core.gradient_variance("planar"), rel=1e-12)
    assert s.frequencies.shape == (17,) and s.power.shape == (17, 17)
    xx, yy = np.meshgrid(s.frequencies, s.frequencies)
    np.testing.assert_allclose(
        s.power, core.power_spectrum(np.column_stack([xx.ravel(), yy.ravel()])).reshape(17, 17)
    )
    img = gt.spectrum(noise, size=9, format="png")
    assert png_size(img.image) == (9, 9) and img.variance == s.variance


def test_info_health_and_ready(gt):
    info = gt.info()
    assert info["devices"] == ["cpu"] and info["limits"]["queue_depth"] == 1
    assert "gabor" in info["noise_types"]
    assert gt.health() == {"status": "ok"} and gt.ready() is True


def test_problems_arrive_as_gabortex_errors_naming_the_field(gt, sphere):
    with pytest.raises(gc.InvalidInputError) as info:
        gt.points([[0.0, 0.0, 0.0]], {"frequency": -1.0})
    e = info.value
    assert (e.status, e.title, e.field) == (422, "Invalid input", "noise.frequency")
    assert e.detail.startswith("noise.frequency")
    with pytest.raises(gc.InvalidInputError) as info:
        gt.points(np.zeros((3, 3)), NOISE, mode="surface")
    assert info.value.field == "normals"
    with pytest.raises(gc.UnsupportedMediaError) as info:
        gt.texture(format="bmp")
    assert (info.value.status, info.value.field) == (415, "format")
    with pytest.raises(gc.InvalidInputError) as info:
        gt.render(b"v 0 0 0\nv 1 0 0\n", mesh_format="obj")
    assert info.value.field == "mesh"
    with pytest.raises(gc.InvalidInputError) as info:
        gt.render(sphere, camera={"position": [0, 0, 3], "look_at": [0, 0, 3]})
    assert info.value.field == "camera.look_at"
    with pytest.raises(gc.NotFoundError) as info:
        gt.job("no-such-job")
    assert info.value.status == 404 and isinstance(info.value, gc.GabortexError)


def test_a_full_queue_answers_429_and_the_client_retries_through_it(held_server):
    """While the server's queue is full (both slots held), a request is refused with 429 +
    Retry-After; a patient client waits as told and gets its values once the slots are
    given back (they are given back when its first 429 arrives, before it retries)."""
    url = held_server.url
    point = np.array([[0.1, 0.2, 0.3]])
    want = GaborNoise(**NOISE).evaluate(point, device="cpu")
    with held_server.hold(2) as hold:
        # a 429 comes at once; a request wrongly admitted would wait on the held slots
        with gc.Client(url, retries=1, timeout=5) as once:
            with pytest.raises(gc.RateLimitedError) as info:
                once.points(point, NOISE)
        assert info.value.status == 429
        assert int(info.value.response.headers["retry-after"]) >= 1
        statuses, delays = [], []

        def on_response(response):
            statuses.append(response.status_code)
            if response.status_code == 429:
                hold.release()

        with gc.Client(url, retries=gc.Retry(attempts=8)) as patient:
            patient._http.event_hooks["response"] = [on_response]
            patient._sleep = delays.append  # the delay asked for, without waiting it out
            values = patient.points(point, NOISE)
    np.testing.assert_array_equal(values, want)
    assert statuses == [429, 200] and len(delays) == 1 and delays[0] >= 1.0


def test_a_large_render_becomes_a_job_followed_with_progress(gt, sphere):
    seen = []
    png = gt.render(sphere, NOISE, camera=gc.Camera(width=80, height=64), progress=seen.append)
    assert png_size(png) == (80, 64) and png.media_type == "image/png"
    fractions = [j.progress for j in seen]
    assert seen[0].state == "queued" and seen[-1].state == "done"
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    # 80 x 64 px in tiles of 1024 px: several steps, as many seen as the stream catches
    assert all(0.0 <= f <= 1.0 for f in fractions) and len(seen) >= 2
    assert seen[-1].done == seen[-1].total >= 5


def test_a_job_can_be_polled_streamed_fetched_and_cancelled(gt, sphere):
    job = gt.render(sphere, NOISE, camera={"width": 32, "height": 32}, as_job=True, wait=False)
    assert isinstance(job, gc.Job) and job.state in ("queued", "running", "done")
    seen = []
    png = gt.wait(job, events=False, progress=seen.append)
    assert png_size(png) == (32, 32) and seen[-1].succeeded
    with pytest.raises(gc.NotFoundError):  # fetching removed it
        gt.job(job)
    job = gt.render(sphere, NOISE, camera={"width": 64, "height": 32}, as_job=True, wait=False)
    events = list(gt.job_events(job))
    assert events[-1].event == "done" and events[-1].data["state"] == "done"
    assert all(e.event == "progress" for e in events[:-1])
    assert gt.job(job).state == "done"
    assert png_size(gt.job_result(job)) == (64, 32)


def test_a_queued_job_is_cancelled(held_server, sphere):
    """With the job lane's only thread held, a job waits for its turn: cancelling it
    answers `cancelled`, and the job is gone (also once the lane is free again)."""
    with gc.Client(held_server.url, timeout=120) as c, held_server.hold(1, lane=True):
        job = c.render(sphere, NOISE, camera={"width": 64, "height": 64}, as_job=True, wait=False)
        assert job.state == "queued"
        cancelled = c.cancel_job(job)
        assert cancelled.state == "cancelled"
        with pytest.raises(gc.NotFoundError):
            c.job(job)
    with gc.Client(held_server.url, timeout=120) as c, pytest.raises(gc.NotFoundError):
        c.job(job)


def test_renders_in_every_format_with_typed_colormap_and_light(gt, sphere):
    from PIL import Image

    cam = gc.Camera(width=24, height=16)
    # one colour at both stops, ambient light only: the sphere is flat red on blue
    png = gt.render(
        sphere,
        NOISE,
        camera=cam,
        colormap=gc.Colormap.of((-1, (1, 0, 0)), (1, (1, 0, 0))),
        light=gc.Light(intensity=0.0, ambient=1.0),
        background=(0, 0, 1),
    )
    assert png_size(png) == (24, 16) and json.loads(png.headers["x-gabortex-timings"])
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    assert tuple(rgb[8, 12]) == (255, 0, 0) and tuple(rgb[0, 0]) == (0, 0, 255)
    mesh = load_mesh(sphere)
    want = library_render(mesh, GaborNoise(**NOISE), 24, 16)
    exr = read_image(gt.render(sphere, NOISE, camera=cam, format="exr"), ".exr")
    np.testing.assert_allclose(exr["noise"], want.value, atol=1e-6)
    np.testing.assert_allclose(np.stack([exr[c] for c in "RGB"], -1), want.color, atol=1e-6)
    np.testing.assert_array_equal(exr["A"], want.mask)
    assert want.value[want.mask > 0].std() > 0.1
    jpeg = read_image(gt.render(sphere, NOISE, camera=cam, format="jpeg", quality=95), ".jpg")
    rgb = np.stack([jpeg[c] for c in "RGB"], -1).astype(float)
    # lossy, but the same picture: JPEG at quality 95 moves a pixel by a few levels
    assert np.abs(rgb - np.round(np.clip(want.color, 0, 1) * 255)).mean() < 4.0


def test_bakes_as_texture_and_as_glb(gt, sphere):
    """The EXR bake holds the core's texels, the PNG their grey map, the GLB's base colour
    the same grey in 8 bits (xatlas unwraps the sphere the same way each time)."""
    from warp_kernels import bake

    mesh = load_mesh(sphere)
    noise = GaborNoise(**NOISE)
    want = bake.bake(mesh.vertices, mesh.faces, noise, 32, device="cpu")
    seen = []
    exr = gt.bake(sphere, NOISE, resolution=32, format="exr", as_job=True, progress=seen.append)
    assert seen[-1].state == "done"
    np.testing.assert_array_equal(read_image(exr, ".exr")["Y"], want.texture)
    assert want.texture[want.mask].std() > 0.1
    sigma = np.sqrt(noise.variance("solid"))
    tex = gt.bake(sphere, NOISE, resolution=32)
    np.testing.assert_array_equal(read_image(tex, ".png")["Y"], grey(want.texture, sigma, 255))
    glb = gt.bake(trimesh.load(sphere), NOISE, resolution=32, glb=True)
    assert glb.media_type == "model/gltf-binary"
    scene = trimesh.load(io.BytesIO(glb), file_type="glb")
    assert len(scene.geometry) == 1
    image = np.asarray(list(scene.geometry.values())[0].visual.material.baseColorTexture)
    np.testing.assert_array_equal(image[:, :, 0], grey(want.texture, sigma, 255))


def test_the_async_client_speaks_to_the_same_server(server_url, sphere):
    p = np.random.default_rng(8).uniform(-1, 1, (2000, 3))
    want = GaborNoise(**NOISE).evaluate(p, device="cpu")

    async def go():
        async with gc.AsyncClient(server_url, timeout=120) as agt:
            values = await agt.points(p, NOISE)
            seen = []
            png = await agt.render(
                sphere, NOISE, camera=gc.Camera(width=72, height=72), progress=seen.append
            )
            spectrum = await agt.spectrum(NOISE, size=5)
            return values, png, seen, spectrum, await agt.info(), await agt.ready()

    values, png, seen, spectrum, info, ready = asyncio.run(go())
    np.testing.assert_array_equal(values, want)
    assert png_size(png) == (72, 72) and seen[-1].progress == 1.0 and len(seen) >= 2
    assert spectrum.power.shape == (5, 5) and info["devices"] == ["cpu"] and ready


def test_normal_map_bakes_and_bumped_renders(gt, sphere):
    """The normal map of map="normal" (EXR) is the GLB's normalTexture in 8 bits; a bump
    changes the render and bump 0 does not."""
    exr = gt.bake(sphere, NOISE, resolution=32, format="exr", normal_map=0.3, map="normal")
    ch = read_image(exr, ".exr")
    rgb = np.stack([ch["R"], ch["G"], ch["B"]], axis=-1).astype(np.float64)
    c = 2.0 * rgb - 1.0
    np.testing.assert_allclose(np.linalg.norm(c, axis=-1), 1.0, atol=1e-5)
    assert c[..., 2].min() > 0.0 and c[..., :2].std() > 0.02
    glb = gt.bake(sphere, NOISE, resolution=32, glb=True, normal_map={"strength": 0.3})
    scene = trimesh.load(io.BytesIO(glb), file_type="glb")
    material = list(scene.geometry.values())[0].visual.material
    normal = np.asarray(material.normalTexture.convert("RGB"))
    np.testing.assert_array_equal(normal, np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8))
    camera = {"width": 32, "height": 32}
    plain = gt.render(sphere, NOISE, camera=camera)
    assert gt.render(sphere, NOISE, camera=camera, bump=0.0) == plain
    assert gt.render(sphere, NOISE, camera=camera, bump=0.03) != plain


def test_a_stored_mesh_goes_where_a_mesh_goes(gt, sphere, server_url):
    stored = gt.store_mesh(sphere, ttl_s=120)
    assert isinstance(stored, gc.StoredMesh)
    assert (stored.format, stored.faces, stored.ttl_s) == ("obj", 320, 120.0)
    assert stored.id in [m.id for m in gt.stored_meshes()]
    camera = gc.Camera(width=48, height=32)
    assert gt.render(stored, NOISE, camera=camera) == gt.render(sphere, NOISE, camera=camera)
    assert gt.bake(stored, NOISE, resolution=32) == gt.bake(sphere, NOISE, resolution=32)
    np.testing.assert_array_equal(gt.vertices(stored, NOISE), gt.vertices(sphere, NOISE))
    assert gt.stored_mesh(stored.id).expires >= stored.expires  # each use renews it

    async def from_the_async_client():
        async with gc.AsyncClient(server_url, timeout=120) as agt:
            return await agt.render(stored, NOISE, camera=camera)

    assert asyncio.run(from_the_async_client()) == gt.render(sphere, NOISE, camera=camera)
    gt.delete_mesh(stored)
    with pytest.raises(gc.NotFoundError):
        gt.stored_mesh(stored)
    with pytest.raises(gc.InvalidInputError) as gone:
        gt.render(stored, NOISE, camera=camera)
    assert gone.value.field == "mesh_id"
    with pytest.raises(ValueError, match="mesh_format"):
        gt.render(stored, NOISE, mesh_format="ply")


def test_a_full_mesh_share_is_told_at_once_not_retried(tmp_path):
    calls = []

    def answer(request):
        calls.append(request)
        body = {"type": "https://gabortex.invalid/problems/meshes-full", "status": 429}
        return httpx.Response(
            429,
            json=body | {"title": "Too many requests", "detail": "this key holds 16"},
            headers={"retry-after": "3600", "content-type": "application/problem+json"},
        )

    with gc.Client("http://gt.test", transport=httpx.MockTransport(answer)) as c:
        with pytest.raises(gc.RateLimitedError):
            c.store_mesh(b"solid x\nendsolid x\n", mesh_format="stl")
    assert len(calls) == 1

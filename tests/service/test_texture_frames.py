"""Noise in time over HTTP: `time`, `loop`, `speed`, `drift`, `shutter` in noise requests,
animated textures (`frames`: zip, flipbook, WebP, APNG) and the 4xx of bad clocks."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from PIL import Image
from svc_helpers import app_client, assert_problem, rng_points
from test_render_bake import NOISE as MESH_NOISE
from test_render_bake import SMALL, post, sphere_ply
from test_texture import decode, texels

from warp_kernels import GaborNoise

NOISE = {"frequency": 6.0, "impulses": 8.0, "seed": 5, "speed": 2.0, "drift": [0.3, -0.1, 0.0]}
CORE = {k: v for k, v in NOISE.items()}
EXTENT = [0.0, 0.0, 1.0, 0.5]


def core_frame(device, width, height, time, loop=1.0, shutter=0.0):
    pts, fp = texels(width, height, EXTENT)
    noise = GaborNoise(**CORE)
    v = noise.evaluate(
        pts, footprint=fp, mode="planar", device=device, time=time, loop=loop, shutter=shutter
    )
    return v.reshape(height, width)


def texture(client, **body):
    return client.post("/v1/texture", json={"extent": EXTENT, **body})


def test_points_take_a_time(client, device):
    p = rng_points(300)
    clock = {"time": 0.35, "loop": 2.0, "shutter": 0.25}
    r = client.post("/v1/noise/points", json={"noise": {**NOISE, **clock}, "points": p.tolist()})
    assert r.status_code == 200, r.text
    got = np.asarray(r.json()["values"], dtype=np.float32)
    want = GaborNoise(**CORE).evaluate(p, device=device, **clock)
    np.testing.assert_array_equal(got, want)
    # t = 0 is the still noise, bit for bit
    r = client.post(
        "/v1/noise/points", json={"noise": {**NOISE, "time": 0.0}, "points": p.tolist()}
    )
    still = GaborNoise(frequency=6.0, impulses=8.0, seed=5).evaluate(p, device=device)
    np.testing.assert_array_equal(np.asarray(r.json()["values"], dtype=np.float32), still)


def test_frames_zip_holds_each_frame_of_the_loop(client, device):
    w, h, frames = 20, 10, 4
    clock = {"time": 0.1, "loop": 2.0, "shutter": 0.2}
    r = texture(client, noise={**NOISE, **clock}, width=w, height=h, format="exr", frames=frames)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/zip"
    z = zipfile.ZipFile(io.BytesIO(r.content))
    about = json.loads(z.read("texture.json"))
    assert about["loop"] == 2.0 and about["width"] == w and about["height"] == h
    times = [f["time"] for f in about["frames"]]
    assert times == pytest.approx([0.1 + f * 2.0 / frames for f in range(frames)])
    for f, entry in enumerate(about["frames"]):
        assert entry["file"] == f"texture.f{f:04d}.exr"
        img = decode(z.read(entry["file"]), "exr")
        want = core_frame(device, w, h, times[f], loop=2.0, shutter=0.2)
        np.testing.assert_array_equal(img, want)
    # the frames differ: the noise boils
    first = decode(z.read("texture.f0000.exr"), "exr")
    second = decode(z.read("texture.f0001.exr"), "exr")
    assert np.abs(first - second).max() > 0.1 * np.abs(first).max()


def test_flipbook_tiles_the_frames_from_the_top_left(client, device):
    w, h, frames = 12, 6, 5
    r = texture(
        client, noise=NOISE, width=w, height=h, format="exr", frames=frames, animation="flipbook"
    )
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/x-exr"
    rows, cols = int(r.headers["flipbook-rows"]), int(r.headers["flipbook-columns"])
    assert (rows, cols, int(r.headers["flipbook-frames"])) == (2, 3, frames)
    atlas = decode(r.content, "exr")
    assert atlas.shape == (rows * h, cols * w)
    for f in range(frames):
        i, j = divmod(f, cols)
        cell = atlas[i * h : (i + 1) * h, j * w : (j + 1) * w]
        np.testing.assert_array_equal(cell, core_frame(device, w, h, f / frames))
    assert not atlas[h:, 2 * w :].any()  # the cell past the last frame is empty
    # a PNG flipbook holds the grey map of every frame: the first cell is the still frame
    r = texture(client, noise=NOISE, width=w, height=h, frames=frames, animation="flipbook")
    png = decode(r.content, "png")
    one = texture(client, noise={**NOISE, "time": 0.0}, width=w, height=h)
    np.testing.assert_array_equal(png[:h, :w], decode(one.content, "png"))


@pytest.mark.parametrize("kind,media", [("webp", "image/webp"), ("apng", "image/apng")])
def test_previews_play_the_loop(client, kind, media):
    w, h, frames = 16, 8, 6
    noise = {**NOISE, "loop": 1.2}
    r = texture(client, noise=noise, width=w, height=h, frames=frames, animation=kind)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == media
    im = Image.open(io.BytesIO(r.content))
    assert im.is_animated and im.n_frames == frames
    assert im.info.get("loop", 0) == 0
    im.seek(1)
    im.load()
    assert im.info["duration"] == pytest.approx(1200 / frames, abs=1)
    # lossless: each frame is the still texture PNG of its time
    for f in (0, 3):
        im = Image.open(io.BytesIO(r.content))  # (APNG seeks forward only)
        im.seek(f)
        one = texture(client, noise={**noise, "time": f * 1.2 / frames}, width=w, height=h)
        want = decode(one.content, "png")
        np.testing.assert_array_equal(np.asarray(im.convert("L")), want)


def test_a_render_and_a_bake_take_a_time(client):
    data = sphere_ply()
    moving = {**MESH_NOISE, "speed": 3.0}
    still = post(client, "/v1/render", data, "ball.ply", {"noise": MESH_NOISE, "camera": SMALL})
    at0 = post(
        client, "/v1/render", data, "ball.ply", {"noise": {**moving, "time": 0.0}, "camera": SMALL}
    )
    later = post(
        client, "/v1/render", data, "ball.ply", {"noise": {**moving, "time": 0.3}, "camera": SMALL}
    )
    assert still.status_code == at0.status_code == later.status_code == 200, later.text
    assert at0.content == still.content
    assert later.content != still.content
    params = {"noise": {**moving, "time": 0.3}, "resolution": 32}
    bake = post(client, "/v1/bake", data, "ball.ply", params)
    assert bake.status_code == 200, bake.text
    params0 = {"noise": {**moving, "time": 0.0}, "resolution": 32}
    assert post(client, "/v1/bake", data, "ball.ply", params0).content != bake.content


@pytest.mark.parametrize(
    "body,field",
    [
        ({"noise": {**NOISE, "time": 0.5, "loop": 0.0}}, "noise.loop"),
        ({"noise": {**NOISE, "time": 0.5, "loop": -2.0}}, "noise.loop"),
        ({"noise": {**NOISE, "time": 0.5, "loop": 1.0, "shutter": 1.5}}, "noise.shutter"),
        ({"noise": {**NOISE, "shutter": 0.5}}, "noise.shutter"),
        ({"noise": {**NOISE, "speed": -1.0}}, "noise.speed"),
        ({"noise": {**NOISE, "speed": 1000.0}}, "noise.speed"),
        ({"noise": {**NOISE, "drift": [1.0, 2.0]}}, "noise.drift"),
        ({"noise": {"type": "perlin", "time": 0.5}}, "noise.time"),
        ({"noise": {"type": "perlin", "speed": 1.0}}, "noise.speed"),
        ({"noise": NOISE, "frames": 0}, "frames"),
        ({"noise": NOISE, "frames": 100_000}, "frames"),
        ({"noise": NOISE, "frames": 4, "mipmaps": True}, "mipmaps"),
        ({"noise": NOISE, "animation": "zip"}, "animation"),
        ({"noise": NOISE, "frames": 4, "animation": "webp", "format": "exr"}, "animation"),
        ({"noise": NOISE, "frames": 4, "animation": "gif"}, "animation"),
    ],
)
def test_bad_animations_name_their_field(client, body, field):
    assert_problem(texture(client, width=8, height=8, **body), 422, field)


def test_bad_clocks_in_points_name_their_field(client):
    p = rng_points(4).tolist()
    bad = {**NOISE, "time": 1.0, "loop": 0.5, "shutter": 0.75}
    assert_problem(
        client.post("/v1/noise/points", json={"noise": bad, "points": p}), 422, "noise.shutter"
    )


def test_frames_count_in_the_pixel_limit_and_the_budget():
    with app_client(max_image_pixels=1000) as c:
        assert texture(c, noise=NOISE, width=16, height=16, frames=3).status_code == 200
        r = texture(c, noise=NOISE, width=16, height=16, frames=4)
        assert_problem(r, 413, "frames")
    with app_client(work_budget_s=0.05, max_image_pixels=1 << 26) as c:
        body = {"noise": {**NOISE, "impulses": 64.0}, "width": 512, "height": 512, "frames": 64}
        assert_problem(texture(c, **body), 413, "frames")

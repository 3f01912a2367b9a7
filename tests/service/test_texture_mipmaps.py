"""POST /v1/texture with `mipmaps`: every level evaluated by the noise with its own texel
footprint, in the files texture systems read (tiled MIP-mapped EXR and TIFF, a zip of PNGs).
"""

from __future__ import annotations

import io
import json
import math
import zipfile

import numpy as np
import OpenImageIO as oiio
import pytest
from svc_helpers import app_client, assert_problem, mip_levels
from test_texture import texels

from warp_kernels import GaborNoise, PerlinNoise, WaveletNoise

NOISES = {
    "gabor": ({"type": "gabor", "frequency": 6.0, "impulses": 8.0, "seed": 5}, GaborNoise),
    "perlin": ({"type": "perlin", "frequency": 6.0, "seed": 5}, PerlinNoise),
    "wavelet": ({"type": "wavelet", "frequency": 6.0, "seed": 5}, WaveletNoise),
}
EXTENT = [-0.5, 0.25, 1.5, 1.25]


def core(body: dict):
    """The core noise object a request's `noise` builds (type aside)."""
    params = {k: v for k, v in body.items() if k != "type"}
    return NOISES[body["type"]][1](**params)


def want_sizes(width: int, height: int) -> list[tuple[int, int]]:
    sizes = [(width, height)]
    for _ in range(int(math.log2(max(width, height)))):
        w, h = sizes[-1]
        sizes.append((max(1, w // 2), max(1, h // 2)))
    return sizes


@pytest.mark.parametrize("kind", NOISES)
@pytest.mark.parametrize("fmt", ["exr", "tiff"])
def test_every_level_is_the_noise_filtered_with_its_own_texel(client, device, kind, fmt):
    """A 24 x 12 chain has levels 24x12, 12x6, 6x3, 3x1, 1x1 (halved, rounded down, at
    least 1); level L's texels are the core noise at that level's texel centres with that
    level's footprint, the same values a plain texture of that size holds."""
    body, _ = NOISES[kind]
    r = client.post(
        "/v1/texture",
        json={
            "noise": body,
            "width": 24,
            "height": 12,
            "extent": EXTENT,
            "format": fmt,
            "mipmaps": True,
        },
    )
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == {"exr": "image/x-exr", "tiff": "image/tiff"}[fmt]
    levels, specs = mip_levels(r.content, {"exr": "exr", "tiff": "tif"}[fmt])
    assert [(s.width, s.height) for s in specs] == want_sizes(24, 12)
    noise = core(body)
    for (w, h), level, spec in zip(want_sizes(24, 12), levels, specs, strict=True):
        assert spec.tile_width == 64 and spec.get_string_attribute("wrapmodes") == "black,black"
        pts, fp = texels(w, h, EXTENT)
        want = noise.evaluate(pts, footprint=fp, mode="planar", device=device)
        np.testing.assert_array_equal(level[:, :, 0].ravel(), want, err_msg=f"{w}x{h}")
    # coarse levels are filtered, not sampled: the 1x1 level is nearly the mean, 0
    assert abs(float(levels[-1][0, 0, 0])) < 0.2 * float(np.std(levels[0]))


def monte_carlo(noise, points, Js, samples, rng):
    """Means of unfiltered values at p + J z, z ~ N(0, I): the texel's Gaussian filter
    applied by sampling, and each mean's standard error from its own samples."""
    z = rng.normal(size=(len(points), samples, 2))
    pts = (points[:, None, :] + np.einsum("nij,nsj->nsi", Js, z)).reshape(-1, 2)
    v = noise.evaluate(pts, mode="planar", device="cpu").astype(np.float64)
    v = v.reshape(len(points), samples)
    return v.mean(axis=1), v.std(axis=1) / math.sqrt(samples)


def test_gabor_levels_match_monte_carlo_filtered_references(client):
    """Gabor noise's levels against the Monte-Carlo average of the unfiltered noise over
    each texel's Gaussian (1-sigma half that level's texel): within 5 standard errors (and
    the truncation) at every texel of every level but the finest's sampled ones. Some
    texel's reference must stand > 10 errors from 0, or the test could not tell a chain of
    zeros from the right one."""
    body = {"type": "gabor", "frequency": 2.0, "impulses": 16.0, "truncation": 1e-3, "seed": 3}
    extent = [0.0, 0.0, 2.0, 2.0]
    r = client.post(
        "/v1/texture",
        json={
            "noise": body,
            "width": 16,
            "height": 16,
            "extent": extent,
            "format": "exr",
            "mipmaps": True,
        },
    )
    assert r.status_code == 200, r.text
    levels, _ = mip_levels(r.content, "exr")
    noise = core(body)
    rng = np.random.default_rng(8)
    far = 0.0
    for level in levels:
        h, w = level.shape[:2]
        pts, fp = texels(w, h, extent)
        pick = rng.choice(len(pts), size=min(len(pts), 6), replace=False)
        mean, err = monte_carlo(noise, pts[pick], fp[pick], 20_000, rng)
        got = level[:, :, 0].ravel()[pick]
        tolerance = 5.0 * err + 2.0 * noise.truncation
        assert np.all(np.abs(got - mean) < tolerance), (w, got, mean, err)
        far = max(far, float(np.max(np.abs(mean) / err)))
    assert far > 10.0


def test_texture_systems_read_the_chain(client, tmp_path):
    """OpenImageIO's TextureSystem (what OSL-based renderers sample through) takes the
    file for one MIP-mapped texture: with closest lookups on one level, a derivative of one
    level-L texel returns level L's texel at that point."""
    body, _ = NOISES["gabor"]
    r = client.post(
        "/v1/texture",
        json={"noise": body, "width": 32, "height": 32, "format": "exr", "mipmaps": True},
    )
    path = tmp_path / "noise.exr"
    path.write_bytes(r.content)
    levels, _ = mip_levels(r.content, "exr")
    ts = oiio.TextureSystem()
    opt = oiio.TextureOpt()
    opt.mipmode = oiio.MipMode.OneLevel
    opt.interpmode = oiio.InterpMode.Closest
    try:
        for level in (0, 2, 4):
            size = 32 >> level
            i, j = size // 3, size // 2
            s, t = (i + 0.5) / size, (j + 0.5) / size
            d = 1.0 / size
            got = ts.texture(str(path), opt, s, t, d, 0.0, 0.0, d, 1)[0]
            assert got == pytest.approx(float(levels[level][j, i, 0]), abs=1e-6), level
    finally:
        oiio.TextureSystem.destroy(ts)


def test_png_chain_is_a_zip_of_plain_textures(client):
    """mipmaps with PNG: a zip of texture.mip<L>.png, each byte for byte the plain texture
    of that level's size (same texels, footprint and grey map), and texture.json."""
    body = {
        "noise": NOISES["perlin"][0],
        "width": 20,
        "height": 8,
        "extent": EXTENT,
        "bit_depth": 16,
    }
    r = client.post("/v1/texture", json={**body, "mipmaps": True})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/zip"
    z = zipfile.ZipFile(io.BytesIO(r.content))
    sizes = want_sizes(20, 8)
    names = [f"texture.mip{i}.png" for i in range(len(sizes))]
    assert sorted(z.namelist()) == sorted([*names, "texture.json"])
    manifest = json.loads(z.read("texture.json"))
    assert [(e["width"], e["height"], e["file"]) for e in manifest["levels"]] == [
        (w, h, n) for (w, h), n in zip(sizes, names, strict=True)
    ]
    for (w, h), name in zip(sizes, names, strict=True):
        plain = client.post("/v1/texture", json={**body, "width": w, "height": h})
        assert z.read(name) == plain.content, name


@pytest.mark.parametrize("kind", ["gabor", "perlin", "wavelet"])
def test_tileable_chain_tiles_at_every_level(client, device, kind):
    """With tileable every level repeats with the extent (the neighbouring tiles' texels
    hold the same values) and the file says its wrap mode is periodic."""
    body, _ = NOISES[kind]
    extent = [0.0, 0.0, 1.0, 1.0]
    r = client.post(
        "/v1/texture",
        json={
            "noise": body,
            "width": 16,
            "height": 8,
            "extent": extent,
            "format": "exr",
            "mipmaps": True,
            "tileable": True,
        },
    )
    assert r.status_code == 200, r.text
    levels, specs = mip_levels(r.content, "exr")
    noise = core({**body, "period": (1.0, 1.0)})
    for level, spec in zip(levels, specs, strict=True):
        assert spec.get_string_attribute("wrapmodes") == "periodic,periodic"
        h, w = level.shape[:2]
        pts, fp = texels(w, h, extent)
        for shift in ((1.0, 0.0), (0.0, -1.0)):
            moved = noise.evaluate(pts + shift, footprint=fp, mode="planar", device=device)
            np.testing.assert_allclose(moved, level[:, :, 0].ravel(), atol=1e-5)


def test_every_level_counts_in_the_pixel_limit():
    """The base level within the limit but the chain (4/3 of it) past it: a 413 naming
    mipmaps; the base past it names width, as without mipmaps."""
    with app_client(max_image_pixels=100) as c:
        r = c.post("/v1/texture", json={"width": 10, "height": 10, "mipmaps": True})
        assert_problem(r, 413, "mipmaps")
        r = c.post("/v1/texture", json={"width": 11, "height": 10, "mipmaps": True})
        assert_problem(r, 413, "width")
        r = c.post("/v1/texture", json={"width": 8, "height": 8, "mipmaps": True})
        assert r.status_code == 200, r.text

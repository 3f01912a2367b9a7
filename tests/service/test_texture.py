"""POST /v1/texture: filtered planar images, the documented PNG map, tileability, errors."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import OpenImageIO as oiio
import pytest
from svc_helpers import app_client, assert_problem

from warp_kernels import GaborNoise, WaveletNoise

NOISE = {"frequency": 6.0, "impulses": 8.0, "seed": 5}


def decode(data: bytes, ext: str) -> np.ndarray:
    """Image bytes -> (H, W) array in the file's own pixel type."""
    fd, path = tempfile.mkstemp(suffix="." + ext)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    try:
        inp = oiio.ImageInput.open(path)
        spec = inp.spec()
        pixels = inp.read_image(spec.format)
        inp.close()
        assert spec.nchannels == 1
        return pixels[:, :, 0]
    finally:
        os.remove(path)


def texels(width, height, extent):
    """Texel centres (H*W, 2), row-major from the top, and their footprints."""
    u0, v0, u1, v1 = extent
    du, dv = (u1 - u0) / width, (v1 - v0) / height
    v, u = np.meshgrid(
        v0 + (np.arange(height) + 0.5) * dv, u0 + (np.arange(width) + 0.5) * du, indexing="ij"
    )
    pts = np.column_stack([u.ravel(), v.ravel()])
    fp = np.tile(np.diag([0.5 * du, 0.5 * dv]), (len(pts), 1, 1))
    return pts, fp


def render(client, **body):
    r = client.post("/v1/texture", json={"noise": NOISE, **body})
    assert r.status_code == 200, r.text
    return r


def test_exr_and_tiff_hold_the_filtered_core_values(client, device):
    ext = [-0.5, 0.25, 1.5, 1.25]
    pts, fp = texels(24, 12, ext)
    want = GaborNoise(**NOISE).evaluate(pts, footprint=fp, mode="planar", device=device)
    for fmt, ctype in (("exr", "image/x-exr"), ("tiff", "image/tiff")):
        r = render(client, width=24, height=12, extent=ext, format=fmt)
        assert r.headers["content-type"] == ctype
        img = decode(r.content, fmt)
        assert img.dtype == np.float32 and img.shape == (12, 24)
        np.testing.assert_array_equal(img.ravel(), want)
    unfiltered = GaborNoise(**NOISE).evaluate(pts, mode="planar", device=device)
    r = render(
        client, width=24, height=12, extent=ext, format="exr", noise={**NOISE, "filter": False}
    )
    np.testing.assert_array_equal(decode(r.content, "exr").ravel(), unfiltered)


@pytest.mark.parametrize(("bits", "dtype", "top"), [(8, np.uint8, 255), (16, np.uint16, 65535)])
def test_png_uses_the_documented_map(client, device, bits, dtype, top):
    pts, fp = texels(16, 16, [0, 0, 1, 1])
    g = GaborNoise(**NOISE)
    values = g.evaluate(pts, footprint=fp, mode="planar", device=device).astype(np.float64)
    sigma = np.sqrt(g.variance("planar"))
    want = np.clip(0.5 + values / (6 * sigma), 0, 1) * top
    r = render(client, width=16, height=16, format="png", bit_depth=bits)
    assert r.headers["content-type"] == "image/png"
    img = decode(r.content, "png")
    assert img.dtype == dtype
    assert np.abs(img.ravel().astype(np.float64) - want).max() <= 0.5 + 1e-6
    assert img.std() > 0.02 * top


def test_png_of_an_octave_sum_uses_the_sums_sigma(client, device):
    """The grey map's sigma of an octave sum: sigma^2 = sum_k gain^(2k) Var_k (octave k at
    lacunarity^k the frequency, its own variance), computed here from the layers."""
    from warp_kernels import Fractal

    pts, fp = texels(16, 16, [0, 0, 1, 1])
    fractal = Fractal(GaborNoise(**NOISE), octaves=3, gain=0.7)
    values = fractal.evaluate(pts, footprint=fp, mode="planar", device=device)
    var = sum(0.49**k * layer.variance("planar") for k, layer in enumerate(fractal.layers))
    want = np.clip(0.5 + values.astype(np.float64) / (6 * np.sqrt(var)), 0, 1) * 65535
    noise = {**NOISE, "octaves": 3, "gain": 0.7}
    r = render(client, width=16, height=16, format="png", bit_depth=16, noise=noise)
    img = decode(r.content, "png")
    assert np.abs(img.ravel().astype(np.float64) - want).max() <= 0.5 + 1e-6
    assert var > 1.2 * fractal.layers[0].variance("planar")


def test_tileable_repeats_with_the_extent(client, device):
    ext = [0.5, 0.25, 1.5, 1.75]  # period (1, 1.5)
    r = render(client, width=20, height=30, extent=ext, format="exr", tileable=True)
    img = decode(r.content, "exr")
    g = GaborNoise(**NOISE, period=(1.0, 1.5))
    pts, fp = texels(20, 30, ext)
    np.testing.assert_array_equal(
        img.ravel(), g.evaluate(pts, footprint=fp, mode="planar", device=device)
    )
    for shift in ((1.0, 0.0), (0.0, -1.5), (-2.0, 3.0)):  # the neighbouring tiles
        moved = g.evaluate(pts + shift, footprint=fp, mode="planar", device=device)
        np.testing.assert_allclose(moved, img.ravel(), atol=1e-5)
    plain = decode(render(client, width=20, height=30, extent=ext, format="exr").content, "exr")
    shifted = GaborNoise(**NOISE).evaluate(pts + (1.0, 0.0), footprint=fp, mode="planar")
    assert np.abs(shifted - plain.ravel()).max() > 0.1  # without tileable it does not repeat


def test_wavelet_texture_png_uses_its_variance(client, device):
    noise = {"type": "wavelet", "frequency": 8.0, "seed": 2}
    r = render(client, noise=noise, width=16, height=8, format="png", bit_depth=16)
    pts, fp = texels(16, 8, [0, 0, 1, 1])
    w = WaveletNoise(frequency=8.0, seed=2)
    values = w.evaluate(pts, footprint=fp, mode="planar", device=device).astype(np.float64)
    want = np.clip(0.5 + values / (6 * np.sqrt(w.variance("planar"))), 0, 1) * 65535
    assert np.abs(decode(r.content, "png").ravel() - want).max() <= 0.5 + 1e-6


def test_tileable_octaves_and_scale_transform_repeat(client):
    noise = {
        **NOISE,
        "octaves": 3,
        "lacunarity": 1.7,
        "gain": 0.5,
        "transform": {"scale": [2.0, 3.0, 1.0], "offset": [0.3, 0.1, 0.0]},
    }
    a = decode(
        render(
            client,
            noise=noise,
            width=16,
            height=16,
            extent=[0, 0, 1, 1],
            format="exr",
            tileable=True,
        ).content,
        "exr",
    )
    b = decode(
        render(
            client,
            noise=noise,
            width=16,
            height=16,
            extent=[1, -1, 2, 0],
            format="exr",
            tileable=True,
        ).content,
        "exr",
    )
    np.testing.assert_allclose(a, b, atol=1e-5)
    assert a.std() > 0.05


def test_texture_errors():
    with app_client(max_image_pixels=100) as c:
        r = c.post("/v1/texture", json={"width": 11, "height": 10})
        assert_problem(r, 413, "width")
        r = c.post("/v1/texture", json={"width": 4, "height": 4, "format": "bmp"})
        assert_problem(r, 415, "format")
        r = c.post("/v1/texture", json={"extent": [1, 0, 0, 1], "width": 4, "height": 4})
        assert_problem(r, 422, "extent")
        r = c.post("/v1/texture", json={"width": 4, "height": 4, "bit_depth": 12})
        assert_problem(r, 422, "bit_depth")
        r = c.post("/v1/texture", json={"width": 0, "height": 4})
        assert_problem(r, 422, "width")
        r = c.post(
            "/v1/texture",
            json={"width": 4, "height": 4, "tileable": True, "noise": {"period": 2.0}},
        )
        assert_problem(r, 422, "noise.period")
        rot = [[0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0, 0, 1, 0], [0, 0, 0, 1]]
        r = c.post(
            "/v1/texture",
            json={
                "width": 4,
                "height": 4,
                "tileable": True,
                "noise": {"transform": {"matrix": rot}},
            },
        )
        assert_problem(r, 422, "noise.transform")
        r = c.post(
            "/v1/texture",
            json={
                "width": 4,
                "height": 4,
                "tileable": True,
                "noise": {"type": "perlin", "octaves": 2, "lacunarity": 2.5},
            },
        )
        assert_problem(r, 422, "noise.lacunarity")
        r = c.post("/v1/texture", json=[1, 2])
        assert_problem(r, 422, "body")
        r = c.post("/v1/texture", content=b"width=4", headers={"content-type": "text/plain"})
        assert_problem(r, 415, "content-type")
        r = c.post("/v1/texture", json={"width": 10, "height": 10, "format": "tiff"})
        assert r.status_code == 200

"""POST /v1/texture and /v1/spectrum: images decoded with OpenImageIO, values checked."""

from __future__ import annotations

import json

import numpy as np
import pytest
from it_helpers import NOISE, NPY, assert_problem, decode_image, from_npy, npy

W, H = 48, 32
EXTENT = [0.25, -0.5, 1.75, 0.5]


def texture(client, **fields):
    body = {"noise": NOISE, "width": W, "height": H, "extent": EXTENT, **fields}
    return client.post("/v1/texture", json=body)


def planar_sigma(client, noise=NOISE) -> float:
    r = client.post("/v1/spectrum", json={"noise": noise, "mode": "planar", "size": 3})
    assert r.status_code == 200, r.text
    return float(np.sqrt(r.json()["variance"]))


@pytest.fixture(scope="module")
def exr(client):
    r = texture(client, format="exr")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/x-exr"
    name, spec, pixels = decode_image(r.content, ".exr")
    assert name == "openexr" and (spec.width, spec.height, spec.nchannels) == (W, H, 1)
    assert str(spec.format) in ("float", "half")
    return pixels[:, :, 0]


def test_exr_texels_equal_filtered_point_values(client, exr):
    """Texel (i, j) is the noise at its centre, filtered with J = diag(du/2, dv/2)."""
    u0, v0, u1, v1 = EXTENT
    du, dv = (u1 - u0) / W, (v1 - v0) / H
    j, i = np.divmod(np.arange(W * H), W)
    points = np.column_stack([u0 + (i + 0.5) * du, v0 + (j + 0.5) * dv])
    footprint = np.tile(np.diag([0.5 * du, 0.5 * dv]), (W * H, 1, 1))
    files = {
        "params": (None, json.dumps({"noise": NOISE, "mode": "planar"}), "application/json"),
        "points": ("p.npy", npy(points), NPY),
        "footprint": ("f.npy", npy(footprint), NPY),
    }
    r = client.post("/v1/noise/points", files=files, headers={"accept": NPY})
    assert r.status_code == 200, r.text
    want = from_npy(r.content).reshape(H, W)
    np.testing.assert_allclose(exr, want, rtol=1e-5, atol=1e-6 * np.abs(want).max())
    assert exr.std() > 0


def test_tiff_holds_the_same_raw_values(client, exr):
    r = texture(client, format="tiff")
    assert r.status_code == 200 and r.headers["content-type"] == "image/tiff"
    name, spec, pixels = decode_image(r.content, ".tif")
    assert name == "tiff" and str(spec.format) == "float" and spec.nchannels == 1
    np.testing.assert_array_equal(pixels[:, :, 0], exr)


@pytest.mark.parametrize(("bits", "fmt"), [(8, "uint8"), (16, "uint16")])
def test_png_is_the_grey_map_of_the_values(client, exr, bits, fmt):
    r = texture(client, format="png", bit_depth=bits)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    name, spec, pixels = decode_image(r.content, ".png")
    assert name == "png" and str(spec.format) == fmt
    assert (spec.width, spec.height, spec.nchannels) == (W, H, 1)
    want = np.clip(0.5 + exr / (6.0 * planar_sigma(client)), 0.0, 1.0)
    top = 2**bits - 1
    assert np.abs(pixels[:, :, 0] - want).max() <= 0.5 / top + 1e-6


def test_tileable_texture_repeats_across_its_extent(client):
    a = texture(client, format="exr", tileable=True, extent=[0.0, 0.0, 1.0, 1.0])
    b = texture(client, format="exr", tileable=True, extent=[1.0, -1.0, 2.0, 0.0])
    c = texture(client, format="exr", tileable=False, extent=[1.0, -1.0, 2.0, 0.0])
    pa, pb, pc = (decode_image(r.content, ".exr")[2][:, :, 0] for r in (a, b, c))
    np.testing.assert_allclose(pb, pa, atol=1e-4 * pa.std())
    assert not np.allclose(pc, pa, atol=0.1 * pa.std())


def test_texture_errors(client, info):
    assert_problem(texture(client, extent=[1.0, 0.0, 0.0, 1.0]), 422)
    assert_problem(texture(client, format="gif"), 415, "format")
    assert_problem(texture(client, bit_depth=12), 422, "bit_depth")
    assert_problem(texture(client, width=0), 422, "width")
    assert_problem(texture(client, noise={"frequency": "high"}), 422, "noise.frequency")
    assert_problem(texture(client, tileable=True, noise={**NOISE, "period": 2.0}), 422)
    side = int(np.sqrt(info["limits"]["max_image_pixels"])) + 1
    assert_problem(texture(client, width=side, height=side), 413, "width")


def test_spectrum_json_is_a_symmetric_ring(client):
    size = 41
    r = client.post("/v1/spectrum", json={"noise": NOISE, "mode": "planar", "size": size})
    assert r.status_code == 200, r.text
    body = r.json()
    f = np.asarray(body["frequencies"])
    s = np.asarray(body["power"])
    assert f.shape == (size,) and s.shape == (size, size)
    np.testing.assert_allclose(f, -f[::-1], atol=1e-9)
    assert np.all(s >= 0) and s.max() > 0
    np.testing.assert_allclose(s, s[::-1, ::-1], rtol=1e-6, atol=1e-12 * s.max())
    # the isotropic spectrum peaks on the ring |xi| = F0
    fx, fy = np.meshgrid(f, f)
    radius = np.hypot(fx, fy)[np.unravel_index(np.argmax(s), s.shape)]
    assert abs(radius - NOISE["frequency"]) <= 1.5 * (f[1] - f[0])
    assert 0 < body["variance_truncated"] <= body["variance"]


def test_spectrum_png(client):
    size = 33
    body = {"noise": NOISE, "mode": "solid", "size": size, "format": "png"}
    r = client.post("/v1/spectrum", json=body)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert float(r.headers["x-gabortex-variance"]) > 0
    name, spec, pixels = decode_image(r.content, ".png")
    assert name == "png" and str(spec.format) == "uint16"
    assert (spec.width, spec.height, spec.nchannels) == (size, size, 1)
    assert pixels.max() == 1.0 and pixels.min() < 0.5


def test_spectrum_errors(client, info):
    limit = info["limits"]["max_spectrum_size"]
    assert_problem(client.post("/v1/spectrum", json={"size": limit + 1}), 413, "size")
    assert_problem(client.post("/v1/spectrum", json={"format": "bmp"}), 415, "format")
    assert_problem(client.post("/v1/spectrum", json={"mode": "surface"}), 422, "mode")
    assert_problem(client.post("/v1/spectrum", json={"size": 2}), 422, "size")

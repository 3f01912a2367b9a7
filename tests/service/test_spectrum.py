"""POST /v1/spectrum: the analytic spectrum on a grid, octave sums, transforms, variance."""

from __future__ import annotations

import numpy as np
import pytest
from svc_helpers import app_client, assert_problem
from test_texture import decode

from warp_kernels import GaborNoise

NOISE = {"frequency": 4.0, "bandwidth": 1.0, "impulses": 8.0}


def spectrum(client, **body):
    r = client.post("/v1/spectrum", json=body)
    assert r.status_code == 200, r.text
    return r


def grid(axis, dim):
    xx, yy = np.meshgrid(axis, axis)
    cols = [xx.ravel(), yy.ravel()] + ([np.zeros(xx.size)] if dim == 3 else [])
    return np.column_stack(cols)


@pytest.mark.parametrize(("mode", "dim"), [("planar", 2), ("solid", 3)])
def test_grid_and_variance_equal_the_core(client, mode, dim):
    noise = {**NOISE, "spectrum": "anisotropic", "direction": [1.0, 0.5, 0.0]}
    body = spectrum(client, noise=noise, mode=mode, size=17, max_frequency=9.0).json()
    axis = np.asarray(body["frequencies"])
    np.testing.assert_allclose(axis, np.linspace(-9, 9, 17))
    g = GaborNoise(**{k: v for k, v in noise.items()})
    want = g.power_spectrum(grid(axis, dim)).reshape(17, 17)
    np.testing.assert_allclose(np.asarray(body["power"]), want, rtol=1e-12)
    assert body["variance"] == pytest.approx(g.variance(mode), rel=1e-12)
    assert body["variance_truncated"] == pytest.approx(g.variance(mode, truncated=True))
    assert body["variance_truncated"] < body["variance"]


def test_planar_spectrum_integrates_to_the_variance(client):
    body = spectrum(client, noise=NOISE, size=41, max_frequency=10.0).json()
    axis = np.asarray(body["frequencies"])
    step = axis[1] - axis[0]
    total = np.asarray(body["power"]).sum() * step**2
    assert total == pytest.approx(body["variance"], rel=0.02)


@pytest.mark.parametrize("spectrum_kind", ["isotropic", "anisotropic"])
def test_gradient_variance_is_the_spectrums_second_moment(client, spectrum_kind):
    """E|grad n|^2 = 4 pi^2 int |xi|^2 S(xi) dxi, summed over the answer's own grid (wide
    enough that the Gaussian lobes' tails are below the Riemann sum's error), and the
    core's closed form."""
    noise = {**NOISE, "spectrum": spectrum_kind, "direction": [1.0, 0.5, 0.0]}
    body = spectrum(client, noise=noise, size=81, max_frequency=12.0).json()
    axis = np.asarray(body["frequencies"])
    xx, yy = np.meshgrid(axis, axis)
    step = axis[1] - axis[0]
    second = 4 * np.pi**2 * (np.asarray(body["power"]) * (xx**2 + yy**2)).sum() * step**2
    assert body["gradient_variance"] == pytest.approx(second, rel=0.02)
    assert body["gradient_variance"] == pytest.approx(
        GaborNoise(**noise).gradient_variance("planar"), rel=1e-12
    )


def test_octaves_and_transform_compose(client):
    noise = {**NOISE, "octaves": 3, "lacunarity": 2.0, "gain": 0.5}
    body = spectrum(client, noise=noise, size=9, max_frequency=20.0).json()
    axis = np.asarray(body["frequencies"])
    xi = grid(axis, 2)
    want = sum(
        0.25**k * GaborNoise(**NOISE, seed=k).power_spectrum(xi / 2.0**k) / 4.0**k for k in range(3)
    )
    np.testing.assert_allclose(np.asarray(body["power"]).ravel(), want, rtol=1e-12)
    var = GaborNoise(**NOISE).variance("planar")
    assert body["variance"] == pytest.approx(var * (1 + 0.25 + 0.0625))

    scaled = {**NOISE, "transform": {"scale": [2.0, 0.5, 1.0]}}
    body = spectrum(client, noise=scaled, size=9, max_frequency=12.0).json()
    xi = grid(np.asarray(body["frequencies"]), 2)
    want = GaborNoise(**NOISE).power_spectrum(xi / [2.0, 0.5]) / 1.0  # |det| = 1
    np.testing.assert_allclose(np.asarray(body["power"]).ravel(), want, rtol=1e-12)
    body = spectrum(client, noise=scaled, size=81, max_frequency=14.0).json()
    step = body["frequencies"][1] - body["frequencies"][0]
    assert np.sum(body["power"]) * step**2 == pytest.approx(body["variance"], rel=0.03)


def test_png_spectrum(client):
    r = spectrum(client, noise=NOISE, size=33, format="png", dynamic_range=4.0)
    assert r.headers["content-type"] == "image/png"
    img = decode(r.content, "png")
    assert img.dtype == np.uint16 and img.shape == (33, 33)
    power = np.asarray(spectrum(client, noise=NOISE, size=33).json()["power"])
    want = np.clip(1 + np.log10(power / power.max()) / 4.0, 0, 1) * 65535
    assert np.abs(img.astype(float) - want).max() <= 0.5 + 1e-6
    var = float(r.headers["x-gabortex-variance"])
    assert var == pytest.approx(GaborNoise(**NOISE).variance("planar"))


def test_spectrum_errors():
    with app_client(max_spectrum_size=64) as c:
        assert_problem(c.post("/v1/spectrum", json={"size": 65}), 413, "size")
        assert_problem(c.post("/v1/spectrum", json={"format": "gif"}), 415, "format")
        assert_problem(c.post("/v1/spectrum", json={"mode": "surface"}), 422, "mode")
        assert_problem(c.post("/v1/spectrum", json={"size": 2}), 422, "size")
        r = c.post("/v1/spectrum", json={"noise": {"lacunarity": 1.0}})
        assert_problem(r, 422, "noise.lacunarity")
        r = c.post("/v1/spectrum", json={"size": 5, "noise": {"impulses": 500}})
        assert_problem(r, 422, "noise.impulses")
        r = c.post("/v1/spectrum", json={"size": 5, "noise": {"type": "perlin"}})
        assert "no analytic spectrum" in assert_problem(r, 422, "noise.type")["detail"]
        assert c.post("/v1/spectrum", json={"size": 5}).status_code == 200

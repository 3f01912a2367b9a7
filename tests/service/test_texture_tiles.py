"""Tileable textures of every noise type and octave sum: no seam at the edges."""

from __future__ import annotations

import numpy as np
import pytest
from svc_helpers import assert_problem, decode_image

KINDS = {
    "gabor": {"type": "gabor", "frequency": 8.0, "impulses": 8.0, "seed": 2},
    "perlin": {"type": "perlin", "frequency": 8.0, "seed": 2},
    "wavelet": {"type": "wavelet", "frequency": 8.0, "seed": 2},
}
OCTAVES = {"octaves": 3, "lacunarity": 2.0, "gain": 0.5}


# 144 x 96 texels over 1.5 x 1 at 8 lattice cells a unit: 12 texels a cell along both axes
STEP = 12


def seam_ratios(img: np.ndarray) -> tuple[float, float]:
    """Mean square of the texel differences across the wrap (last column to the first,
    last row to the first) over that of interior neighbours at the same place in a lattice
    cell (columns k STEP - 1 and k STEP: a lattice noise's differences depend on where in
    its cell they are), per axis: near 1 without a seam, > 10 across a seam here."""
    out = []
    for axis in (1, 0):
        a = np.moveaxis(img, axis, 0)
        edge = np.mean((a[0] - a[-1]) ** 2)
        inner = np.mean([np.mean((a[k] - a[k - 1]) ** 2) for k in range(STEP, len(a), STEP)])
        out.append(edge / inner)
    return out[0], out[1]


def texture(client, noise, tileable, extent=(0.0, 0.0, 1.5, 1.0), size=(144, 96)):
    body = {"noise": noise, "width": size[0], "height": size[1], "extent": list(extent),
            "format": "exr", "tileable": tileable}  # fmt: skip
    r = client.post("/v1/texture", json=body)
    assert r.status_code == 200, r.text
    return decode_image(r.content, "exr")[0][:, :, 0].astype(np.float64)


@pytest.mark.parametrize("octaves", [False, True], ids=["one octave", "three octaves"])
@pytest.mark.parametrize("kind", KINDS)
def test_tiled_textures_have_no_seam(client, kind, octaves):
    """A non-square tileable texture (period 1.5 x 1): across both wraps the texel
    differences are those of the interior (the ratio of mean squares within [1/4, 3]: one
    row of 144 or 96 texels, about a dozen cells, against the interior's; wavelet noise,
    the smoothest, spreads most), and the same texture without tileable has a seam (> 5;
    12-300 for these noises)."""
    noise = {**KINDS[kind], **(OCTAVES if octaves else {})}
    tiled = texture(client, noise, True)
    assert tiled.std() > 0.05
    for ratio in seam_ratios(tiled):
        assert 0.25 < ratio < 3.0, (kind, seam_ratios(tiled))
    plain = texture(client, noise, False)
    assert min(seam_ratios(plain)) > 5.0, (kind, seam_ratios(plain))


@pytest.mark.parametrize("kind", ["perlin", "wavelet"])
def test_a_tiled_lattice_noise_repeats_with_its_extent(client, kind):
    """The neighbouring tile (the extent moved by its size) holds the same texels."""
    noise = {**KINDS[kind], **OCTAVES}
    a = texture(client, noise, True, (0.0, 0.0, 1.5, 1.0), (48, 32))
    b = texture(client, noise, True, (1.5, -1.0, 3.0, 0.0), (48, 32))
    np.testing.assert_allclose(a, b, atol=1e-5)


@pytest.mark.parametrize("kind", ["perlin", "wavelet"])
def test_a_fractional_lacunarity_cannot_tile(client, kind):
    noise = {**KINDS[kind], "octaves": 3, "lacunarity": 1.7}
    r = client.post("/v1/texture", json={"noise": noise, "width": 8, "height": 8, "tileable": True})
    assert_problem(r, 422, "noise.lacunarity")
    r = client.post("/v1/texture", json={"noise": noise, "width": 8, "height": 8})
    assert r.status_code == 200, r.text  # without a period any lacunarity goes


@pytest.mark.parametrize("kind", ["perlin", "wavelet"])
def test_points_with_a_period_repeat(client, kind):
    """noise.period on /v1/noise/points, three octaves, a frequency that puts no whole
    number of cells in the period (7.3 x (1, 2, 0.5)): the values at x and x + period
    agree (the lattice stretched to 7, 15 and 4 cells)."""
    rng = np.random.default_rng(3)
    x = rng.uniform(-2, 2, (64, 3))
    noise = {**KINDS[kind], **OCTAVES, "frequency": 7.3, "period": [1.0, 2.0, 0.5]}
    got = []
    for pts in (x, x + [1.0, -2.0, 1.5]):
        r = client.post("/v1/noise/points", json={"noise": noise, "mode": "solid",
                                                  "points": pts.tolist()})  # fmt: skip
        assert r.status_code == 200, r.text
        got.append(np.asarray(r.json()["values"]))
    np.testing.assert_allclose(got[0], got[1], atol=1e-5)
    assert np.std(got[0]) > 0.05


@pytest.mark.parametrize("kind", ["perlin", "wavelet"])
def test_points_are_continuous_across_the_period(client, kind):
    """Points just inside either end of a period (x = P - d and x = d, d = 1e-4) hold
    nearly the same value, as neighbours inside the period do: the noise runs on across
    the tile's edge, with a frequency (7.3) that puts no whole cells in the period (the
    lattice stretched to hold them), three octaves, each axis in turn."""
    rng = np.random.default_rng(5)
    period = np.array([1.0, 2.0, 0.5])
    noise = {**KINDS[kind], **OCTAVES, "frequency": 7.3, "period": period.tolist()}
    d = 1e-4
    for axis in range(3):
        x = rng.uniform(0, 1, (64, 3)) * period
        lo, hi = x.copy(), x.copy()
        lo[:, axis], hi[:, axis] = d, period[axis] - d
        got = []
        for pts in (lo, hi):
            body = {"noise": noise, "mode": "solid", "points": pts.tolist()}
            r = client.post("/v1/noise/points", json=body)
            assert r.status_code == 200, r.text
            got.append(np.asarray(r.json()["values"]))
        assert np.abs(got[0] - got[1]).max() < 0.01, (axis, np.abs(got[0] - got[1]).max())
        assert np.std(got[0]) > 0.05

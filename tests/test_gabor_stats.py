"""Statistics of the unfiltered noise against the supplement's analytic values."""

import math

import numpy as np
import pytest

from warp_kernels import GaborNoise, analytic


@pytest.mark.parametrize("mode", ["planar", "solid"])
def test_mean_and_variance_match_eqns_8_and_11(mode):
    noise = GaborNoise(frequency=4.0, bandwidth=1.0, impulses=16.0, seed=7)
    dim = 2 if mode == "planar" else 3
    rng = np.random.default_rng(11)
    # many wavelengths so that the sample variance is a good estimate
    points = rng.uniform(-40.0, 40.0, (200_000, dim))
    v = noise.evaluate(points, mode=mode, device="cpu")
    expected = noise.variance(mode, truncated=True)
    assert v.dtype == np.float32 and v.shape == (200_000,)
    assert abs(float(v.mean())) < 0.02 * math.sqrt(expected)
    assert float(v.var()) == pytest.approx(expected, rel=0.03)
    # the truncation's loss is small at t = 0.05 but real
    assert expected < noise.variance(mode) < 1.01 * expected


def test_surface_variance_is_the_sliced_variance_eqn_14():
    noise = GaborNoise(frequency=3.0, impulses=16.0, seed=2)
    rng = np.random.default_rng(5)
    points = rng.uniform(-40.0, 40.0, (100_000, 3))
    normals = rng.normal(size=(100_000, 3))
    v = noise.evaluate(points, normals=normals, mode="surface", device="cpu")
    sliced = noise.variance("surface", truncated=True)
    assert sliced == pytest.approx(noise.variance("solid", truncated=True), rel=1e-12)
    assert float(v.var()) == pytest.approx(sliced, rel=0.04)


def radial_profile(values, freqs, edges):
    radius = np.linalg.norm(freqs, axis=-1).ravel()
    idx = np.digitize(radius, edges) - 1
    ok = (idx >= 0) & (idx < len(edges) - 1)
    return np.bincount(idx[ok], values.ravel()[ok], len(edges) - 1) / np.bincount(
        idx[ok], minlength=len(edges) - 1
    )


def periodogram(noise, side, n):
    """|FFT|^2 of one exactly periodic tile, scaled to estimate S(xi) (Eqn 12)."""
    h = side / n
    g = (np.arange(n) + 0.5) * h
    u, v = np.meshgrid(g, g, indexing="ij")
    values = noise.evaluate(np.stack([u.ravel(), v.ravel()], 1), mode="planar", device="cpu")
    spectrum = np.abs(np.fft.fft2(values.reshape(n, n).astype(np.float64)) * h * h) ** 2 / side**2
    k = np.fft.fftfreq(n, d=h)
    kx, ky = np.meshgrid(k, k, indexing="ij")
    return spectrum, np.stack([kx, ky], axis=-1)


def test_isotropic_power_spectrum_matches_eqn_12():
    side, n = 32.0, 512
    noise = GaborNoise(frequency=4.0, bandwidth=1.0, impulses=16.0, seed=3, period=side)
    measured, freqs = periodogram(noise, side, n)
    edges = np.arange(0.5, 8.01, 0.5)
    got = radial_profile(measured, freqs, edges)
    centres = np.stack([0.5 * (edges[1:] + edges[:-1]), np.zeros(len(edges) - 1)], 1)
    want = noise.power_spectrum(centres) * analytic.truncation_loss(noise.truncation, 2)
    analytic_grid = noise.power_spectrum(freqs.reshape(-1, 2)).reshape(n, n)
    want_binned = radial_profile(analytic_grid, freqs, edges)
    assert np.argmax(got) == np.argmax(want_binned)
    strong = want_binned > 0.2 * want_binned.max()
    assert np.allclose(got[strong], want_binned[strong], rtol=0.12)
    assert np.all(np.abs(got - want_binned) < 0.12 * want_binned.max())
    # the analytic spectrum integrates to the analytic variance (Eqns 11, 12)
    df = 1.0 / side
    total = analytic_grid.sum() * df * df
    assert total == pytest.approx(noise.variance("planar"), rel=1e-3)
    assert want[np.argmin(np.abs(centres[:, 0] - 4.0))] > 10 * want[0]


def test_anisotropic_power_spectrum_peaks_at_plus_minus_omega():
    side, n = 16.0, 256
    direction = np.array([math.cos(0.6), math.sin(0.6), 0.0])
    noise = GaborNoise(
        frequency=4.0, spectrum="anisotropic", direction=direction, seed=9, period=side
    )
    measured, freqs = periodogram(noise, side, n)
    target = 4.0 * direction[:2]
    # the power-weighted centre of the half plane around +omega sits on +omega
    half = (freqs @ target > 0) & (np.linalg.norm(freqs, axis=-1) < 12.0)
    centre = (freqs[half] * measured[half][:, None]).sum(0) / measured[half].sum()
    assert np.linalg.norm(centre - target) < 0.1
    want = noise.power_spectrum(freqs.reshape(-1, 2)).reshape(n, n)
    # half the power lies within the kernel's spectral blob around +-omega
    near = np.minimum(
        np.linalg.norm(freqs - target, axis=-1), np.linalg.norm(freqs + target, axis=-1)
    ) < noise.a / math.sqrt(2.0 * math.pi)
    assert measured[near].sum() / measured.sum() == pytest.approx(
        want[near].sum() / want.sum(), abs=0.05
    )


@pytest.mark.parametrize("spectrum", ["isotropic", "hybrid", "band", "spread"])
def test_kernel_frequencies_follow_the_spectrum(spectrum):
    direction = np.array([0.0, 0.6, 0.8])
    noise = GaborNoise(
        frequency=5.0, spectrum=spectrum, direction=direction, angle=0.4, band=2.0, seed=4
    )
    cells = np.stack(np.meshgrid(*[np.arange(-6, 6)] * 3, indexing="ij"), -1).reshape(-1, 3)
    _, omegas, phases = noise.impulses_in_cells(cells)
    assert len(omegas) > 3000
    norm = np.linalg.norm(omegas, axis=1)
    cosine = omegas @ direction / norm
    if spectrum == "band":
        octaves = np.log2(norm / 5.0)
        assert octaves.min() >= -1.0 - 1e-5 and octaves.max() <= 1.0 + 1e-5
        assert abs(octaves.mean()) < 0.05 and octaves.std() == pytest.approx(2 / 12**0.5, rel=0.05)
    else:
        assert np.allclose(norm, 5.0, rtol=1e-5)
    if spectrum in ("isotropic", "band"):
        # uniform directions: the cosine to any axis is uniform on [-1, 1]
        assert abs(cosine.mean()) < 0.05 and cosine.var() == pytest.approx(1 / 3, rel=0.06)
    elif spectrum == "hybrid":
        assert np.abs(cosine).max() < 1e-5
    else:
        assert cosine.min() >= math.cos(0.4) - 1e-5
        # uniform on the cap: the cosine is uniform on [cos(angle), 1]
        assert cosine.mean() == pytest.approx(0.5 * (1 + math.cos(0.4)), abs=0.005)
    # random phases (Eqn 10), uniform on [0, 2 pi)
    assert phases.min() >= 0 and phases.max() < 2 * math.pi
    assert abs(np.exp(1j * phases).mean()) < 0.05


@pytest.mark.parametrize("impulses", [4.0, 16.0, 36.0])
def test_impulse_counts_per_cell_follow_the_poisson_law(impulses):
    """The counts' whole law, not only their mean: a chi-square test of the histogram of
    impulses per cell against Poisson(lambda cell^3), at cell means of about 1, 4 and 9
    (at 9 most counts pass 7, where the kernels leave the CDF's head for its recurrence)."""
    noise = GaborNoise(frequency=2.0, impulses=impulses, seed=3)
    side = np.arange(-12, 12)
    cells = np.stack(np.meshgrid(side, side, side, indexing="ij"), -1).reshape(-1, 3)
    positions, _, _ = noise.impulses_in_cells(cells, capacity=128)
    cell = noise.radius
    owner = np.floor(positions / cell).astype(np.int64) - side[0]
    flat = (owner[:, 0] * len(side) + owner[:, 1]) * len(side) + owner[:, 2]
    counts = np.bincount(np.bincount(flat, minlength=len(cells)))
    mean = noise.lam(3) * cell**3
    pmf = [math.exp(-mean)]
    while len(pmf) < len(counts) + 40:
        pmf.append(pmf[-1] * mean / len(pmf))
    expected = np.array(pmf) * len(cells)
    # bins with at least 5 expected cells; the rest of either tail joins its neighbour
    first = int(np.argmax(expected >= 5))
    last = len(expected) - 1 - int(np.argmax(expected[::-1] >= 5))
    seen = np.zeros(len(expected))
    seen[: len(counts)] = counts
    obs = np.concatenate([[seen[: first + 1].sum()], seen[first + 1 : last], [seen[last:].sum()]])
    tail = len(cells) - expected[:last].sum()
    exp = np.concatenate([[expected[: first + 1].sum()], expected[first + 1 : last], [tail]])
    chi2 = float(np.sum((obs - exp) ** 2 / exp))
    df = len(obs) - 1
    # the chi-square quantile at p = 1e-4 (Wilson-Hilferty, z = 3.719)
    limit = df * (1 - 2 / (9 * df) + 3.719 * math.sqrt(2 / (9 * df))) ** 3
    assert chi2 < limit, (chi2, limit, obs, exp)


def test_impulse_counts_are_poisson_with_density_lambda():
    noise = GaborNoise(frequency=2.0, impulses=16.0, seed=1)
    cells = np.stack(np.meshgrid(*[np.arange(-10, 10)] * 3, indexing="ij"), -1).reshape(-1, 3)
    positions, _, _ = noise.impulses_in_cells(cells)
    cell = noise.radius
    mean = noise.lam(3) * cell**3
    assert len(positions) / len(cells) == pytest.approx(mean, rel=0.03)
    # positions fill their cells uniformly
    local = positions / cell - np.floor(positions / cell)
    assert np.allclose(local.mean(axis=0), 0.5, atol=0.01)
    # lambda is such that `impulses` impulses lie in one kernel's support on average
    assert noise.lam(3) * analytic.ball_volume(noise.radius, 3) == pytest.approx(16.0)

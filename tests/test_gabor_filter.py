"""Filtering: closed-form filtered kernels against Monte-Carlo and exhaustive references."""

import math

import numpy as np
import pytest

from warp_kernels import GaborNoise, analytic


def tangent_footprint(rng, normal, scale):
    """A random footprint J (3, 2) whose columns lie in the plane with this normal."""
    t1, t2 = analytic.tangent_frame(normal)
    return np.stack([t1, t2], 1) @ (rng.normal(size=(2, 2)) * scale)


def unit(rng, n=None):
    v = rng.normal(size=(3,) if n is None else (n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_unfiltered_surface_equals_solid():
    noise = GaborNoise(frequency=3.0, spectrum="isotropic", seed=5)
    rng = np.random.default_rng(0)
    points = rng.uniform(-20, 20, (20_000, 3))
    normals = rng.normal(size=(20_000, 3))
    solid = noise.evaluate(points, mode="solid", device="cpu")
    surface = noise.evaluate(points, normals=normals, mode="surface", device="cpu")
    sigma = math.sqrt(noise.variance())
    assert np.abs(solid - surface).max() < 1e-4 * sigma
    assert solid.std() > 0.5 * sigma


@pytest.mark.parametrize("spectrum", ["isotropic", "anisotropic", "spread"])
def test_filtered_surface_equals_filtered_solid(spectrum):
    noise = GaborNoise(frequency=3.0, spectrum=spectrum, direction=(0.3, 0.4, 0.86), seed=8)
    rng = np.random.default_rng(1)
    n = 2000
    points = rng.uniform(-10, 10, (n, 3))
    normals = unit(rng, n)
    scales = np.exp(rng.uniform(np.log(0.005), np.log(0.5), n))
    J = np.stack([tangent_footprint(rng, normals[i], scales[i]) for i in range(n)])
    solid = noise.evaluate(points, footprint=J, mode="solid", device="cpu")
    surface = noise.evaluate(points, normals=normals, footprint=J, mode="surface", device="cpu")
    assert np.abs(solid - surface).max() < 1e-4 * math.sqrt(noise.variance())


def monte_carlo(noise, points, Js, mode, normals=None, samples=20_000, rng=None):
    """Means of unfiltered values at p + J z, z ~ N(0, I), per point: the filter applied by
    sampling, with each mean's standard error estimated from its own samples."""
    n = len(points)
    z = rng.normal(size=(n, samples, 2))
    pts = (points[:, None, :] + np.einsum("nij,nsj->nsi", Js, z)).reshape(n * samples, -1)
    nrm = None if normals is None else np.repeat(normals, samples, axis=0)
    v = noise.evaluate(pts, normals=nrm, mode=mode, device="cpu").astype(np.float64)
    v = v.reshape(n, samples)
    return v.mean(axis=1), v.std(axis=1) / math.sqrt(samples)


@pytest.mark.parametrize("mode", ["solid", "surface", "planar"])
def test_filtered_matches_monte_carlo(mode):
    """Several random points and footprints per scale; each filtered value must be within
    5 standard errors of its Monte-Carlo mean (the error estimated from that mean's own
    samples: 40 comparisons per mode, so a false alarm has odds of about 1e-5). Scales stop
    where the filter leaves about 4 % of the amplitude (exp(-2 pi^2 0.4^2)): beyond that
    the Monte-Carlo mean cannot be told from 0 with 20000 samples, and each scale must show
    that an output of 0 would fail (some point's mean is > 10 standard errors from 0)."""
    # t = 1e-3: at t = 0.05 the truncated tails alone differ from the closed form
    noise = GaborNoise(frequency=2.0, impulses=16.0, truncation=1e-3, seed=12)
    rng = np.random.default_rng({"solid": 2, "surface": 3, "planar": 4}[mode])
    wavelength = 1.0 / noise.frequency
    count = 8
    for scale in [0.03, 0.1, 0.2, 0.3, 0.4]:  # footprint sigma in wavelengths
        if mode == "planar":
            points = rng.uniform(-30, 30, (count, 2))
            Js = rng.normal(size=(count, 2, 2)) * scale * wavelength
            normals = None
        else:
            points = rng.uniform(-30, 30, (count, 3))
            normals = unit(rng, count)
            Js = np.stack([tangent_footprint(rng, n, scale * wavelength) for n in normals])
        values = noise.evaluate(points, normals=normals, footprint=Js, mode=mode, device="cpu")
        mc_mean, mc_err = monte_carlo(noise, points, Js, mode, normals, rng=rng)
        tolerance = 5.0 * mc_err + 2.0 * noise.truncation
        assert np.all(np.abs(values - mc_mean) < tolerance), (scale, values, mc_mean, mc_err)
        assert np.max(np.abs(mc_mean) / tolerance) > 2.0, (scale, mc_mean, tolerance)


def test_filtered_variance_matches_the_analytic_ratio():
    """Many points with one footprint: the filtered noise keeps the predicted variance."""
    noise = GaborNoise(frequency=2.0, impulses=16.0, truncation=1e-3, seed=21)
    rng = np.random.default_rng(6)
    n = 40_000
    points = rng.uniform(-60, 60, (n, 2))
    for scale in [0.1, 0.25]:
        J = np.array([[1.0, 0.3], [0.0, 0.8]]) * scale / noise.frequency
        v = noise.evaluate(points, footprint=np.tile(J, (n, 1, 1)), mode="planar", device="cpu")
        ratio = noise.filtered_variance_ratio(J, mode="planar")
        assert 0.05 < ratio < 0.95
        assert float(v.var()) == pytest.approx(ratio * noise.variance("planar"), rel=0.06)


def exhaustive_reference(noise, point, J, dim, reach_cells):
    """Closed-form filtered kernels (analytic.filtered_kernel) summed over every impulse of
    a block of cells far wider than the kernels' support, untruncated, in float64."""
    cell = noise.radius
    centre = np.floor(np.asarray(point) / cell).astype(int)
    axes = [np.arange(c - reach_cells, c + reach_cells + 1) for c in centre]
    if dim == 2:
        axes.append(np.array([0]))
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    positions, omegas, phases = noise.impulses_in_cells(cells, dim=dim)
    total = 0.0
    for x_i, omega, phi in zip(positions[:, :dim], omegas[:, :dim], phases, strict=True):
        c, C_inv, omega_f = analytic.filtered_kernel(omega, noise.a, J)
        d = np.asarray(point, dtype=np.float64) - x_i
        total += c * math.exp(-0.5 * d @ C_inv @ d) * math.cos(2 * math.pi * omega_f @ d + phi)
    return total


@pytest.mark.parametrize("mode", ["planar", "solid"])
def test_neighbourhood_covers_footprints_wider_than_a_cell(mode):
    """Footprints several cells wide: the kernel's neighbourhood holds every filtered kernel
    that matters, so it agrees with a sum over all impulses of a much larger block."""
    noise = GaborNoise(frequency=2.0, impulses=8.0, truncation=1e-3, seed=3)
    dim = 2 if mode == "planar" else 3
    rng = np.random.default_rng(9)
    sigma = math.sqrt(noise.variance(mode))
    for width_cells in [0.5, 1.5, 3.0]:
        point = rng.uniform(-20, 20, dim)
        if dim == 2:
            J = np.diag([1.0, 0.6]) * width_cells * noise.radius
        else:
            J = tangent_footprint(rng, unit(rng), 1.0)
            J = J / np.linalg.norm(J, axis=0) * width_cells * noise.radius
        got = noise.evaluate(point[None], footprint=J[None], mode=mode, device="cpu")[0]
        reach = int(math.ceil(width_cells * 4.5 + 3))
        want = exhaustive_reference(noise, point, J, dim, reach)
        assert abs(got - want) < 0.01 * sigma, (width_cells, got, want)


def test_skipped_footprints_carry_negligible_weight():
    """Where the kernel returns 0 for a wide footprint, the exhaustive sum is below t sigma:
    the weight c of every filtered kernel there is negligible, not lost coverage."""
    noise = GaborNoise(frequency=2.0, impulses=8.0, truncation=0.05, seed=4)
    sigma = math.sqrt(noise.variance("planar"))
    rng = np.random.default_rng(10)
    wants = []
    for _ in range(6):
        point = rng.uniform(-20, 20, 2)
        J = np.eye(2) * 1.2 / noise.frequency  # 1.2 wavelengths: past the cut-off
        assert noise.filtered_variance_ratio(J, mode="planar") < noise.truncation**2
        got = noise.evaluate(point[None], footprint=J[None], mode="planar", device="cpu")[0]
        assert got == 0.0
        wants.append(exhaustive_reference(noise, point, J, 2, 14))
    assert math.sqrt(np.mean(np.square(wants))) < noise.truncation * sigma


def test_tiny_footprints_give_the_unfiltered_value():
    noise = GaborNoise(frequency=4.0, seed=6)
    rng = np.random.default_rng(11)
    n = 5000
    points = rng.uniform(-10, 10, (n, 3))
    normals = unit(rng, n)
    J = np.stack([tangent_footprint(rng, normals[i], 1e-5) for i in range(n)])
    for mode in ["solid", "surface"]:
        plain = noise.evaluate(points, normals=normals, mode=mode, device="cpu")
        tiny = noise.evaluate(points, normals=normals, footprint=J, mode=mode, device="cpu")
        assert np.abs(plain - tiny).max() < 1e-3
    plain = noise.evaluate(points[:, :2], mode="planar", device="cpu")
    tiny = noise.evaluate(
        points[:, :2], footprint=J[:, :2, :] * 0 + 1e-5 * np.eye(2), mode="planar", device="cpu"
    )
    assert np.abs(plain - tiny).max() < 1e-3


@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
def test_huge_footprints_give_nearly_zero(mode):
    # hundreds of wavelengths: a slice keeps low frequencies from omega along the normal,
    # so "huge" must be far beyond the wavelength for the sliced noise to vanish too
    noise = GaborNoise(frequency=4.0, seed=7)
    rng = np.random.default_rng(12)
    n = 500
    dim = 2 if mode == "planar" else 3
    points = rng.uniform(-10, 10, (n, dim))
    normals = unit(rng, n)
    if dim == 2:
        J = np.tile(np.eye(2) * 300 / noise.frequency, (n, 1, 1))
    else:
        J = np.stack([tangent_footprint(rng, normals[i], 300 / noise.frequency) for i in range(n)])
    v = noise.evaluate(points, normals=normals, footprint=J, mode=mode, device="cpu")
    assert np.abs(v).max() < 0.01 * math.sqrt(noise.variance(mode))

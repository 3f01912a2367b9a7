"""The analytic formulas checked against direct numerical integration."""

import math

import numpy as np
import pytest

from warp_kernels import analytic


def grid2(half, n):
    g = (np.arange(n) + 0.5) / n * 2 * half - half
    x, y = np.meshgrid(g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel()], 1), (2 * half / n) ** 2


def test_bandwidth_rule_puts_half_amplitude_points_b_octaves_apart():
    f0, b = 4.0, 1.5
    a = analytic.gaussian_width(f0, b)
    h = a * math.sqrt(math.log(2.0) / math.pi)  # |G| (Eqn 6) at half its peak
    assert math.exp(-math.pi / a**2 * h**2) == pytest.approx(0.5)
    assert math.log2((f0 + h) / (f0 - h)) == pytest.approx(b)


@pytest.mark.parametrize("dim", [2, 3])
def test_kernel_energy_eqn_8_and_truncation_loss(dim):
    a, t = 1.3, 0.05
    r = analytic.kernel_radius(a, t)
    assert math.exp(-math.pi * a**2 * r**2) == pytest.approx(t)
    # radial integral of exp(-2 pi a^2 rho^2) / 2 (g^2 averaged over the phase)
    rho = np.linspace(0, 6 / a, 200_001)
    shell = 2 * math.pi * rho if dim == 2 else 4 * math.pi * rho**2
    f = 0.5 * np.exp(-2 * math.pi * a**2 * rho**2) * shell
    full = np.trapezoid(f, rho)
    kept = np.trapezoid(np.where(rho <= r, f, 0.0), rho)
    assert full == pytest.approx(analytic.kernel_energy(a, dim), rel=1e-6)
    assert kept / full == pytest.approx(analytic.truncation_loss(t, dim), abs=1e-4)


def test_slice_factor_eqn_13_and_sliced_variance_eqn_14():
    a = 0.8
    x = np.linspace(-8, 8, 400_001)
    assert np.trapezoid(np.exp(-math.pi * a**2 * x**2) ** 2, x) == pytest.approx(
        analytic.slice_factor(a), rel=1e-9
    )
    lam = 3.0
    assert analytic.sliced_variance(lam, a) == pytest.approx(analytic.noise_variance(lam, a, 3))


def test_sliced_spectrum_eqn_15_integrates_to_the_sliced_variance():
    a, lam, f0 = 2.0, 5.0, 3.0
    omegas = analytic.omega_quadrature(3, "isotropic", f0, count=24)
    xi, dxi = grid2(f0 + 4 * a, 160)
    s = analytic.sliced_power_spectrum(xi, lam, a, omegas, np.array([0.0, 0.6, 0.8]))
    assert s.sum() * dxi == pytest.approx(analytic.sliced_variance(lam, a), rel=1e-3)


def test_eqn_16_identity():
    rng = np.random.default_rng(0)
    p = 0.3
    U = rng.normal(size=(3, 3))
    lhs = np.linalg.inv(np.linalg.inv(p * np.eye(3)) + np.linalg.inv(U @ U.T))
    rhs = p * np.eye(3) - p**2 * np.linalg.inv(p * np.eye(3) + U @ U.T)
    assert np.allclose(lhs, rhs)


def test_filtered_kernel_is_the_numerical_convolution():
    """c exp(-x^T C^-1 x / 2) cos(2 pi omega'.x + phi) equals g * N(0, J J^T), in 2D."""
    rng = np.random.default_rng(1)
    a = 1.5
    omega = np.array([1.2, -0.7])
    phi = 0.9
    J = np.array([[0.3, 0.1], [-0.05, 0.2]])
    c, C_inv, omega_f = analytic.filtered_kernel(omega, a, J)
    cov = J @ J.T
    y, dy = grid2(1.6, 500)  # filter samples, well past 4 sigma
    w = np.exp(-0.5 * np.einsum("ki,ij,kj->k", y, np.linalg.inv(cov), y))
    w /= w.sum()
    for x in rng.uniform(-1, 1, (5, 2)):
        d = x - y
        g = np.exp(-math.pi * a**2 * np.sum(d * d, 1)) * np.cos(2 * math.pi * d @ omega + phi)
        numeric = float(np.sum(g * w))
        closed = c * math.exp(-0.5 * x @ C_inv @ x) * math.cos(2 * math.pi * omega_f @ x + phi)
        assert closed == pytest.approx(numeric, abs=1e-5)


def test_filtered_kernel_rank_two_in_3d_needs_no_singular_inverse():
    a = 2.0
    J = np.array([[0.2, 0.0], [0.0, 0.1], [0.0, 0.0]])  # Sigma_f has rank 2
    c, C_inv, omega_f = analytic.filtered_kernel(np.array([0.0, 0.0, 3.0]), a, J)
    p = analytic.envelope_variance(a)
    assert np.allclose(C_inv, np.linalg.inv(p * np.eye(3) + J @ J.T))
    # a frequency along the unfiltered axis keeps its frequency but loses amplitude
    # only through the envelope's widening (sqrt(det P / det C))
    assert np.allclose(omega_f, [0.0, 0.0, 3.0])
    assert c == pytest.approx(p / math.sqrt((p + 0.04) * (p + 0.01)))

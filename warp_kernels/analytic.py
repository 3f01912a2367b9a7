"""Analytic side of random-phase Gabor noise, in numpy.

Everything here follows the supplemental material of Lagae & Drettakis, "Filtering Solid
Gabor Noise" (SIGGRAPH 2011, report CW605), cited as "Eqn N". The kernels in
`warp_kernels.gabor` evaluate the noise; this module says what its statistics must be, so
tests can hold the kernels to it and tools can preview a parameter set without sampling.

Symbols: `a` is the Gaussian width of the kernel, `lam` the impulse density (impulses per
unit length^n), `omega` a kernel frequency, `xi` a frequency at which a spectrum is read,
`p = 1 / (2 pi a^2)` the variance of the kernel envelope seen as a Gaussian
(exp(-pi a^2 |x|^2) = exp(-|x|^2 / (2 p))), `J` a pixel footprint whose columns are the
1-sigma axes of a Gaussian filter, so that Sigma_f = J J^T.
"""

from __future__ import annotations

import math

import numpy as np

from .frame import tangent_frame, tangent_frames  # noqa: F401  (the frame the statistics use)

SPECTRA = ("isotropic", "anisotropic", "hybrid", "band", "spread")


# ---------------------------------------------------------------------------------------
# parameters


def gaussian_width(frequency: float, bandwidth: float) -> float:
    """Kernel width a for a bandwidth of `bandwidth` octaves around `frequency`.

    a = F0 (2^B - 1) / (2^B + 1) sqrt(pi / ln 2), the 2009/2011 papers' rule. One
    kernel's Fourier transform G (Eqn 6) falls to half its peak at |xi - omega| = a
    sqrt(ln 2 / pi), and [F0 - h, F0 + h] with that h spans B octaves. In terms of the
    power spectrum (Eqn 9, |G|^2) those are the quarter-power points; the half-power
    interval is narrower by sqrt(2).
    """
    ratio = 2.0**bandwidth
    return frequency * (ratio - 1.0) / (ratio + 1.0) * math.sqrt(math.pi / math.log(2.0))


def kernel_radius(a: float, truncation: float) -> float:
    """Radius r where the kernel envelope exp(-pi a^2 r^2) (Eqn 5) has fallen to t."""
    return math.sqrt(-math.log(truncation) / math.pi) / a


def ball_volume(radius: float, dim: int) -> float:
    """Volume of the n-ball: the support of one truncated kernel."""
    return math.pi ** (dim / 2.0) / math.gamma(dim / 2.0 + 1.0) * radius**dim


def impulse_density(impulses: float, a: float, truncation: float, dim: int) -> float:
    """lambda such that `impulses` impulses fall inside one kernel's support on average."""
    return impulses / ball_volume(kernel_radius(a, truncation), dim)


def envelope_variance(a: float) -> float:
    """p = 1 / (2 pi a^2): exp(-pi a^2 |x|^2) written as the Gaussian exp(-|x|^2 / 2p)."""
    return 1.0 / (2.0 * math.pi * a * a)


# ---------------------------------------------------------------------------------------
# variance and power spectrum of the unfiltered noise


def kernel_energy(a: float, dim: int) -> float:
    """Phase-averaged integral of g^2, 1 / (2 (sqrt2 a)^n) (Eqn 8)."""
    return 1.0 / (2.0 * (math.sqrt(2.0) * a) ** dim)


def truncation_loss(truncation: float, dim: int) -> float:
    """Fraction of Eqn 8's energy that a kernel cut at exp(-pi a^2 r^2) = t still holds.

    g^2 averaged over the phase is exp(-2 pi a^2 |x|^2) / 2, a Gaussian of standard
    deviation s = 1 / (2 a sqrt(pi)); r / s = 2 sqrt(-ln t), and the kept fraction is the
    chi distribution's CDF there (n = 2: 1 - t^2).
    """
    k = 2.0 * math.sqrt(-math.log(truncation))
    if dim == 1:
        return math.erf(k / math.sqrt(2.0))
    if dim == 2:
        return 1.0 - math.exp(-0.5 * k * k)
    if dim == 3:
        return math.erf(k / math.sqrt(2.0)) - math.sqrt(2.0 / math.pi) * k * math.exp(-0.5 * k * k)
    # callers pass a mode's dimension: another one here is a bug, not bad input
    raise RuntimeError(f"dim must be 1, 2 or 3, got {dim}")


def noise_variance(lam: float, a: float, dim: int) -> float:
    """sigma_n^2 = lambda / (2 (sqrt2 a)^n) (Eqns 8 and 11)."""
    return lam * kernel_energy(a, dim)


def kernel_power(xi: np.ndarray, omega: np.ndarray, a: float) -> np.ndarray:
    """Phase-averaged |G(xi)|^2 of one kernel (Eqn 9), for xi (M, n) and omega (K, n).

    Returns (M, K).
    """
    n = xi.shape[1]
    minus = np.sum((xi[:, None, :] - omega[None, :, :]) ** 2, axis=-1)
    plus = np.sum((xi[:, None, :] + omega[None, :, :]) ** 2, axis=-1)
    scale = 1.0 / (4.0 * a ** (2 * n))
    return scale * (np.exp(-2.0 * math.pi / a**2 * minus) + np.exp(-2.0 * math.pi / a**2 * plus))


def power_spectrum(xi: np.ndarray, lam: float, a: float, omegas: np.ndarray) -> np.ndarray:
    """S(xi) = lambda E_omega[|G(xi)|^2] (Eqns 9 and 12), the mean taken over `omegas`.

    `omegas` (K, n) are equally weighted samples (a quadrature) of the frequency
    distribution, e.g. from `omega_quadrature`.
    """
    xi = np.atleast_2d(np.asarray(xi, dtype=np.float64))
    out = np.empty(len(xi))
    step = max(1, (1 << 21) // max(1, len(omegas)))  # bounded memory: ~16 MiB a chunk
    for start in range(0, len(xi), step):
        out[start : start + step] = kernel_power(xi[start : start + step], omegas, a).mean(axis=1)
    return lam * out


# ---------------------------------------------------------------------------------------
# slicing (Sec. 2)


def slice_factor(a: float) -> float:
    """w^s = integral of (exp(-pi a^2 x^2))^2 dx = 1 / (sqrt2 a) (Eqns 3 and 13)."""
    return 1.0 / (math.sqrt(2.0) * a)


def sliced_variance(lam3: float, a: float) -> float:
    """Variance of solid noise sliced by a plane: w^s times the 2D variance (Eqn 14).

    It equals the solid variance, as it must: the slice takes values of the same function.
    """
    return slice_factor(a) * noise_variance(lam3, a, 2)


def sliced_frequencies(omegas: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Tangential frequencies omega^s of a slice with normal n, in a tangent basis (K, 2)."""
    t1, t2 = tangent_frame(np.asarray(normal, dtype=np.float64))
    return np.stack([omegas @ t1, omegas @ t2], axis=1)


def sliced_power_spectrum(
    xi2: np.ndarray, lam3: float, a: float, omegas: np.ndarray, normal: np.ndarray
) -> np.ndarray:
    """Power spectrum of a planar slice: w^s times the 2D spectrum of omega^s (Eqn 15).

    xi2 (M, 2) is expressed in the basis `tangent_frame(normal)`.
    """
    omega_s = sliced_frequencies(omegas, normal)
    return slice_factor(a) * power_spectrum(xi2, lam3, a, omega_s)


# ---------------------------------------------------------------------------------------
# the frequency distributions


def omega_from_uniform(
    u: np.ndarray,
    dim: int,
    spectrum: str,
    frequency: float,
    direction: np.ndarray,
    angle: float,
    band: float,
) -> np.ndarray:
    """Map uniform numbers u (K, 3) in [0, 1) to frequencies omega (K, dim).

    This is the same inverse-CDF map the Warp kernels apply to their random numbers, so a
    regular grid of u is a quadrature of the very distribution the noise samples.
    """
    u = np.asarray(u, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)[:dim]
    d = d / np.linalg.norm(d)
    two_pi = 2.0 * math.pi
    if dim == 2:
        base = math.atan2(d[1], d[0])
        if spectrum in ("isotropic", "band"):
            theta = two_pi * u[:, 0]
        elif spectrum == "anisotropic":
            theta = np.full(len(u), base)
        elif spectrum == "hybrid":
            theta = base + math.pi / 2.0 + math.pi * np.floor(2.0 * u[:, 0])
        elif spectrum == "spread":
            theta = base + angle * (2.0 * u[:, 0] - 1.0)
        else:
            # GaborNoise checked the spectrum: another one here is a bug, not bad input
            raise RuntimeError(f"unknown spectrum {spectrum!r}")
        unit = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    else:
        t1, t2 = tangent_frame(d)
        phi = two_pi * u[:, 1]
        if spectrum in ("isotropic", "band"):
            z = 1.0 - 2.0 * u[:, 0]
            s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
            unit = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
        elif spectrum == "anisotropic":
            unit = np.tile(d, (len(u), 1))
        elif spectrum == "hybrid":
            unit = np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2
        elif spectrum == "spread":
            z = 1.0 - u[:, 0] * (1.0 - math.cos(angle))
            s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
            unit = (
                (s * np.cos(phi))[:, None] * t1 + (s * np.sin(phi))[:, None] * t2 + z[:, None] * d
            )
        else:
            # GaborNoise checked the spectrum: another one here is a bug, not bad input
            raise RuntimeError(f"unknown spectrum {spectrum!r}")
    magnitude = np.full(len(u), frequency)
    if spectrum == "band":
        magnitude = frequency * 2.0 ** (band * (u[:, 2] - 0.5))
    return unit * magnitude[:, None]


def omega_quadrature(
    dim: int,
    spectrum: str,
    frequency: float,
    direction=(1.0, 0.0, 0.0),
    angle: float = 0.5,
    band: float = 1.0,
    count: int = 64,
) -> np.ndarray:
    """Equally weighted frequencies on a midpoint grid of u: a quadrature of the spectrum.

    The grid spans only the random numbers the spectrum uses (none for `anisotropic`, the
    angle alone in 2D, two angles on the sphere, and the octave for `band`).
    """
    used = {
        2: {"anisotropic": [], "hybrid": [0], "band": [0, 2]},
        3: {"anisotropic": [], "hybrid": [1], "band": [0, 1, 2]},
    }[dim].get(spectrum, [0] if dim == 2 else [0, 1])
    sizes = {0: count * (4 if dim == 2 else 1), 1: count, 2: 16}
    grids = [
        (np.arange(sizes[k]) + 0.5) / sizes[k] if k in used else np.array([0.5]) for k in range(3)
    ]
    u = np.stack([g.ravel() for g in np.meshgrid(*grids, indexing="ij")], axis=1)
    return omega_from_uniform(u, dim, spectrum, frequency, direction, angle, band)


# ---------------------------------------------------------------------------------------
# filtering with a Gaussian footprint


def filtered_kernel(omega: np.ndarray, a: float, J: np.ndarray):
    """The Gabor kernel convolved with the Gaussian filter N(0, J J^T), in closed form.

    With P = p I and C = P + Sigma_f, the filtered kernel is
    c exp(-x^T C^-1 x / 2) cos(2 pi omega'.x + phi), omega' = C^-1 P omega,
    c = sqrt(det P / det C) exp(-2 pi^2 omega^T (P - P C^-1 P) omega).
    P - P C^-1 P = p I - p^2 (p I + J J^T)^-1 is Eqn 16's right-hand side with U = J;
    Woodbury turns it into p J G^-1 J^T with the 2x2 G = p I + J^T J, so no singular
    matrix is inverted even though Sigma_f has rank 2 in 3D.

    omega : (n,) ; J : (n, 2). Returns (c, C_inv (n, n), omega_f (n,)).
    """
    omega = np.asarray(omega, dtype=np.float64)
    J = np.asarray(J, dtype=np.float64)
    n = omega.shape[0]
    p = envelope_variance(a)
    G = p * np.eye(J.shape[1]) + J.T @ J
    G_inv = np.linalg.inv(G)
    C_inv = (np.eye(n) - J @ G_inv @ J.T) / p
    M = p * J @ G_inv @ J.T  # P - P C^-1 P (Eqn 16)
    omega_f = omega - J @ (G_inv @ (J.T @ omega))  # C^-1 P omega
    kappa = p / math.sqrt(np.linalg.det(G))  # sqrt(det P / det C)
    c = kappa * math.exp(-2.0 * math.pi**2 * omega @ M @ omega)
    return c, C_inv, omega_f


def filtered_variance_ratio(a: float, J: np.ndarray, omegas: np.ndarray) -> float:
    """Variance of the filtered noise over that of the unfiltered noise, for footprint J.

    Each filtered kernel holds c^2 pi^(n/2) sqrt(det C) of energy against
    pi^(n/2) sqrt(det P) unfiltered, so the ratio is sqrt(det P / det C) E[exp(-4 pi^2
    omega^T M omega)] with M = P - P C^-1 P (Eqn 16), averaged over the spectrum.
    """
    J = np.asarray(J, dtype=np.float64)
    p = envelope_variance(a)
    G_inv = np.linalg.inv(p * np.eye(J.shape[1]) + J.T @ J)
    kappa = p * math.sqrt(np.linalg.det(G_inv))
    v = omegas @ J  # (K, 2): J^T omega
    quad = p * np.einsum("ki,ij,kj->k", v, G_inv, v)
    return kappa * float(np.mean(np.exp(-4.0 * math.pi**2 * quad)))


# ---------------------------------------------------------------------------------------
# the gradient


def chi_cdf(k: float, dof: int) -> float:
    """P(|X| <= k) for X ~ N(0, I_dof): the regularised gamma P(dof / 2, k^2 / 2), by
    P(s + 1, x) = P(s, x) - x^s e^-x / Gamma(s + 1) from P(1/2, x) or P(1, x)."""
    x = 0.5 * k * k
    if dof % 2:
        s, p = 0.5, math.erf(k / math.sqrt(2.0))
    else:
        s, p = 1.0, 1.0 - math.exp(-x)
    while s < 0.5 * dof - 0.25:
        p -= math.exp(s * math.log(x) - x - math.lgamma(s + 1.0)) if x > 0 else 0.0
        s += 1.0
    return p


def omega_second_moment(
    dim: int,
    spectrum: str,
    frequency: float,
    direction=(1.0, 0.0, 0.0),
    angle: float = 0.5,
    band: float = 1.0,
) -> np.ndarray:
    """E[omega omega^T] (dim, dim) of the frequency distribution `omega_from_uniform` maps
    to, in closed form.

    |omega| = F0, except for `band` (F0 2^(b (u - 1/2)), u uniform:
    E|omega|^2 = F0^2 sinh(b ln 2) / (b ln 2)). In 3D: isotropic |omega|^2 I / 3;
    anisotropic F0^2 d d^T; hybrid (the circle normal to d) F0^2 (I - d d^T) / 2; spread
    (cos theta = z uniform on [cos alpha, 1]) F0^2 (E[1 - z^2] (I - d d^T) / 2 + E[z^2] d d^T)
    with E[z^2] = (1 + cos alpha + cos^2 alpha) / 3. In 2D (d the unit direction of
    direction.xy, e its normal): isotropic |omega|^2 I / 2; anisotropic F0^2 d d^T; hybrid
    F0^2 e e^T; spread (theta uniform within alpha of d) F0^2 (E[cos^2] d d^T + E[sin^2] e e^T)
    with E[cos^2] = 1/2 + sin(2 alpha) / (4 alpha).
    """
    d = np.asarray(direction, dtype=np.float64)[:dim]
    d = d / np.linalg.norm(d)
    f2 = frequency * frequency
    eye = np.eye(dim)
    dd = np.outer(d, d)
    if spectrum in ("isotropic", "band"):
        m2 = f2
        if spectrum == "band" and band > 0:
            x = band * math.log(2.0)
            m2 = f2 * math.sinh(x) / x
        return m2 * eye / dim
    if spectrum == "anisotropic":
        return f2 * dd
    if dim == 3:
        if spectrum == "hybrid":
            return f2 * (eye - dd) / 2.0
        if spectrum == "spread":
            c = math.cos(angle)
            z2 = (1.0 + c + c * c) / 3.0
            return f2 * ((1.0 - z2) * (eye - dd) / 2.0 + z2 * dd)
    else:
        e = np.array([-d[1], d[0]])
        ee = np.outer(e, e)
        if spectrum == "hybrid":
            return f2 * ee
        if spectrum == "spread":
            c2 = 1.0 if angle == 0 else 0.5 + math.sin(2.0 * angle) / (4.0 * angle)
            return f2 * (c2 * dd + (1.0 - c2) * ee)
    # GaborNoise checked the spectrum: another one here is a bug, not bad input
    raise RuntimeError(f"unknown spectrum {spectrum!r}")


def gradient_covariance(
    lam: float, a: float, omega_moment: np.ndarray, truncation: float | None = None
) -> np.ndarray:
    """E[grad n grad n^T] of the unfiltered noise, (n, n).

    By Campbell's theorem it is lambda times the integral of the phase-averaged
    grad g grad g^T of one kernel g = exp(-pi a^2 |x|^2) cos(2 pi omega.x + phi) (Eqn 5):
    grad g = exp(-pi a^2 |x|^2) [-2 pi a^2 x cos - 2 pi omega sin], the cross term
    averages out over phi, and the integrals of the Gaussian exp(-2 pi a^2 |x|^2) (of
    variance s^2 = 1 / (4 pi a^2) per axis) against 1 and x x^T give
    sigma_n^2 (pi a^2 I + 4 pi^2 E[omega omega^T]), sigma_n^2 the variance (Eqn 8, 11).
    Its trace, E|grad n|^2 = sigma_n^2 (n pi a^2 + 4 pi^2 E|omega|^2), is
    4 pi^2 * integral of |xi|^2 S(xi) over xi with S of Eqns 9, 12 (two Gaussians of
    variance a^2 / (4 pi) per axis at +-omega: E|xi|^2 = |omega|^2 + n a^2 / (4 pi)).

    `truncation` t: the kernels cut where exp(-pi a^2 |x|^2) < t keep, of the omega part,
    the fraction `truncation_loss` keeps of the variance (the chi_n distribution's mass
    within r / s = 2 sqrt(-ln t)), and of the x part the chi_(n+2) mass (|x|^2 weights it).
    """
    m = np.asarray(omega_moment, dtype=np.float64)
    n = m.shape[0]
    var = noise_variance(lam, a, n)
    keep_x = keep_w = 1.0
    if truncation is not None:
        k = 2.0 * math.sqrt(-math.log(truncation))
        keep_w, keep_x = chi_cdf(k, n), chi_cdf(k, n + 2)
    return var * (math.pi * a * a * keep_x * np.eye(n) + 4.0 * math.pi**2 * keep_w * m)


def tangential_variance(covariance3: np.ndarray, normal=None) -> float:
    """E|P_n g|^2 for a 3D gradient of covariance Sigma: tr(P_n Sigma P_n), P_n = I - n n^T;
    with no normal the mean over normals uniform on the sphere, (2 / 3) tr Sigma."""
    sigma = np.asarray(covariance3, dtype=np.float64)
    if normal is None:
        return float(2.0 / 3.0 * np.trace(sigma))
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    p = np.eye(3) - np.outer(n, n)
    return float(np.trace(p @ sigma @ p))


def sphere_points(count: int) -> np.ndarray:
    """`count` nearly uniform unit vectors (a Fibonacci lattice), (count, 3)."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)

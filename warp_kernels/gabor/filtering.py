"""Analytic filtering of the Gabor kernels by a Gaussian footprint, and the support the
filtered kernels reach.

Every kernel convolved with the pixel filter N(0, J J^T) is again a Gabor kernel (Eqn 16;
`analytic.filtered_kernel` derives it), written through the 2x2 G = p I + J^T J with
Woodbury so that a rank-2 footprint in 3D is never inverted (`GaborFilter`). The filter
also bounds the support: its bounding box and sphere, the plane of a flat support, and a
weight that fades the noise out where the filter leaves nothing of it
(`gabor_energy_bound`, `tests/test_gabor_filter.py`).
"""

from __future__ import annotations

from typing import Any

import warp as wp

from ..turns import sincos_turns
from .impulses import (
    MODE_PLANAR,
    SPECTRUM_ANISOTROPIC,
    SPECTRUM_BAND,
    SPECTRUM_ISOTROPIC,
    GaborParams,
)


@wp.struct
class GaborFilter:
    """A footprint reduced to what the per-impulse loop needs (unfiltered: R = I, K = 0).

    Every filtered term is c exp(-x^T C^-1 x / 2) cos(2 pi omega'.x + phi) with
    C^-1 = (I - J G^-1 J^T) / p and omega' = (I - J G^-1 J^T) omega (Eqn 16 with
    Woodbury, G = p I + J^T J), and c = kappa exp(-2 pi^2 p omega^T J G^-1 J^T omega).
    All three are forms of the one symmetric H = J G^-1 J^T, so the loop keeps R = I - H
    and K = -2 pi^2 p H: one product R d gives both the Gaussian's q p = d.(R d) and the
    filtered phase omega'.d = omega.(R d) (R is symmetric), and c / kappa is exp of the
    form omega^T K omega. Symmetric 3x3 matrices are kept as their diagonal and their
    off-diagonal (xy, xz, yz); K's off-diagonal is doubled, as its form wants it.
    """

    r_diag: wp.vec3
    r_off: wp.vec3
    k_diag: wp.vec3
    k_off2: wp.vec3
    kappa: float  # sqrt(det P / det C)
    weight: float  # fade to zero where the filtered noise is negligible
    half: wp.vec3  # half extents of the support's bounding box, world units
    reach2: float  # squared radius of the support's bounding sphere


@wp.func
def gabor_energy_bound(prm: GaborParams, alpha_min: float, quad_aniso: float, mode: int) -> float:
    # upper bound of E_omega[exp(-4 pi^2 omega^T M omega)], M = P - P C^-1 P (Eqn 16):
    # M's smallest non-zero eigenvalue is p alpha / (p + alpha), alpha from J^T J
    if prm.spectrum == SPECTRUM_ANISOTROPIC:
        return wp.exp(-4.0 * wp.pi * wp.pi * quad_aniso)
    m = prm.p * alpha_min / (prm.p + alpha_min)
    beta = 4.0 * wp.pi * wp.pi * prm.freq_min * prm.freq_min * m
    if mode == MODE_PLANAR:
        return wp.exp(-beta)
    if prm.spectrum == SPECTRUM_ISOTROPIC or prm.spectrum == SPECTRUM_BAND:
        # uniform directions, M null along one axis: E <= int_0^1 exp(-beta (1 - z^2)) dz
        # (a Dawson integral), bounded by (1 - e^-beta) / beta and, 4% above it for
        # beta >= 2, by its asymptotic series (1 + 1/2beta + 3/4beta^2) / 2beta
        if beta < 1.0e-6:
            return 1.0
        ib = 1.0 / beta
        series = 1.04 * ib * (0.5 + ib * (0.25 + 0.375 * ib))
        return wp.min((1.0 - wp.exp(-beta)) * ib, series)
    return 1.0


@wp.func
def gabor_footprint(prm: GaborParams, j0: wp.vec3, j1: wp.vec3, mode: int) -> GaborFilter:
    # G = p I + J^T J, kappa = p / sqrt(det G) = sqrt(det P / det C)
    a00 = wp.dot(j0, j0)
    a01 = wp.dot(j0, j1)
    a11 = wp.dot(j1, j1)
    g = wp.mat22(prm.p + a00, a01, a01, prm.p + a11)
    det = wp.determinant(g)
    g_inv = wp.inverse(g)
    f = GaborFilter()
    f.kappa = prm.p / wp.sqrt(det)
    # H = J G^-1 J^T = j0 b0^T + j1 b1^T with (b0, b1) = (j0, j1) G^-1 (G^-1 symmetric)
    b0 = j0 * g_inv[0, 0] + j1 * g_inv[0, 1]
    b1 = j0 * g_inv[0, 1] + j1 * g_inv[1, 1]
    h_diag = wp.cw_mul(j0, b0) + wp.cw_mul(j1, b1)
    h_off = wp.vec3(
        j0[0] * b0[1] + j1[0] * b1[1],
        j0[0] * b0[2] + j1[0] * b1[2],
        j0[1] * b0[2] + j1[1] * b1[2],
    )
    f.r_diag = wp.vec3(1.0) - h_diag
    f.r_off = -h_off
    k = -2.0 * wp.pi * wp.pi * prm.p
    f.k_diag = h_diag * k
    f.k_off2 = h_off * (2.0 * k)
    # how much of the noise survives the filter (analytic.filtered_variance_ratio)
    half_tr = 0.5 * (a00 + a11)
    disc = wp.sqrt(wp.max(0.0, half_tr * half_tr - (a00 * a11 - a01 * a01)))
    f.reach2 = prm.q_max * (prm.p + half_tr + disc)
    alpha_min = wp.max(0.0, half_tr - disc)
    v = wp.vec2(wp.dot(j0, prm.direction), wp.dot(j1, prm.direction)) * prm.frequency
    quad = prm.p * wp.dot(v, g_inv * v)
    ratio = wp.sqrt(f.kappa * gabor_energy_bound(prm, alpha_min, quad, mode))
    f.weight = wp.smoothstep(prm.truncation, 2.0 * prm.truncation, ratio)
    # bounding box of x^T C^-1 x <= q_max, C = p I + J J^T
    f.half = wp.vec3(
        wp.sqrt(prm.q_max * (prm.p + j0[0] * j0[0] + j1[0] * j1[0])),
        wp.sqrt(prm.q_max * (prm.p + j0[1] * j0[1] + j1[1] * j1[1])),
        wp.sqrt(prm.q_max * (prm.p + j0[2] * j0[2] + j1[2] * j1[2])),
    )
    return f


@wp.func
def gabor_sym_mul(diag: wp.vec3, off: wp.vec3, v: wp.vec3) -> wp.vec3:
    # S v for the symmetric S of diagonal `diag` and off-diagonal (xy, xz, yz) `off`
    return wp.vec3(
        diag[0] * v[0] + off[0] * v[1] + off[1] * v[2],
        off[0] * v[0] + diag[1] * v[1] + off[2] * v[2],
        off[1] * v[0] + off[2] * v[1] + diag[2] * v[2],
    )


@wp.func
def gabor_sym_mul(diag: wp.vec3, off: wp.vec3, v: wp.vec2) -> wp.vec2:  # noqa: F811
    # Warp's overload for planar points: S's xy block (a planar footprint has no z part)
    return wp.vec2(diag[0] * v[0] + off[0] * v[1], off[0] * v[0] + diag[1] * v[1])


@wp.func
def gabor_sym_form(diag: wp.vec3, off2: wp.vec3, u: wp.vec3) -> float:
    # u^T S u, S of diagonal `diag` and doubled off-diagonal `off2`: nine operations
    return (
        u[0] * (diag[0] * u[0] + off2[0] * u[1] + off2[1] * u[2])
        + u[1] * (diag[1] * u[1] + off2[2] * u[2])
        + diag[2] * u[2] * u[2]
    )


@wp.func
def gabor_sym_form(diag: wp.vec3, off2: wp.vec3, u: wp.vec2) -> float:  # noqa: F811
    # the planar overload
    return u[0] * (diag[0] * u[0] + off2[0] * u[1]) + diag[1] * u[1] * u[1]


@wp.func
def gabor_term_gradient(rd: Any, omega_f: Any, amplitude: float, theta: float, inv_p: float):
    # d/dx of amplitude cos(2 pi theta), amplitude = c exp(-q / 2) with q = x^T C^-1 x and
    # theta = omega'.x + phase (turns): dq/dx = 2 C^-1 x = 2 (R d) / p and dtheta/dx =
    # omega', so the term's gradient is amplitude [-(R d / p) cos - 2 pi omega' sin]. The
    # filtered kernel is the kernel convolved with the filter, so this is also the filtered
    # gradient.
    cs = sincos_turns(theta)
    return amplitude * ((-cs[0] * inv_p) * rd - (2.0 * wp.pi * cs[1]) * omega_f)


@wp.func
def gabor_cell_range(f: float, half: float, inv_cell: float) -> wp.vec2i:
    return wp.vec2i(int(wp.floor(f - half * inv_cell)), int(wp.floor(f + half * inv_cell)))


@wp.func
def gabor_box_cells(rx: wp.vec2i, ry: wp.vec2i, rz: wp.vec2i) -> float:
    return float(rx[1] - rx[0] + 1) * float(ry[1] - ry[0] + 1) * float(rz[1] - rz[0] + 1)


@wp.func
def gabor_plane_reach(prm: GaborParams, j0: wp.vec3, j1: wp.vec3) -> wp.vec4:
    # the support of a rank-2 footprint is a flat ellipsoid: along J0 x J1 it reaches only
    # sqrt(q_max p) = r, so cells farther from its plane than r + half a diagonal hold
    # nothing. Returns (normal, reach); reach is huge when there is no such plane.
    n = wp.cross(j0, j1)
    ln = wp.length(n)
    if ln <= 1.0e-12 * (wp.dot(j0, j0) + wp.dot(j1, j1)) or ln == 0.0:
        return wp.vec4(0.0, 0.0, 0.0, 1.0e30)
    n = n / ln
    return wp.vec4(n[0], n[1], n[2], prm.slab_reach)

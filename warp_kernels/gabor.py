"""Filtered random-phase Gabor noise as Warp kernels: planar, solid and surface.

Lagae & Drettakis, "Filtering Solid Gabor Noise" (SIGGRAPH 2011) and its supplement
(report CW605), cited as "Eqn N". The noise is a sum of phase-augmented Gabor kernels
g(x; a, omega, phi) = exp(-pi a^2 |x|^2) cos(2 pi omega.x + phi) (Eqn 5) over a Poisson
process of density lambda with phases uniform in [0, 2 pi) (Eqn 10), evaluated by sparse
convolution: space is cut into cells of size >= the kernel radius r, each cell's impulses
are drawn from a PRNG seeded by a hash of its integer coordinates, and a point sums the
impulses of the cells its (filtered) kernels can reach.

Filtering convolves every kernel with a Gaussian pixel filter N(0, J J^T). The result is
again a Gabor kernel (`analytic.filtered_kernel` derives it):
c exp(-x^T C^-1 x / 2) cos(2 pi omega'.x + phi) with C = p I + J J^T. Every matrix there
is written through the 2x2 G = p I + J^T J (Eqn 16 with Woodbury), so the rank-2 Sigma_f
of a surface footprint in 3D is never inverted.

Outputs (`noise.OUTPUTS`). The noise is Re z of the complex noise
z(x) = sum_i exp(-pi a^2 |x - x_i|^2) exp(i (2 pi omega_i.(x - x_i) + phi_i)). The filter
is a convolution with the real Gaussian N(0, J J^T), linear, so it applies to z term by
term, and a complex kernel filters to c exp(-q / 2) exp(i (2 pi omega'.x + phi)) with the
very c, C and omega' of the real one (the real derivation only uses cos = Re exp(i .)).
So the filtered value and quadrature are Re and Im of one filtered z, and the phase and
intensity, non-linear in z, are read off it: arg(F z) and |F z|, not F arg z (which has
no meaning across the branch cut) nor F |z|. What that does:
- the intensity fades: |F z| <= F |z| (triangle inequality), and its mean square is 2
  sigma^2 times the filtered variance ratio (`filtered_variance_ratio`), so it goes to 0
  with the value where the footprint spans many wavelengths;
- the phase does not fade: the phi_i are uniform and independent, so z exp(i alpha) has
  the law of z and arg(F z) stays uniform on (-pi, pi]; it becomes the phase of a weaker
  sum, whose kernels are damped by c_i = kappa exp(-2 pi^2 omega^T M omega) (most for
  frequencies along the footprint, Eqn 16's M) and whose frequencies move to
  omega_i' = C^-1 P omega_i; where |F z| is small it is ill-conditioned, as the
  unfiltered phase is near the noise's zeros;
- the phasor profiles (Tricard et al. 2019) are functions of that phase: `sine` =
  Im(F z) / |F z| is continuous where F z != 0, `square` and `sawtooth` keep their jumps
  (the filter band-limits z, not a profile of its phase).
The gradient is that of the filtered value, d/dx (F n) = F (d n / dx): the derivative of
each filtered term's closed form (`gabor_term_gradient`). Each output kind is its own
kernel variant (`gabor_kernel(mode, kind)`), sharing the value's amplitudes and phases.
"""

from __future__ import annotations

import math
import sys
import threading
from collections import OrderedDict
from typing import Any

import numpy as np
import warp as wp

from . import _runtime, analytic, coherence
from .args import (
    MIN_NORMAL_LENGTH,
    MODES,
    VALUE_ERRORS,
    check_array,
    check_choice,
    check_float,
    check_inputs,
    check_mode,
    check_seed,
    fold_seed,
)
from .noise import OUTPUTS, PHASOR_OUTPUTS, SCALAR_OUTPUTS, check_output, output_width

# Modes and spectra as the kernels see them. A mode picks a kernel variant at compile time
# (`gabor_kernel`); a spectrum is a per-noise value in GaborParams.
MODE_PLANAR = wp.constant(MODES.index("planar"))
MODE_SOLID = wp.constant(MODES.index("solid"))
MODE_SURFACE = wp.constant(MODES.index("surface"))
SPECTRUM_ISOTROPIC = wp.constant(0)
SPECTRUM_ANISOTROPIC = wp.constant(1)
SPECTRUM_HYBRID = wp.constant(2)
SPECTRUM_BAND = wp.constant(3)
SPECTRUM_SPREAD = wp.constant(4)
SPECTRUM_IDS = {
    "isotropic": SPECTRUM_ISOTROPIC,
    "anisotropic": SPECTRUM_ANISOTROPIC,
    "hybrid": SPECTRUM_HYBRID,
    "band": SPECTRUM_BAND,
    "spread": SPECTRUM_SPREAD,
}
assert tuple(SPECTRUM_IDS) == analytic.SPECTRA
# what a kernel variant sums (`gabor_kernel`'s second parameter): the value Re z, the
# complex noise z = (Re z, Im z), or the gradient of the value
KIND_VALUE = 0
KIND_COMPLEX = 1
KIND_GRADIENT = 2
KINDS = ("value", "complex", "gradient")
# the scalar outputs by number, as `gabor_phasor_output` reads them (noise.SCALAR_OUTPUTS)
OUTPUT_VALUE = wp.constant(0)
OUTPUT_QUADRATURE = wp.constant(1)
OUTPUT_PHASE = wp.constant(2)
OUTPUT_INTENSITY = wp.constant(3)
OUTPUT_SINE = wp.constant(4)
OUTPUT_SQUARE = wp.constant(5)
OUTPUT_SAWTOOTH = wp.constant(6)
assert SCALAR_OUTPUTS == ("value", "quadrature", "phase", "intensity", "sine", "square", "sawtooth")
# Past this many cells in one point's neighbourhood the filtered noise is dropped (value
# 0): only footprints hundreds of cells wide get there, where c is negligible for every
# spectrum but the most degenerate (tests/test_gabor_filter.py measures it).
MAX_BOX_CELLS = 1 << 16
# points per chunk of evaluate() on CUDA: copies of one chunk overlap the kernel of another
EVAL_CHUNK = 1 << 20
TWO_PI = 2.0 * math.pi
# the per-cell and per-impulse generator: s -> a s + c mod 2^32, and its 2- and 3-step jumps
LCG_A = wp.constant(wp.uint32(1664525))
LCG_C = wp.constant(wp.uint32(1013904223))
LCG_A2 = wp.constant(wp.uint32(389569705))  # a^2
LCG_C2 = wp.constant(wp.uint32(1196435762))  # c (a + 1)
LCG_A3 = wp.constant(wp.uint32(2940799637))  # a^3
LCG_C3 = wp.constant(wp.uint32(3519870697))  # c (a^2 + a + 1)
UNIT_24 = wp.constant(1.0 / 16777216.0)
IMPULSE_KEY = wp.constant(wp.uint32(0x9E3779B9))  # 2^32 / golden ratio: spreads m's bits

# no adjoints (nothing is differentiated); fast intrinsics on CUDA
wp.set_module_options({"enable_backward": False, "fast_math": True})


@wp.struct
class GaborParams:
    p: float  # 1 / (2 pi a^2): exp(-pi a^2 |x|^2) = exp(-|x|^2 / 2p)
    inv_p: float
    frequency: float
    freq_min: float  # smallest |omega| of the spectrum
    spectrum: int  # SPECTRUM_*
    direction: wp.vec3
    frame_u: wp.vec3  # (frame_u, frame_v, direction) is orthonormal
    frame_v: wp.vec3
    base_angle: float  # angle of direction.xy, for planar spectra
    direction2: wp.vec2  # direction.xy, normalised
    angle: float
    cos_angle: float
    band: float  # octaves of the `band` spectrum
    cell: wp.vec3
    inv_cell: wp.vec3
    period_cells: wp.vec3i  # 0 on an axis that does not repeat
    cell_mean: float  # expected impulses per cell: lambda * cell volume
    # the Poisson CDF at k = 0..3 and 4..7 and p_7 (`poisson_cdf_head`): most counts are
    # read off these 8 numbers without a loop
    cdf_lo: wp.vec4
    cdf_hi: wp.vec4
    p_7: float
    q_max: float  # -2 ln t: a kernel is cut where x^T C^-1 x exceeds it
    q_max_p: float  # q_max p: the same cut on q p = d.(R d), which the loop computes
    neg_half_inv_p: float  # -1 / 2p: exp(-q / 2) = exp(neg_half_inv_p * q p)
    slab_reach: float  # r + half a cell diagonal: how far from a flat support a cell matters
    truncation: float
    seed: int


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


# ---------------------------------------------------------------------------------------
# hashing and impulses


@wp.func
def gabor_mix(h: wp.uint32) -> wp.uint32:
    # lowbias32 integer finaliser (C. Wellons): full avalanche, no short period
    h = h ^ (h >> wp.uint32(16))
    h = h * wp.uint32(0x21F0AAAD)
    h = h ^ (h >> wp.uint32(15))
    h = h * wp.uint32(0x735A2D97)
    h = h ^ (h >> wp.uint32(15))
    return h


@wp.func
def gabor_wrap(i: int, n: int) -> int:
    if n <= 0:
        return i
    r = i % n
    if r < 0:
        r = r + n
    return r


@wp.func
def gabor_hash_step(h: wp.uint32, i: int, n: int) -> wp.uint32:
    # one coordinate (wrapped to its period) into the hash
    return gabor_mix(h ^ wp.uint32(gabor_wrap(i, n)))


@wp.func
def gabor_cell_hash(prm: GaborParams, i: int, j: int, k: int) -> wp.uint32:
    # the one hash of a cell: its count and every stream of its impulses derive from it.
    # The kernels take the steps one loop level at a time (a row's i once, not per cell).
    h = gabor_hash_step(wp.uint32(prm.seed), i, prm.period_cells[0])
    h = gabor_hash_step(h, j, prm.period_cells[1])
    return gabor_hash_step(h, k, prm.period_cells[2])


@wp.func
def gabor_lcg(s: wp.uint32) -> wp.uint32:
    # one step of a 32-bit LCG (Numerical Recipes' constants): the cheap generator of the
    # few numbers a cell or an impulse needs after its hash
    return s * LCG_A + LCG_C


@wp.func
def gabor_unit(s: wp.uint32) -> float:
    # the top 24 bits, the LCG's good ones, as a float in [0, 1)
    return float(s >> wp.uint32(8)) * UNIT_24


@wp.func
def gabor_cell_count(prm: GaborParams, h: wp.uint32) -> int:
    # Poisson count by inversion of its CDF, one random number: the number of CDF values
    # below u. The first 8 are parameters (`poisson_cdf_head`), so a count below 7 is a
    # binary search of three comparisons (no loop, no division); from 7 on the count goes
    # on with the recurrence p_k = p_(k-1) mean / k, as every count once did.
    if prm.cell_mean >= 10.0:
        state = wp.rand_init(wp.int32(h))
        return wp.int32(wp.poisson(state, prm.cell_mean))
    u = gabor_unit(h)
    lo = prm.cdf_lo
    hi = prm.cdf_hi
    upper = u > lo[3]
    k = wp.where(upper, 4, 0)
    two = u > wp.where(upper, hi[1], lo[1])
    k = k + wp.where(two, 2, 0)
    cut = wp.where(upper, wp.where(two, hi[2], hi[0]), wp.where(two, lo[2], lo[0]))
    k = k + wp.where(u > cut, 1, 0)
    if k < 7 or u <= hi[3]:
        return k
    n = int(7)
    pk = float(prm.p_7)
    cdf = float(hi[3])
    while u > cdf and n < 64:
        n += 1
        pk = pk * (prm.cell_mean / float(n))  # the division is off the chain through pk
        cdf = cdf + pk
    return n


@wp.func
def gabor_cell_dist2(frac: wp.vec3, offset: wp.vec3, cell: wp.vec3) -> float:
    # squared distance from the point to the cell [offset, offset + 1) (cell units in)
    lo = offset - frac
    hi = frac - offset - wp.vec3(1.0)
    d = wp.cw_mul(wp.max(wp.max(lo, hi), wp.vec3(0.0)), cell)
    return wp.dot(d, d)


@wp.func
def gabor_one_two(s: wp.uint32) -> float:
    # the top 23 bits as the mantissa of a float in [1, 2): two integer operations, no
    # conversion (the same number as the top 24 bits' in [0, 1), + 1, to 2^-24)
    return wp.cast((s >> wp.uint32(9)) | wp.uint32(0x3F800000), float)


@wp.func
def gabor_position(s: wp.uint32):
    # the next impulse's position in its cell as b in [1, 2)^3 (the position is
    # (b - 1) cell) and the stream after it: three LCG steps at once (a, a^2, a^3
    # jump-ahead), so they do not wait on each other
    s1 = s * LCG_A + LCG_C
    s2 = s * LCG_A2 + LCG_C2
    s3 = s * LCG_A3 + LCG_C3
    return wp.vec3(gabor_one_two(s1), gabor_one_two(s2), gabor_one_two(s3)), s3


@wp.func
def gabor_position2(s: wp.uint32):
    # as gabor_position, two numbers (planar)
    s1 = s * LCG_A + LCG_C
    s2 = s * LCG_A2 + LCG_C2
    return wp.vec2(gabor_one_two(s1), gabor_one_two(s2)), s2


@wp.func
def gabor_impulse_stream(h: wp.uint32, m: int) -> wp.uint32:
    # impulse m's own stream, so that its frequency and phase are drawn only for impulses
    # inside the support: a hash of (cell hash, m), then LCG steps
    return gabor_mix(h ^ (wp.uint32(m + 1) * IMPULSE_KEY))


@wp.func
def gabor_unit_disk(s: wp.uint32):
    # (x, y, x^2 + y^2) of a uniform point of the unit disk, by rejection, and the stream
    # after it: (x, y) / |(x, y)| is a uniform direction without trigonometry
    x = float(0.0)
    y = float(0.0)
    rr = float(2.0)
    while rr > 1.0 or rr < 1.0e-12:
        s = gabor_lcg(s)
        x = 2.0 * gabor_unit(s) - 1.0
        s = gabor_lcg(s)
        y = 2.0 * gabor_unit(s) - 1.0
        rr = x * x + y * y
    return wp.vec3(x, y, rr), s


@wp.func
def gabor_impulse3(prm: GaborParams, h: wp.uint32, m: int) -> wp.vec4:
    # frequency and phase (omega, phi / 2 pi) of impulse m of a cell; same distributions as
    # analytic.omega_from_uniform, drawn without trigonometry
    s = gabor_impulse_stream(h, m)
    phase = gabor_unit(s)  # in turns
    mag = prm.frequency
    if prm.spectrum == SPECTRUM_BAND:
        s = gabor_lcg(s)
        mag = prm.frequency * wp.pow(2.0, prm.band * (gabor_unit(s) - 0.5))
    w = prm.direction
    if prm.spectrum != SPECTRUM_ANISOTROPIC:
        disk, s = gabor_unit_disk(s)
        x = disk[0]
        y = disk[1]
        rr = disk[2]
        if prm.spectrum == SPECTRUM_HYBRID:
            # hybrid: the circle perpendicular to `direction`
            w = (x * prm.frame_u + y * prm.frame_v) / wp.sqrt(rr)
        elif prm.spectrum == SPECTRUM_SPREAD:
            # spread: uniform on the cap around `direction`, cos theta uniform
            s = gabor_lcg(s)
            z = 1.0 - gabor_unit(s) * (1.0 - prm.cos_angle)
            t = wp.sqrt(wp.max(0.0, 1.0 - z * z) / rr)
            w = x * t * prm.frame_u + y * t * prm.frame_v + z * prm.direction
        else:
            # isotropic, band: uniform on the sphere (Marsaglia 1972)
            t = 2.0 * wp.sqrt(1.0 - rr)
            w = wp.vec3(x * t, y * t, 1.0 - 2.0 * rr)
    w = w * mag
    return wp.vec4(w[0], w[1], w[2], phase)


@wp.func
def gabor_impulse2(prm: GaborParams, h: wp.uint32, m: int) -> wp.vec3:
    # (omega, phi) of a planar impulse, as gabor_impulse3
    s = gabor_impulse_stream(h, m)
    phase = gabor_unit(s)  # in turns
    mag = prm.frequency
    if prm.spectrum == SPECTRUM_BAND:
        s = gabor_lcg(s)
        mag = prm.frequency * wp.pow(2.0, prm.band * (gabor_unit(s) - 0.5))
    w = prm.direction2
    if prm.spectrum == SPECTRUM_HYBRID:
        # hybrid: the two frequencies perpendicular to `direction`
        w = wp.vec2(-w[1], w[0])
        s = gabor_lcg(s)
        if gabor_unit(s) < 0.5:
            w = -w
    elif prm.spectrum == SPECTRUM_SPREAD:
        s = gabor_lcg(s)
        theta = prm.base_angle + prm.angle * (2.0 * gabor_unit(s) - 1.0)
        w = wp.vec2(wp.cos(theta), wp.sin(theta))
    elif prm.spectrum != SPECTRUM_ANISOTROPIC:
        disk, s = gabor_unit_disk(s)
        w = wp.vec2(disk[0], disk[1]) / wp.sqrt(disk[2])
    w = w * mag
    return wp.vec3(w[0], w[1], phase)


# ---------------------------------------------------------------------------------------
# the footprint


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
def gabor_cos_turns(t: float) -> float:
    # cos(2 pi t): t - rint(t) in [-1/2, 1/2], then cos(2 pi a) = -cos(2 pi (1/2 - a)) to
    # [0, 1/4], where a polynomial in a^2 (fitted to it, Chebyshev-weighted) is within
    # 1.4e-7 of it in float32: no library call, no branch
    a = wp.abs(t - wp.rint(t))
    far = a > 0.25
    a = wp.where(far, 0.5 - a, a)
    z = a * a
    c = 1.0 + z * (
        -19.73920855 + z * (64.93934655 + z * (-85.4535682 + z * (60.14395234 - z * 24.98183617)))
    )
    return wp.where(far, -c, c)


@wp.func
def gabor_sincos_turns(t: float) -> wp.vec2:
    # (cos, sin)(2 pi t): the cosine exactly as gabor_cos_turns computes it (the same
    # reduction and polynomial, so Re z is the value's very number); the sine from
    # sin(2 pi a) = sin(2 pi (1/2 - a)) on the far half and a polynomial a P(a^2) on
    # [0, 1/4] (fitted, Chebyshev-weighted: 4e-9 off, 2e-7 in float32), sign of t - rint(t)
    r = t - wp.rint(t)
    a = wp.abs(r)
    far = a > 0.25
    a = wp.where(far, 0.5 - a, a)
    z = a * a
    c = 1.0 + z * (
        -19.73920855 + z * (64.93934655 + z * (-85.4535682 + z * (60.14395234 - z * 24.98183617)))
    )
    s = a * (
        6.28318519 + z * (-41.34166013 + z * (81.60126763 + z * (-76.55502809 + z * 39.57223222)))
    )
    return wp.vec2(wp.where(far, -c, c), wp.where(r < 0.0, -s, s))


@wp.func
def gabor_term_gradient(rd: Any, omega_f: Any, amplitude: float, theta: float, inv_p: float):
    # d/dx of amplitude cos(2 pi theta), amplitude = c exp(-q / 2) with q = x^T C^-1 x and
    # theta = omega'.x + phase (turns): dq/dx = 2 C^-1 x = 2 (R d) / p and dtheta/dx =
    # omega', so the term's gradient is amplitude [-(R d / p) cos - 2 pi omega' sin]. The
    # filtered kernel is the kernel convolved with the filter, so this is also the filtered
    # gradient.
    cs = gabor_sincos_turns(theta)
    return amplitude * ((-cs[0] * inv_p) * rd - (2.0 * wp.pi * cs[1]) * omega_f)


@wp.func
def gabor_phasor_output(z: wp.vec2, output: int) -> float:
    # a scalar output of the complex noise z = (Re, Im): noise.phasor_output's twin
    re = z[0]
    im = z[1]
    if output == OUTPUT_VALUE:
        return re
    if output == OUTPUT_QUADRATURE:
        return im
    r = wp.sqrt(re * re + im * im)
    if output == OUTPUT_INTENSITY:
        return r
    if output == OUTPUT_SQUARE:
        if im >= 0.0:
            return 1.0
        return -1.0
    if output == OUTPUT_SINE:
        if r == 0.0:
            return 0.0
        return im / r
    phase = float(0.0)
    if r != 0.0:
        phase = wp.atan2(im, re)
    if phase <= -wp.pi:
        phase = wp.pi  # atan2(-0, x < 0) = -pi: the range is (-pi, pi]
    if output == OUTPUT_SAWTOOTH:
        return phase / wp.pi
    return phase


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


@wp.func
def gabor_tangent_frame(n: wp.vec3):
    # (t1, t2, n) orthonormal (Duff et al. 2017), the same as analytic.tangent_frame
    sign = 1.0
    if n[2] < 0.0:
        sign = -1.0
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    t1 = wp.vec3(1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0])
    t2 = wp.vec3(b, sign + n[1] * n[1] * a, -n[1])
    return t1, t2


# ---------------------------------------------------------------------------------------
# kernels: one cell loop, specialised per mode


def gabor_kernel(
    mode: int,
    kind: int = KIND_VALUE,
    filtered: bool = True,
    name: str | None = None,
    defer: int = 0,
    drain: str = "layer",
    **options,
):
    """The noise kernel of one mode (MODE_*) and kind (KIND_*), generated from the one cell
    loop below.

    `wp.static` keeps only the mode's lines, so each variant compiles as a hand-written
    kernel would. What differs between modes is the footprint and the cells, not the
    impulse's term:
    - surface mode slices every kernel with the tangent plane (Sec. 2, Eqn 2): the slice
      weight w^s = exp(-pi a^2 dn^2) = exp(-dn^2 / 2p), the phase shift 2 pi dn (omega.n)
      and the sliced kernel's filtered form in the plane's coordinates xs add up, per
      impulse, to the solid kernel's filtered form with the footprint's tangential part
      J_t: with (t1, t2, n) orthonormal, C_3^-1 = n n^T / p + T C_2^-1 T^T, so
      d^T C_3^-1 d = dn^2 / p + xs^T C_2^-1 xs, omega'_3.d = omega^s'.xs + dn (omega.n),
      and G (hence c) is the same. So a surface point is a solid point whose footprint
      lost its normal part; unfiltered (J = 0) it is the solid noise at the point. The
      slice shows in the culling: the support is flat, r thick along n;
    - planar mode: z = 0, one layer of cells, two position numbers per impulse;
    - solid mode: a rank-2 footprint's support is flat too, along J0 x J1.

    `filtered` is fixed per variant too: an unfiltered point's q is |d|^2 / p and its
    phase omega.d, without the footprint's forms (its footprint arrays are not read).

    The kind picks what each impulse adds: its value (KIND_VALUE, written as float32), its
    complex kernel (KIND_COMPLEX, (Re, Im) as vec2) or its gradient (KIND_GRADIENT: vec3 in
    solid mode, vec2 in planar mode and, in surface mode, in the tangent coordinates
    (t1, t2): the world gradient of the sliced noise, projected once per point). The value
    and complex kinds share the amplitude and the phase, so Re z is the value's number.

    `defer` > 0 queues the accepted impulses (their R d, q p, cell hash and index, up to
    `defer` of them) and sums their terms afterwards, at the end of each x layer of cells
    (`drain="layer"`) or of the point (`drain="point"`), and whenever the queue is full.
    On a GPU a warp runs an impulse's term wherever any of its 32 lanes accepted that
    impulse; queued, it runs as many terms as its busiest lane has. The terms are summed
    in the order they were accepted, so the value is the same number unless the queue was
    full (an impulse summed at once then comes before the queued ones: a rounding-level
    difference).
    """
    assert drain in ("layer", "point")
    planar = mode == MODE_PLANAR
    surface = mode == MODE_SURFACE
    vec = wp.vec2 if planar else wp.vec3
    value = kind == KIND_VALUE
    phasor = kind == KIND_COMPLEX
    gradient = kind == KIND_GRADIENT
    if value:
        out_t = float
        acc_t = float
    elif phasor:
        out_t = wp.vec2
        acc_t = wp.vec2
    else:
        out_t = wp.vec3 if mode == MODE_SOLID else wp.vec2
        acc_t = wp.vec2 if planar else wp.vec3  # surface: world, projected at the end

    @wp.func
    def term(
        prm: GaborParams, f: GaborFilter, rd: Any, qp: float, h: wp.uint32, m: int, total: Any
    ):
        # impulse m of the cell with hash h, at x - x_i = d with rd = R d and q p = d.(R d)
        if wp.static(planar):
            imp2 = gabor_impulse2(prm, h, m)
            omega = wp.vec2(imp2[0], imp2[1])
            phase = imp2[2]
        else:
            imp = gabor_impulse3(prm, h, m)
            omega = wp.vec3(imp[0], imp[1], imp[2])
            phase = imp[3]
        # c / kappa exp(-q / 2) in one exponential; omega'.d = omega.(R d)
        e = qp * prm.neg_half_inv_p
        if wp.static(filtered):
            e = e + gabor_sym_form(f.k_diag, f.k_off2, omega)
        amplitude = wp.exp(e)
        theta = wp.dot(omega, rd) + phase  # in turns
        if wp.static(value):
            return total + amplitude * gabor_cos_turns(theta)
        elif wp.static(phasor):
            return total + amplitude * gabor_sincos_turns(theta)
        else:
            omega_f = omega
            if wp.static(filtered):
                omega_f = gabor_sym_mul(f.r_diag, f.r_off, omega)
            return total + gabor_term_gradient(rd, omega_f, amplitude, theta, prm.inv_p)

    queue_len = max(defer, 1)
    Rows = wp.types.matrix(shape=(queue_len, 4), dtype=wp.float32)  # R d, then q p
    Hashes = wp.types.vector(length=queue_len, dtype=wp.uint32)
    Indices = wp.types.vector(length=queue_len, dtype=wp.int32)

    deferred = defer > 0
    layer_drain = deferred and drain == "layer"

    def kernel(
        points: wp.array(dtype=vec),
        normals: wp.array(dtype=wp.vec3),  # surface mode only
        footprint_u: wp.array(dtype=vec),
        footprint_v: wp.array(dtype=vec),
        prm: GaborParams,
        max_cells: float,
        # outputs
        values: wp.array(dtype=out_t),
    ):
        tid = wp.tid()
        # the footprint, reduced to what the impulse loop needs
        plane_n = wp.vec3(0.0)
        plane_reach = float(1.0e30)
        t1 = wp.vec3(0.0)
        t2 = wp.vec3(0.0)
        if wp.static(surface):
            n = wp.normalize(normals[tid])
            t1, t2 = gabor_tangent_frame(n)
            # the footprint's tangential part, in world coordinates (its normal part, if
            # any, is dropped)
            j0 = wp.vec3(0.0)
            j1 = wp.vec3(0.0)
            if wp.static(filtered):
                ju = footprint_u[tid]
                jv = footprint_v[tid]
                j0 = t1 * wp.dot(t1, ju) + t2 * wp.dot(t2, ju)
                j1 = t1 * wp.dot(t1, jv) + t2 * wp.dot(t2, jv)
            f = gabor_footprint(prm, j0, j1, mode)
            # the slice reaches r along its normal, as a flat support does
            plane_n = n
            plane_reach = prm.slab_reach
        else:
            j0 = vec(0.0)
            j1 = vec(0.0)
            if wp.static(filtered):
                j0 = footprint_u[tid]
                j1 = footprint_v[tid]
            if wp.static(planar):
                f = gabor_footprint(
                    prm, wp.vec3(j0[0], j0[1], 0.0), wp.vec3(j1[0], j1[1], 0.0), mode
                )
            else:
                f = gabor_footprint(prm, j0, j1, mode)
                plane = gabor_plane_reach(prm, j0, j1)
                plane_n = wp.vec3(plane[0], plane[1], plane[2])
                plane_reach = plane[3]
        if f.weight <= 0.0:
            if wp.static(value):
                values[tid] = 0.0
            else:
                values[tid] = out_t(0.0)
            return
        # the point's cell and the box of cells its support reaches (planar: z = 0)
        x = points[tid]
        if wp.static(planar):
            xc = wp.vec3(x[0] * prm.inv_cell[0], x[1] * prm.inv_cell[1], 0.0)
        else:
            xc = wp.cw_mul(x, prm.inv_cell)
        base = wp.vec3(wp.floor(xc[0]), wp.floor(xc[1]), wp.floor(xc[2]))
        frac = xc - base
        bi = int(base[0])
        bj = int(base[1])
        bk = int(base[2])
        rx = gabor_cell_range(frac[0], f.half[0], prm.inv_cell[0])
        ry = gabor_cell_range(frac[1], f.half[1], prm.inv_cell[1])
        rz = wp.vec2i(0, 0)
        if wp.static(not planar):
            rz = gabor_cell_range(frac[2], f.half[2], prm.inv_cell[2])
        if gabor_box_cells(rx, ry, rz) > max_cells:
            if wp.static(value):
                values[tid] = 0.0
            else:
                values[tid] = out_t(0.0)
            return
        total = acc_t(0.0)
        if wp.static(deferred):
            rows = Rows()
            hashes = Hashes()
            indices = Indices()
            queued = int(0)
        seed = wp.uint32(prm.seed)
        for ci in range(rx[0], rx[1] + 1):
            h_i = gabor_hash_step(seed, bi + ci, prm.period_cells[0])
            for cj in range(ry[0], ry[1] + 1):
                h_ij = gabor_hash_step(h_i, bj + cj, prm.period_cells[1])
                for ck in range(rz[0], rz[1] + 1):
                    offset = wp.vec3(float(ci), float(cj), float(ck))
                    # cull cells beyond the support's bounding sphere ...
                    if gabor_cell_dist2(frac, offset, prm.cell) > f.reach2:
                        continue
                    # ... and beyond reach of a flat support's plane
                    if wp.static(not planar):
                        centre = wp.cw_mul(offset + wp.vec3(0.5) - frac, prm.cell)
                        if wp.abs(wp.dot(centre, plane_n)) > plane_reach:
                            continue
                    h = gabor_hash_step(h_ij, bk + ck, prm.period_cells[2])  # gabor_cell_hash
                    count = gabor_cell_count(prm, h)
                    # x - x_i = (frac - offset) cell - (b - 1) cell = corner - b cell:
                    # cell-relative, so float32 holds far from the origin
                    corner = wp.cw_mul(frac - offset + wp.vec3(1.0), prm.cell)
                    if wp.static(planar):
                        corner2 = wp.vec2(corner[0], corner[1])
                        cell2 = wp.vec2(prm.cell[0], prm.cell[1])
                    s = h  # positions: the cell's stream, 2 or 3 numbers an impulse
                    for m in range(count):
                        if wp.static(planar):
                            b2, s = gabor_position2(s)
                            d = corner2 - wp.cw_mul(b2, cell2)
                        else:
                            b, s = gabor_position(s)
                            d = corner - wp.cw_mul(b, prm.cell)
                        d2 = wp.dot(d, d)
                        if d2 > f.reach2:
                            continue  # outside the support's bounding sphere: no need for q
                        # q p = d^T (p C^-1) d = d.(R d); unfiltered R = I
                        rd = d
                        qp = d2
                        if wp.static(filtered):
                            rd = gabor_sym_mul(f.r_diag, f.r_off, d)
                            qp = wp.dot(d, rd)
                        if qp > prm.q_max_p:
                            continue
                        if wp.static(deferred):
                            if queued < wp.static(queue_len):
                                if wp.static(planar):
                                    rows[queued] = wp.vec4(rd[0], rd[1], 0.0, qp)
                                else:
                                    rows[queued] = wp.vec4(rd[0], rd[1], rd[2], qp)
                                hashes[queued] = h
                                indices[queued] = m
                                queued += 1
                            else:  # the queue is full: this one at once
                                total = term(prm, f, rd, qp, h, m, total)
                        else:
                            total = term(prm, f, rd, qp, h, m, total)
            # the queued terms, in the order they came: after each x layer, or the last
            if wp.static(deferred):
                if wp.static(layer_drain) or ci == rx[1]:
                    for e in range(queued):
                        row = rows[e]
                        if wp.static(planar):
                            rq = wp.vec2(row[0], row[1])
                        else:
                            rq = wp.vec3(row[0], row[1], row[2])
                        total = term(prm, f, rq, row[3], hashes[e], indices[e], total)
                    queued = 0
        scale = f.kappa * f.weight
        if wp.static(gradient and surface):
            values[tid] = wp.vec2(wp.dot(total, t1), wp.dot(total, t2)) * scale
        else:
            values[tid] = total * scale

    suffix = ("" if value else f"_{KINDS[kind]}") + ("_filtered" if filtered else "")
    if deferred:
        suffix += f"_defer{defer}{drain[0]}"
    # options: `wp.kernel`'s (launch bounds, register caps), for benchmarks of variants
    return wp.kernel(kernel, name=name or f"gabor_{MODES[mode]}{suffix}_kernel", **options)


def gabor_stage_kernel(planar: bool):
    """Checks one chunk of evaluate()'s inputs on the device and lays them out for
    `gabor_kernel`: the host copies the user's arrays as they are (points (m, d), normals
    (m, 3), footprint rows (m, 2d) = J row-major) and this pass does what `check_inputs`
    does with values=True, one flag per `args.VALUE_ERRORS` entry, plus the footprint's
    split into its columns. A flagged value is replaced by a harmless one (0, or the
    normal (0, 0, 1)) so that the noise kernel that follows only sees what it expects;
    the host raises after the chunk's results are back and returns none of them."""
    vec = wp.vec2 if planar else wp.vec3
    dim = 2 if planar else 3

    def kernel(
        points: wp.array(dtype=vec),  # checked in place
        normals: wp.array(dtype=wp.vec3),  # checked in place, surface mode only
        footprint_rows: wp.array2d(dtype=float),  # filtered only
        footprint_u: wp.array(dtype=vec),  # written: the footprint's columns
        footprint_v: wp.array(dtype=vec),
        surface: int,
        filtered: int,
        min_length: float,
        flags: wp.array(dtype=wp.int32),  # written: 1 where an input failed its test
    ):
        tid = wp.tid()
        if not wp.isfinite(points[tid]):
            flags[0] = 1
            points[tid] = vec(0.0)
        if surface != 0:
            n = normals[tid]
            if not wp.isfinite(n):
                flags[1] = 1
                normals[tid] = wp.vec3(0.0, 0.0, 1.0)
            elif wp.length(n) < min_length:
                flags[2] = 1
                normals[tid] = wp.vec3(0.0, 0.0, 1.0)
        if filtered != 0:
            # row k of J is (u_k, v_k)
            u = vec(0.0)
            v = vec(0.0)
            for k in range(dim):
                u[k] = footprint_rows[tid, 2 * k]
                v[k] = footprint_rows[tid, 2 * k + 1]
            if not (wp.isfinite(u) and wp.isfinite(v)):
                flags[3] = 1
                u = vec(0.0)
                v = vec(0.0)
            footprint_u[tid] = u
            footprint_v[tid] = v

    return wp.kernel(kernel, name=f"gabor_stage_{dim}d_kernel")


gabor_stage_planar_kernel = gabor_stage_kernel(True)
gabor_stage_kernel3 = gabor_stage_kernel(False)


def kernel_variants(**options) -> tuple:
    """Every kernel variant, by KIND_*, then MODE_*, then filtered (0, 1), each built by
    `gabor_kernel` with these options (`defer`, `drain`, `module`, ...)."""
    return tuple(
        tuple(
            tuple(gabor_kernel(mode, kind, bool(f), **options) for f in (0, 1)) for mode in range(3)
        )
        for kind in (KIND_VALUE, KIND_COMPLEX, KIND_GRADIENT)
    )


GABOR_KIND_KERNELS = kernel_variants()
assert (MODE_PLANAR, MODE_SOLID, MODE_SURFACE) == (0, 1, 2)
# the filtered surface kernel (value): what renders, bakes and the benchmarks run
gabor_surface_kernel = GABOR_KIND_KERNELS[KIND_VALUE][MODE_SURFACE][1]
# The same variants with their accepted impulses queued (`gabor_kernel`'s `defer`), so
# that a warp sums as many terms as its busiest lane accepted, not one for every impulse
# any of its lanes accepted (`benchmarks/lane_model.py`, unfiltered: 23 against 80 a warp
# on random points in Morton order, 18 against 25 on a render's coherent rows; drained per
# x layer instead of per point, 35 and 24). A CPU thread is one lane: queueing only adds its
# stores there, so the CPU runs the kernels above. A module of their own, which only CUDA
# loads, and only where QUEUED_ON_CUDA is set: off until a GPU measurement shows the gain
# (`bench_order.py`'s `defer` variants, `--queued` of bench_coherent.py and bench_noise.py).
QUEUED_ON_CUDA = False  # set before the first launch on a device (load() reads it too)
# a lane accepts ~16 impulses unfiltered, its warp's busiest ~23; footprints a few tenths
# of a wavelength wide and more accept more, and a full queue sums the rest at once
QUEUE_LEN = 32
QUEUED_MODULE = "warp_kernels.gabor_queued"
wp.set_module_options({"enable_backward": False, "fast_math": True}, module=QUEUED_MODULE)
GABOR_QUEUED_KERNELS = kernel_variants(defer=QUEUE_LEN, drain="point", module=QUEUED_MODULE)


def kernel_table(device) -> tuple:
    """The noise kernels `device` runs, by KIND_*, MODE_* and filtered (queued on CUDA
    where QUEUED_ON_CUDA is set)."""
    if QUEUED_ON_CUDA and wp.get_device(device).is_cuda:
        return GABOR_QUEUED_KERNELS
    return GABOR_KIND_KERNELS


@wp.kernel
def gabor_phasor_kernel(
    z: wp.array(dtype=wp.vec2),
    output: int,
    # outputs
    values: wp.array(dtype=wp.float32),
):
    # the finalisation of the complex variants: one scalar output of z (OUTPUT_*)
    tid = wp.tid()
    values[tid] = gabor_phasor_output(z[tid], output)


# evaluate()'s staging lanes kept between calls (each holds up to ~80 MB of pinned memory):
# two lanes for each output kind (value, complex, gradient), so that a server answering
# requests for different outputs in turn does not pin new buffers for each (on one H200,
# value evaluations between phase and gradient ones ran 4x slower with 4 kept)
STAGING_KEEP = 6


def _size_class(size: int, chunk: int) -> int:
    """Buffer length for chunks of `size` points: the next power of two (so that calls of
    nearby sizes share buffers), never past the chunk length."""
    return min(chunk, 1 << max(12, (size - 1).bit_length()))


def _rows_contiguous(a: np.ndarray) -> np.ndarray:
    """`a` when a Warp array can alias it (each row contiguous, rows any stride apart: the
    fields of a structured array), else a C-contiguous copy."""
    inner = a.strides[1:]
    packed = all(s == a.itemsize * int(np.prod(a.shape[k + 2 :])) for k, s in enumerate(inner))
    if a.ndim >= 2 and packed and a.strides[0] > 0 and a.strides[0] % a.itemsize == 0:
        return a
    return np.ascontiguousarray(a)


class _StagingLane:
    """One lane of evaluate()'s CUDA path: a stream, pinned host buffers the user's arrays
    are copied into, their device twins, the footprint's columns, the values and the
    value-test flags. Allocating pinned memory costs milliseconds per call, so lanes are
    made once per (device, inputs, size class) and reused (`_StagingPool`). On the CPU the
    staging buffers are the device buffers and there is no stream."""

    def __init__(self, device: str, shape: tuple, size: int):
        mode, surface, filtered = shape[:3]
        kind = shape[3] if len(shape) > 3 else KIND_VALUE
        self.key = (device, shape, size)
        self.cuda = not device.startswith("cpu")
        self.device = device
        self.dim = 2 if mode == "planar" else 3
        self.surface, self.filtered = surface, filtered
        vec = wp.vec2 if mode == "planar" else wp.vec3
        pinned = self.cuda

        def host(shape, dtype):
            return wp.empty(shape, dtype=dtype, device="cpu", pinned=pinned)

        def twin(a):
            return wp.empty(a.shape, dtype=a.dtype, device=device) if self.cuda else a

        self.staged = [
            host(size, vec),
            host(size, wp.vec3) if surface else None,
            host((size, 2 * self.dim), wp.float32) if filtered else None,
        ]
        self.staged_np = [None if a is None else a.numpy() for a in self.staged]
        self.on_device = [None if a is None else twin(a) for a in self.staged]
        self.columns = [wp.empty(size, dtype=vec, device=device) for _ in range(2 * filtered)]
        # the values: float32, or the gradient's vectors; complex outputs go through `scratch`
        out_dtype = wp.float32
        if kind == KIND_GRADIENT:
            out_dtype = wp.vec3 if mode == "solid" else wp.vec2
        self.out_host = host(size, out_dtype)
        self.out_np = self.out_host.numpy()
        self.out = twin(self.out_host)
        self.scratch = (
            wp.empty(size, dtype=wp.vec2, device=device) if kind == KIND_COMPLEX else None
        )
        self.flags_host = host(len(VALUE_ERRORS), wp.int32)
        self.flags = twin(self.flags_host)
        self.stream = wp.Stream(device) if self.cuda else None
        # placeholders for absent inputs (length 1: `_runtime.launch_points` does not slice)
        self.none_vec = wp.zeros(1, dtype=vec, device=device)
        self.none_n = wp.zeros(1, dtype=wp.vec3, device=device)
        self.none_rows = wp.zeros((1, 2 * self.dim), dtype=wp.float32, device=device)

    def reset_flags(self) -> None:
        self.flags_host.numpy()[:] = 0
        if self.cuda:
            wp.copy(self.flags, self.flags_host, stream=self.stream)

    def upload(self, *arrays) -> None:
        """Copy one chunk's host arrays into the staging buffers and on to the device."""
        for a, buf, buf_np, dev_buf in zip(
            arrays, self.staged, self.staged_np, self.on_device, strict=True
        ):
            if a is not None:
                m = a.shape[0]
                # the staging buffer is contiguous: a view of it in the chunk's shape (a
                # footprint (m, d, 2) into its (m, 2d) rows), whatever the chunk's strides
                _runtime.copy_rows(buf_np[:m].reshape(a.shape), a)
                if self.cuda:
                    wp.copy(dev_buf[:m], buf[:m], stream=self.stream)

    def check(self, m: int) -> None:
        """Test the chunk's values on the device (`gabor_stage_kernel`)."""
        pts, nrm, rows = self.on_device
        fu, fv = self.columns if self.filtered else (self.none_vec, self.none_vec)
        per_point = [
            pts[:m],
            self.none_n if nrm is None else nrm[:m],
            self.none_rows if rows is None else rows[:m],
            fu[:m] if self.filtered else fu,
            fv[:m] if self.filtered else fv,
        ]
        shared = [int(self.surface), int(self.filtered), MIN_NORMAL_LENGTH, self.flags]
        kernel = gabor_stage_planar_kernel if self.dim == 2 else gabor_stage_kernel3
        _runtime.launch_points(kernel, m, per_point, shared, [], self.device, self.stream)

    def kernel_inputs(self, m: int) -> dict:
        """launch() keyword arguments for the chunk's first m points."""
        pts, nrm, _ = self.on_device
        kw = {"points": pts[:m]}
        if nrm is not None:
            kw["normals"] = nrm[:m]
        if self.filtered:
            kw["footprint_u"], kw["footprint_v"] = self.columns[0][:m], self.columns[1][:m]
        return kw

    def download(self, m: int) -> None:
        if self.cuda:
            wp.copy(self.out_host[:m], self.out[:m], stream=self.stream)

    def wait(self) -> None:
        if self.stream is not None:
            wp.synchronize_stream(self.stream)

    def read_flags(self) -> np.ndarray:
        """Which of `VALUE_ERRORS` this lane's chunks hit (after its last chunk)."""
        if self.cuda:
            wp.copy(self.flags_host, self.flags, stream=self.stream)
            self.wait()
        return self.flags_host.numpy() != 0


class _StagingPool:
    """Free staging lanes by (device, inputs, size class), the least recently used dropped
    past STAGING_KEEP; a lane belongs to one call at a time, so threads may evaluate at once."""

    def __init__(self):
        self._lock = threading.Lock()
        self._free: OrderedDict = OrderedDict()  # lane -> None, oldest first

    def acquire(self, device: str, shape: tuple, size: int) -> _StagingLane:
        key = (device, shape, size)
        with self._lock:
            for lane in reversed(self._free):  # the most recently used first
                if lane.key == key:
                    del self._free[lane]
                    return lane
        return _StagingLane(device, shape, size)

    def release(self, lane: _StagingLane) -> None:
        with self._lock:
            self._free[lane] = None
            while len(self._free) > STAGING_KEEP:
                self._free.popitem(last=False)


_STAGING = _StagingPool()


@wp.kernel
def gabor_impulses_kernel(
    cells: wp.array(dtype=wp.vec3i),
    planar: int,
    prm: GaborParams,
    capacity: int,
    # outputs
    counts: wp.array(dtype=wp.int32),
    positions: wp.array2d(dtype=wp.vec3),
    omegas: wp.array2d(dtype=wp.vec3),
    phases: wp.array2d(dtype=wp.float32),
):
    # the impulses of whole cells, for the numpy reference (tests) and for debugging
    tid = wp.tid()
    c = cells[tid]
    h = gabor_cell_hash(prm, c[0], c[1], c[2])
    count = gabor_cell_count(prm, h)
    counts[tid] = count
    s = h  # the same streams as the noise kernels
    for m in range(wp.min(count, capacity)):
        corner = wp.cw_mul(wp.vec3(float(c[0]), float(c[1]), float(c[2])), prm.cell)
        if planar != 0:
            b2, s = gabor_position2(s)
            pos2 = wp.cw_mul(b2 - wp.vec2(1.0), wp.vec2(prm.cell[0], prm.cell[1]))
            positions[tid, m] = wp.vec3(corner[0] + pos2[0], corner[1] + pos2[1], 0.0)
            imp2 = gabor_impulse2(prm, h, m)
            omegas[tid, m] = wp.vec3(imp2[0], imp2[1], 0.0)
            phases[tid, m] = TWO_PI * imp2[2]
        else:
            b, s = gabor_position(s)
            positions[tid, m] = corner + wp.cw_mul(b - wp.vec3(1.0), prm.cell)
            imp = gabor_impulse3(prm, h, m)
            omegas[tid, m] = wp.vec3(imp[0], imp[1], imp[2])
            phases[tid, m] = TWO_PI * imp[3]


# ---------------------------------------------------------------------------------------
# host side


def poisson_cdf_head(mean: float) -> tuple[np.ndarray, np.float32]:
    """The Poisson(mean) CDF at k = 0..7 and p_7, in float32, by the recurrence the
    kernels run past k = 7 (p_k = p_(k-1) (mean / k), cdf_k = cdf_(k-1) + p_k from
    p_0 = cdf_0 = exp(-mean)): the counts are those of the recurrence alone."""
    f32 = np.float32
    m = f32(mean)
    pk = f32(math.exp(-mean))
    head = [pk]
    for k in range(1, 8):
        pk = f32(pk * f32(m / f32(k)))
        head.append(f32(head[-1] + pk))
    return np.array(head, dtype=np.float32), pk


class GaborNoise:
    """Random-phase Gabor noise (Eqn 10) with analytic filtering of Gaussian footprints.

    Parameters
    ----------
    frequency : float
        F0, cycles per unit of noise space.
    bandwidth : float
        B in octaves; sets the kernel width a (`analytic.gaussian_width`).
    impulses : float
        Expected impulses inside one kernel's support; lambda follows from it.
    spectrum : {"isotropic", "anisotropic", "hybrid", "band", "spread"}
        The frequency distribution of the kernels.
    direction : (3,) float
        Axis of the anisotropic, hybrid and spread spectra (planar mode uses x, y).
    angle : float
        Half-angle of the spread spectrum's cone, radians.
    truncation : float
        t in (0, 1): kernels are cut where their envelope falls below t.
    seed : int
        Selects the realisation.
    period : float or sequence of float, optional
        Makes the noise repeat exactly with this period along each axis.
    band : float
        Width in octaves of the `band` spectrum's spread of |omega| around F0.
    """

    def __init__(
        self,
        frequency: float = 4.0,
        bandwidth: float = 1.0,
        impulses: float = 16.0,
        spectrum: str = "isotropic",
        direction=(1.0, 0.0, 0.0),
        angle: float = 0.5,
        truncation: float = 0.05,
        seed: int = 0,
        period=None,
        band: float = 1.0,
    ):
        self.frequency = check_float("frequency", frequency, 0.0, 1.0e6)
        self.bandwidth = check_float("bandwidth", bandwidth, 0.0, 8.0)
        self.impulses = check_float("impulses", impulses, 0.0, 1024.0)
        self.spectrum = check_choice("spectrum", spectrum, tuple(SPECTRUM_IDS))
        d = check_array("direction", [direction], (3,), 1)[0]
        if np.linalg.norm(d) < 1e-12:
            raise ValueError("direction: must be a non-zero vector")
        self.direction = d / np.linalg.norm(d)
        self.angle = (
            check_float("angle", angle, 0.0, math.pi) if spectrum == "spread" else float(angle)
        )
        if not math.isfinite(self.angle):
            raise ValueError("angle: must be finite")
        self.truncation = check_float("truncation", truncation, 0.0, 0.999)
        self.seed = check_seed(seed)
        self.band = check_float("band", band, 0.0, 8.0)
        self.period = self._check_period(period)

        self.a = analytic.gaussian_width(self.frequency, self.bandwidth)
        self.radius = analytic.kernel_radius(self.a, self.truncation)
        self._params: dict[int, GaborParams] = {}

    @staticmethod
    def _check_period(period):
        """None, or per-axis periods (3,): one number repeats every axis alike."""
        if period is None:
            return None
        try:
            values = np.atleast_1d(np.asarray(period, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"period: must be a number or 2-3 numbers, got {period!r}") from exc
        if values.ndim != 1 or len(values) not in (1, 2, 3):
            raise ValueError(f"period: must be a number or 2-3 numbers, got {period!r}")
        if not np.all(np.isfinite(values)) or np.any(values <= 0):
            raise ValueError(f"period: must be finite and positive, got {period!r}")
        if len(values) == 1:
            return np.repeat(values, 3)
        return np.concatenate([values, np.zeros(3 - len(values))])  # 0: that axis is free

    # -- parameters for the kernels -----------------------------------------------------

    def lam(self, dim: int) -> float:
        """Impulse density lambda of the n-dimensional noise (n = 2 planar, 3 otherwise)."""
        return analytic.impulse_density(self.impulses, self.a, self.truncation, dim)

    def _cells(self, dim: int) -> tuple[np.ndarray, np.ndarray]:
        """Cell sizes >= r; with a period each axis holds a whole number of cells."""
        cell = np.full(3, self.radius)
        counts = np.zeros(3, dtype=np.int32)
        if self.period is not None:
            for k in range(dim):
                if self.period[k] > 0:
                    counts[k] = max(1, int(math.floor(self.period[k] / self.radius)))
                    cell[k] = self.period[k] / counts[k]
        return cell, counts

    def params(self, dim: int) -> GaborParams:
        if dim in self._params:
            return self._params[dim]
        _runtime.init()
        prm = GaborParams()
        prm.p = analytic.envelope_variance(self.a)
        prm.inv_p = 1.0 / prm.p
        prm.frequency = self.frequency
        prm.freq_min = self.frequency * (
            2.0 ** (-0.5 * self.band) if self.spectrum == "band" else 1.0
        )
        prm.spectrum = SPECTRUM_IDS[self.spectrum]
        d = self.direction
        prm.direction = wp.vec3(*d)
        t1, t2 = analytic.tangent_frame(d)
        prm.frame_u = wp.vec3(*t1)
        prm.frame_v = wp.vec3(*t2)
        if dim == 2 and np.hypot(d[0], d[1]) < 1e-12 and self.spectrum != "isotropic":
            raise ValueError("direction: planar mode needs a direction with an x or y part")
        prm.base_angle = math.atan2(d[1], d[0])
        prm.direction2 = wp.vec2(math.cos(prm.base_angle), math.sin(prm.base_angle))
        prm.angle = self.angle
        prm.cos_angle = math.cos(self.angle)
        prm.band = self.band
        cell, counts = self._cells(dim)
        prm.cell = wp.vec3(*cell)
        prm.inv_cell = wp.vec3(*(1.0 / cell))
        prm.period_cells = wp.vec3i(*[int(c) for c in counts])
        prm.cell_mean = self.lam(dim) * float(np.prod(cell[:dim]))
        head, prm.p_7 = poisson_cdf_head(prm.cell_mean)
        prm.cdf_lo = wp.vec4(*head[:4])
        prm.cdf_hi = wp.vec4(*head[4:])
        prm.q_max = -2.0 * math.log(self.truncation)
        prm.q_max_p = prm.q_max * prm.p
        prm.neg_half_inv_p = -0.5 / prm.p
        # along the normal of a flat support it reaches sqrt(q_max p) = r
        prm.slab_reach = math.sqrt(prm.q_max * prm.p) + 0.5 * float(np.linalg.norm(cell))
        prm.truncation = self.truncation
        prm.seed = fold_seed(self.seed)
        self._params[dim] = prm
        return prm

    # -- evaluation ----------------------------------------------------------------------

    def outputs(self, mode: str = "solid") -> tuple[str, ...]:
        """Every output of `noise.OUTPUTS`, in every mode, filtered and unfiltered."""
        check_mode(mode)
        return OUTPUTS

    def evaluate(
        self,
        points,
        normals=None,
        footprint=None,
        mode: str = "solid",
        device=None,
        *,
        output: str = "value",
    ):
        """Noise values (or another output) at points.

        Parameters
        ----------
        points : (N, 3) float, or (N, 2) in planar mode
        normals : (N, 3) float, required in surface mode
        footprint : (N, 3, 2) float, or (N, 2, 2) in planar mode, optional
            Columns are the 1-sigma axes of a Gaussian pixel filter in noise space
            (Sigma_f = J J^T). None evaluates the unfiltered noise.
        mode : {"planar", "solid", "surface"}
        device : Warp device name; None means CUDA when present, else every CPU core.
        output : one of `noise.OUTPUTS` (see `launch` for what each is, filtered)

        Returns
        -------
        values : (N,) float32; (N, 3) float32 for `gradient` in solid mode, (N, 2) in
            planar mode and in surface mode (tangent frame of the normal)
        """
        check_mode(mode)
        check_output(self, output, mode)
        dev = _runtime.resolve_device(device)
        host = self._host_inputs(points, normals, footprint, mode, dev)
        if host[0].shape[0] == 0:
            return np.empty(_output_shape(0, output, mode), dtype=np.float32)
        if dev.startswith("cpu"):
            return self._evaluate_resident(host, mode, dev, output)
        return self._evaluate_streamed(host, mode, dev, output=output)

    def evaluate_complex(
        self, points, normals=None, footprint=None, mode: str = "solid", device=None
    ) -> np.ndarray:
        """The complex noise z at points as (N, 2) float32 (Re z, Im z): `value` and
        `quadrature` of one complex launch on the CPU (two passes on CUDA). What octave
        sums add before reading the phase, intensity and profiles off the sum."""
        check_mode(mode)
        dev = _runtime.resolve_device(device)
        host = self._host_inputs(points, normals, footprint, mode, dev)
        n = host[0].shape[0]
        z = np.empty((n, 2), dtype=np.float32)
        if n == 0:
            return z
        if dev.startswith("cpu"):
            scratch = wp.array(z, dtype=wp.vec2, device=dev, copy=False)
            self._evaluate_resident(host, mode, dev, "quadrature", scratch=scratch)
            return z
        z[:, 0] = self._evaluate_streamed(host, mode, dev, output="value")
        z[:, 1] = self._evaluate_streamed(host, mode, dev, output="quadrature")
        return z

    def _host_inputs(self, points, normals, footprint, mode: str, dev: str) -> list:
        """[points (N, d), normals (N, 3) or None, footprint (N, d, 2) or None], float32, as
        the evaluation paths read them: rows contiguous on the CPU, any strides on CUDA."""
        # float32 throughout (what the kernels read): no float64 copies of float32 input.
        # On CUDA the values are tested by the staging kernel, on the device; on the CPU (and
        # for periodic noise, whose points are reduced here) by one pass in numpy.
        on_host = dev.startswith("cpu") or self.period is not None
        pts, nrm, _, fp = check_inputs(points, normals, footprint, mode, np.float32, on_host)
        dim = pts.shape[1]
        if self.period is not None:
            # periodic noise is evaluated at x mod period, in float64: then every tile
            # repeats the first to one float32 rounding, not to that of a large coordinate
            per = self.period[:dim]
            p64 = np.asarray(points, dtype=np.float64)
            pts = np.where(per > 0, np.mod(p64, np.where(per > 0, per, 1.0)), p64)
        host = [np.asarray(pts, dtype=np.float32)]
        host.append(nrm if mode == "surface" else None)
        host.append(fp)  # (N, d, 2) as given
        if dev.startswith("cpu"):  # Warp arrays alias the host's rows: any row stride
            host = [None if a is None else _rows_contiguous(a) for a in host]
        # on CUDA the lanes copy each chunk into their staging buffers: strided input (the
        # fields of a structured array) needs no contiguous copy first
        return host

    @staticmethod
    def _vector_types(mode: str) -> list:
        vec = wp.vec2 if mode == "planar" else wp.vec3
        return [vec, wp.vec3, vec]  # points, normals, footprint columns

    def _evaluate_resident(
        self, host, mode: str, device: str, output="value", scratch=None
    ) -> np.ndarray:
        """One launch on Warp arrays that alias the host's (the CPU's memory is the device's)."""
        n = host[0].shape[0]
        pts, nrm, fp = host
        if fp is not None:  # the footprint as one (N, 2, d) array: each column contiguous
            fp = np.ascontiguousarray(np.swapaxes(fp, 1, 2))
        vec, _, _ = self._vector_types(mode)
        kw = {"points": wp.array(pts, dtype=vec, device=device, copy=False)}
        if nrm is not None:
            kw["normals"] = wp.array(nrm, dtype=wp.vec3, device=device, copy=False)
        if fp is not None:
            both = wp.array(fp, dtype=vec, device=device, copy=False)
            kw["footprint_u"], kw["footprint_v"] = both[:, 0], both[:, 1]
        values = np.empty(_output_shape(n, output, mode), dtype=np.float32)
        out = wp.array(values, dtype=_output_dtype(output, mode), device=device, copy=False)
        self.launch(**kw, values=out, mode=mode, device=device, output=output, scratch=scratch)
        return values

    def _evaluate_streamed(
        self, host, mode: str, device: str, chunk: int = EVAL_CHUNK, output: str = "value"
    ):
        """Chunks through two lanes (`_StagingLane`), so that one lane's copies overlap the
        other's kernels; the inputs' values are tested on the device (`gabor_stage_kernel`),
        so the host only copies. Runs on the CPU too (no streams or pinned memory; staging
        and device buffers are the same), where tests hold it to the resident path.

        host : [points (N, d), normals (N, 3) or None, footprint (N, d, 2) or None] float32,
            any strides, values not yet tested.
        """
        n = host[0].shape[0]
        values = np.empty(_output_shape(n, output, mode), dtype=np.float32)
        if n == 0:
            return values
        load(device)
        size = min(chunk, n)
        shape = (mode, host[1] is not None, host[2] is not None, _output_kind(output))
        lanes = [
            _STAGING.acquire(device, shape, _size_class(size, chunk))
            for _ in range(2 if n > size else 1)
        ]
        pending = [None] * len(lanes)
        try:
            for lane in lanes:
                lane.reset_flags()

            def finish(i):
                if pending[i] is not None:
                    lanes[i].wait()
                    start, stop = pending[i]
                    _runtime.copy_rows(values[start:stop], lanes[i].out_np[: stop - start])
                    pending[i] = None

            for k, start in enumerate(range(0, n, size)):
                i = k % len(lanes)
                finish(i)  # the lane's buffers are free again
                lane = lanes[i]
                stop = min(n, start + size)
                m = stop - start
                pts, nrm, fp = host
                lane.upload(
                    pts[start:stop],
                    None if nrm is None else nrm[start:stop],
                    None if fp is None else fp[start:stop],  # rows of J, (m, d, 2)
                )
                kw = lane.kernel_inputs(m)
                lane.check(m)
                self.launch(
                    **kw,
                    values=lane.out[:m],
                    mode=mode,
                    device=device,
                    stream=lane.stream,
                    output=output,
                    scratch=lane.scratch,
                )
                lane.download(m)
                pending[i] = (start, stop)
            for i in range(len(lanes)):
                finish(i)
            flags = np.zeros(len(VALUE_ERRORS), dtype=bool)
            for lane in lanes:
                flags |= lane.read_flags()
        finally:
            for lane in lanes:
                lane.wait()  # nothing of this call in flight when the next one takes it
                _STAGING.release(lane)
        if flags.any():
            raise ValueError(VALUE_ERRORS[int(np.argmax(flags))])
        return values

    def launch(
        self,
        points,
        normals=None,
        footprint_u=None,
        footprint_v=None,
        mode="solid",
        values=None,
        device=None,
        stream=None,
        *,
        output: str = "value",
        scratch=None,
    ):
        """Evaluate on Warp arrays already on `device`, with no host round trip.

        For callers whose points are made on the device (the renderer's hits). Arrays are
        not checked beyond their dtype; `evaluate` is the checked entry point.

        Parameters
        ----------
        points : wp.array of vec3 (vec2 in planar mode), length N
        normals : wp.array of vec3, surface mode only
        footprint_u, footprint_v : wp.array of vec3 (vec2), the footprint's columns, or None
        values : wp.array of float32 (N,) to write into, or None to allocate one (for
            `gradient`: of vec3 in solid mode, vec2 in planar and surface mode)
        stream : CUDA stream to launch on without waiting (the caller synchronises)
        output : one of `noise.OUTPUTS`
        scratch : wp.array of vec2, length >= N, on `device`: where the complex outputs
            keep z between their two kernels (None allocates it; give one with `stream`)

        Returns
        -------
        values : wp.array of float32 (N,), or of vec3 / vec2 for `gradient`

        Outputs
        -------
        The complex noise is z = sum_i c_i exp(-q_i / 2) exp(i (2 pi omega_i'.(x - x_i) +
        phi_i)), every kernel filtered in closed form as the value's (`value` is Re z,
        computed by its own kernel). Filtering is linear, so the filtered z is the filter
        applied to the unfiltered complex noise, and every other output is read off it:
        `quadrature` = Im z, `intensity` = |z|, `phase` = arg z (0 where z = 0), `sine` =
        sin(phase) = Im z / |z|, `square` = sign(Im z) (+1 at 0), `sawtooth` = phase / pi.
        So the filtered phase is the argument of the filtered sum, not the filtered phase:
        where the footprint averages many oscillations, |z| shrinks towards 0 (by the
        variance ratio, `filtered_variance_ratio`, in the mean square) while arg z stays a
        phase in (-pi, pi], of a sum whose terms have been damped by c_i and had their
        frequencies moved to omega_i' = C^-1 P omega_i; the intensity is the modulus of
        that damped sum, below the filtered intensity E_filter|z| (|E z| <= E|z|).
        `gradient` is the gradient of the (filtered) value, term by term
        (`gabor_term_gradient`): the derivative commutes with the filter's
        convolution, so it is also the filtered gradient.
        """
        check_mode(mode)
        check_output(self, output, mode)
        kind = _output_kind(output)
        dev = _runtime.resolve_device(device)
        dim = 2 if mode == "planar" else 3
        n = points.shape[0]
        if values is None:
            values = wp.empty(n, dtype=_output_dtype(output, mode), device=dev)
        if n == 0:
            return values
        if coherence.wants_order(n, dev, stream):
            # incoherent points: evaluated in the Morton order of their cells (a warp's
            # threads then walk the same cells), the results scattered back
            def run(p, nrm, fu, fv, out):
                self.launch(p, nrm, fu, fv, mode, out, dev, output=output, scratch=scratch)

            inputs = (normals, footprint_u, footprint_v)
            cell = self.params(dim).inv_cell
            return coherence.in_spatial_order(points, inputs, values, cell, dev, run)
        vec = wp.vec2 if dim == 2 else wp.vec3
        filtered = int(footprint_u is not None)
        if not filtered:
            footprint_u = footprint_v = wp.zeros(1, dtype=vec, device=dev)  # placeholder
        load(dev)
        if mode == "surface":
            if normals is None:
                raise ValueError("normals: required in surface mode")
        else:
            normals = wp.zeros(1, dtype=wp.vec3, device=dev)  # placeholder: not read
        kernel = kernel_table(dev)[kind][MODES.index(mode)][filtered]
        prm = self.params(dim)
        shared = [prm, float(MAX_BOX_CELLS)]
        per_point = [points, normals, footprint_u, footprint_v]
        if kind != KIND_COMPLEX:
            _runtime.launch_points(kernel, n, per_point, shared, [values], dev, stream)
            return values
        z = wp.empty(n, dtype=wp.vec2, device=dev) if scratch is None else scratch[:n]
        _runtime.launch_points(kernel, n, per_point, shared, [z], dev, stream)
        code = SCALAR_OUTPUTS.index(output)
        _runtime.launch_points(gabor_phasor_kernel, n, [z], [code], [values], dev, stream)
        return values

    def impulses_in_cells(self, cells, dim: int = 3, capacity: int = 128, device="cpu"):
        """Every impulse of the given cells: (positions (K, 3), omegas (K, 3), phases (K,)).

        This is what the kernels sum; tests hand it to a slow numpy sum (`reference`).
        """
        cells = np.ascontiguousarray(np.asarray(cells, dtype=np.int32).reshape(-1, 3))
        dev = _runtime.resolve_device(device)
        prm = self.params(dim)
        m = len(cells)
        counts = wp.zeros(m, dtype=wp.int32, device=dev)
        pos = wp.zeros((m, capacity), dtype=wp.vec3, device=dev)
        om = wp.zeros((m, capacity), dtype=wp.vec3, device=dev)
        ph = wp.zeros((m, capacity), dtype=wp.float32, device=dev)
        wp.launch(
            gabor_impulses_kernel,
            dim=m,
            inputs=[wp.array(cells, dtype=wp.vec3i, device=dev), int(dim == 2), prm, capacity],
            outputs=[counts, pos, om, ph],
            device=dev,
        )
        c = counts.numpy()
        if np.any(c > capacity):
            raise ValueError("capacity: a cell holds more impulses than capacity")
        keep = np.arange(capacity)[None, :] < c[:, None]
        return pos.numpy()[keep], om.numpy()[keep], ph.numpy()[keep]

    # -- analytic ---------------------------------------------------------------------------

    def omega_quadrature(self, dim: int, count: int = 64) -> np.ndarray:
        return analytic.omega_quadrature(
            dim, self.spectrum, self.frequency, self.direction, self.angle, self.band, count
        )

    def variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """Analytic variance of the unfiltered noise (Eqns 8, 11; Eqn 14 for surface).

        `truncated` applies the energy the kernels lose by being cut at t.
        """
        check_mode(mode)
        dim = 2 if mode == "planar" else 3
        if mode == "surface":
            v = analytic.sliced_variance(self.lam(3), self.a)
        else:
            v = analytic.noise_variance(self.lam(dim), self.a, dim)
        return v * (analytic.truncation_loss(self.truncation, dim) if truncated else 1.0)

    def omega_moment(self, dim: int) -> np.ndarray:
        """E[omega omega^T] of the kernels' frequencies (`analytic.omega_second_moment`)."""
        return analytic.omega_second_moment(
            dim, self.spectrum, self.frequency, self.direction, self.angle, self.band
        )

    def gradient_covariance(self, mode: str = "solid", truncated: bool = False) -> np.ndarray:
        """E[grad n grad n^T] of the unfiltered noise (`analytic.gradient_covariance`):
        (3, 3) in solid mode, (2, 2) planar; surface mode has no frame-free one (its
        gradient lives in each normal's tangent frame: see `gradient_variance`)."""
        check_mode(mode)
        if mode == "surface":
            raise ValueError("mode: the surface gradient has no covariance of its own")
        dim = 2 if mode == "planar" else 3
        t = self.truncation if truncated else None
        return analytic.gradient_covariance(self.lam(dim), self.a, self.omega_moment(dim), t)

    def gradient_variance(
        self, mode: str = "solid", truncated: bool = False, *, normal=None
    ) -> float:
        """E|grad n|^2 of the unfiltered noise: 4 pi^2 int |xi|^2 S(xi) dxi, in closed form
        sigma_n^2 (n pi a^2 + 4 pi^2 E|omega|^2) (`analytic.gradient_covariance`).

        Surface mode: the tangential gradient of the solid noise sliced by the plane,
        E|P_n grad n|^2 = tr(P_n Sigma_g P_n) for `normal`, or its mean over normals
        uniform on the sphere, (2/3) tr Sigma_g, when no normal is given. `truncated`
        applies what the kernels lose by being cut at t (the kernels' jump at the cut is
        not part of the gradient, which is that of the smooth part inside the support).
        """
        check_mode(mode)
        if mode != "surface":
            return float(np.trace(self.gradient_covariance(mode, truncated)))
        return analytic.tangential_variance(self.gradient_covariance("solid", truncated), normal)

    def has_spectrum(self) -> bool:
        return True

    def power_spectrum(self, xi) -> np.ndarray:
        """Analytic S(xi) (Eqns 9, 12) at frequencies xi (M, n): n = 2 planar, 3 solid."""
        xi = np.atleast_2d(np.asarray(xi, dtype=np.float64))
        if xi.ndim != 2 or xi.shape[1] not in (2, 3):
            raise ValueError(f"xi: expected shape (M, 2) or (M, 3), got {xi.shape}")
        dim = xi.shape[1]
        return analytic.power_spectrum(xi, self.lam(dim), self.a, self.omega_quadrature(dim))

    def filtered_variance_ratio(self, footprint, mode: str = "solid") -> float:
        """Analytic variance of the filtered noise over the unfiltered one, one footprint."""
        dim = 2 if mode == "planar" else 3
        return analytic.filtered_variance_ratio(
            self.a, np.asarray(footprint, dtype=np.float64), self.omega_quadrature(dim)
        )


def _output_kind(output: str) -> int:
    """The kernel variant (KIND_*) an output is computed by."""
    if output == "value":
        return KIND_VALUE
    if output in PHASOR_OUTPUTS:
        return KIND_COMPLEX
    return KIND_GRADIENT


def _output_dtype(output: str, mode: str):
    """The Warp dtype of `launch`'s values for `output`."""
    if output != "gradient":
        return wp.float32
    return wp.vec3 if mode == "solid" else wp.vec2


def _output_shape(n: int, output: str, mode: str) -> tuple:
    """The shape of `evaluate`'s result for n points."""
    width = output_width(output, mode)
    return (n,) if output != "gradient" else (n, width)


def load(device=None) -> None:
    """Compile and load the Gabor kernels once for `device` (before threads launch them)."""
    dev = _runtime.resolve_device(device)
    modules = [sys.modules[__name__], coherence]
    if kernel_table(dev) is GABOR_QUEUED_KERNELS:
        modules.append(QUEUED_MODULE)
    _runtime.load_modules(modules, dev)

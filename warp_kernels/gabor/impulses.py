"""The Gabor noise's parameters and its impulses: cell hashes, Poisson counts, positions,
frequencies and phases.

Space is cut into cells of size >= the kernel radius r; each cell's impulses come from a
PRNG seeded by a hash of its integer coordinates (wrapped to a period where the noise
repeats), so a cell's impulses are the same whichever point asks for them, and no table
is stored. The count is Poisson(lambda * cell volume) by inversion of its CDF; positions
are uniform in the cell; frequencies follow the spectrum (`analytic.SPECTRA`, the same
distributions as `analytic.omega_from_uniform`) and phases are uniform (Eqn 10). An
animated noise's turn rate k_i (`gabor_turn_rate`, `animation`) comes after every other
number of the impulse's stream, so the still noise's impulses do not change.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .. import analytic
from ..args import MODES
from ..turns import sincos_turns

# Modes and spectra as the kernels see them. A mode picks a kernel variant at compile time
# (`kernels.gabor_kernel`); a spectrum is a per-noise value in GaborParams.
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
assert (MODE_PLANAR, MODE_SOLID, MODE_SURFACE) == (0, 1, 2)
# the per-cell and per-impulse generator: s -> a s + c mod 2^32, and its 2- and 3-step jumps
LCG_A = wp.constant(wp.uint32(1664525))
LCG_C = wp.constant(wp.uint32(1013904223))
LCG_A2 = wp.constant(wp.uint32(389569705))  # a^2
LCG_C2 = wp.constant(wp.uint32(1196435762))  # c (a + 1)
LCG_A3 = wp.constant(wp.uint32(2940799637))  # a^3
LCG_C3 = wp.constant(wp.uint32(3519870697))  # c (a^2 + a + 1)
UNIT_24 = wp.constant(1.0 / 16777216.0)
IMPULSE_KEY = wp.constant(wp.uint32(0x9E3779B9))  # 2^32 / golden ratio: spreads m's bits
INV_TWO_PI = wp.constant(1.0 / (2.0 * math.pi))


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
    # time (`animation`): the law of k_i, and a frame's clock (still: turning 0, shift 0)
    speed: float  # E|k_i|
    inv_log_q: float  # 1 / ln q of |k_i| - 1's geometric law (speed > 1)
    turning: int  # 1: draw k_i and turn the phases
    tau: float  # frac(t / T)
    blur: float  # pi s / T: the shutter's sinc(blur k_i)
    shift: wp.vec3  # v t: the drift's displacement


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
def gabor_phase_magnitude(prm: GaborParams, h: wp.uint32, m: int):
    # impulse m's phase (turns) and |omega| as (phase, |omega|), and its stream after them:
    # what every spectrum draws first (only the band spectrum draws |omega|)
    s = gabor_impulse_stream(h, m)
    phase = gabor_unit(s)
    mag = prm.frequency
    if prm.spectrum == SPECTRUM_BAND:
        s = gabor_lcg(s)
        mag = prm.frequency * wp.pow(2.0, prm.band * (gabor_unit(s) - 0.5))
    return wp.vec2(phase, mag), s


@wp.func
def gabor_turn_rate(prm: GaborParams, s: wp.uint32) -> float:
    # k_i (cycles per loop, an integer) from the impulse's stream after all its other
    # draws: |k| = 1 w.p. speed (speed <= 1), else 1 + floor(ln(1 - u) / ln q); +- evenly
    s = gabor_lcg(s)
    u = gabor_unit(s)
    s = gabor_lcg(s)
    k = wp.where(u < prm.speed, 1.0, 0.0)
    if prm.speed > 1.0:
        k = 1.0 + wp.floor(wp.log(1.0 - u) * prm.inv_log_q)
    return wp.where(gabor_unit(s) < 0.5, -k, k)


@wp.func
def gabor_turn(prm: GaborParams, s: wp.uint32) -> wp.vec3:
    # a frame's (phase turn k_i tau in turns, the shutter's sinc(pi k_i s / T), k_i)
    # (the sine as the turns' polynomial, sin x = sin(2 pi (x / 2 pi)): no library call)
    k = gabor_turn_rate(prm, s)
    kt = k * prm.tau
    x = k * prm.blur
    sine = sincos_turns(x * INV_TWO_PI)[1]
    sinc = wp.where(wp.abs(x) < 1.0e-4, 1.0 - x * x / 6.0, sine / x)
    return wp.vec3(kt - wp.floor(kt), sinc, k)


@wp.func
def gabor_impulse3(prm: GaborParams, h: wp.uint32, m: int):
    # frequency and phase (omega, phi / 2 pi) of impulse m of a cell, and its stream after
    # them; same distributions as analytic.omega_from_uniform, drawn without trigonometry
    head, s = gabor_phase_magnitude(prm, h, m)  # (phase in turns, |omega|)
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
    w = w * head[1]
    return wp.vec4(w[0], w[1], w[2], head[0]), s


@wp.func
def gabor_impulse2(prm: GaborParams, h: wp.uint32, m: int):
    # (omega, phi) of a planar impulse and its stream after them, as gabor_impulse3
    head, s = gabor_phase_magnitude(prm, h, m)  # (phase in turns, |omega|)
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
    w = w * head[1]
    return wp.vec3(w[0], w[1], head[0]), s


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

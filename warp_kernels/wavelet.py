"""Wavelet noise (Cook & DeRose, SIGGRAPH 2005) with frequency clamping, in Warp.

The noise is a periodic tile of coefficients N on the integer lattice, read through the
quadratic B-spline basis: n(x) = sum_c N_c B(x - c), B the tensor product of the centred
quadratic B-spline b (support [-1.5, 1.5]). N is made band-limited once per seed:

1. R: independent Gaussian coefficients on an n^d periodic lattice (n even);
2. R's coarse part: along every axis, the least-squares (L2) projection of the function
   sum_i R_i b(x - i) onto the B-splines of twice the spacing, written back in fine
   coefficients. Cook & DeRose downsample with a 32-tap analysis filter and upsample with
   the refinement mask (1, 3, 3, 1) / 4; here the projection is solved exactly on the
   periodic lattice, P = U (U^T G U)^-1 U^T G with U the refinement (upsampling) matrix and
   G the Gram matrix of the fine B-splines (the quintic B-spline at the integers,
   (1, 26, 66, 26, 1) / 120);
3. N = R - coarse(R): what the coarse lattice cannot hold, frequencies in about
   [1/4, 1/2] cycles per cell (the band the supplement's Sec. 1 clamps with);
4. N += N shifted by an odd number of cells along every axis, which evens out the
   variance at even and odd lattice points (the 2005 paper's remedy).

Surface mode is the 2005 paper's 3D noise projected onto the surface: the basis function
of coefficient c is stretched by 2 along the normal m (it is evaluated at c moved halfway
towards x along m, i.e. at e = d - m (m.d) / 2 with d = x - c), so the noise integrates
over a slab along the normal and keeps the band limit on the surface, where slicing the
solid noise would fold low frequencies in. The stretched kernel's support is the box
|d_i| <= 1.5 sum_j |delta_ij + m_i m_j|.

`frequency` scales the lattice (cells per unit); octave k of a fractal sum reads the same
tile at frequency * lacunarity^k with a fractional offset, clamped with its own weight.
"""

from __future__ import annotations

import functools
import math
import sys

import numpy as np
import warp as wp

from . import _runtime, clamping
from .args import ArgumentError, check_int, check_mode
from .fractal import octave_variance_factor
from .lattice import LatticeNoise

# no adjoints: nothing here is differentiated (faster compiles, import order irrelevant)
wp.set_module_options({"enable_backward": False})

# fine-lattice coefficients of a B-spline of twice the spacing: the refinement mask
REFINE = np.array([1.0, 3.0, 3.0, 1.0]) / 4.0
# int b(x) b(x - k) dx for k = -2..2: the quintic B-spline at the integers
GRAM = np.array([1.0, 26.0, 66.0, 26.0, 1.0]) / 120.0
# fractional offsets between octaves (golden-ratio steps), in tile cells per octave
OCTAVE_SHIFT = (0.6180339887, 0.4142135624, 0.7320508076)
# points and normals drawn to measure the surface-mode variance once
VARIANCE_SAMPLES = 1 << 15
# tile cells per axis: even (the wavelet's downsampling halves it), in [MIN_TILE, MAX_TILE]
MIN_TILE = 8
MAX_TILE = 128
PERIOD_MIN_TILE = 4  # the smallest tile a period is built with (2 coarse cells an axis)


# ---------------------------------------------------------------------------------------
# the tile (numpy)


def refine_matrix(n: int) -> np.ndarray:
    """U (n, n/2): coarse B-spline k (centred at 2k + 1/2) in fine coefficients, periodic."""
    u = np.zeros((n, n // 2))
    for k in range(n // 2):
        for j, c in enumerate(REFINE):
            u[(2 * k - 1 + j) % n, k] += c
    return u


def gram_matrix(n: int) -> np.ndarray:
    """G (n, n): inner products of the periodic fine B-splines."""
    g = np.zeros((n, n))
    for i in range(n):
        for k, c in zip(range(-2, 3), GRAM, strict=True):
            g[i, (i + k) % n] += c
    return g


def coarse_projection(n: int) -> np.ndarray:
    """P (n, n): fine coefficients -> those of their L2 projection onto the coarse space."""
    u = refine_matrix(n)
    g = gram_matrix(n)
    return u @ np.linalg.solve(u.T @ g @ u, u.T @ g)


def _along(matrix: np.ndarray, tile: np.ndarray, axis: int) -> np.ndarray:
    return np.moveaxis(np.tensordot(matrix, tile, axes=([1], [axis])), 0, axis)


def build_tile(n, seed: int, dim: int = 3) -> np.ndarray:
    """The band-limited coefficient tile N, float64 (steps 1-4 above): (n,) * dim, or
    shape n (one even size an axis: a periodic noise's tile, `tile_cells`)."""
    shape = (n,) * dim if np.isscalar(n) else tuple(int(k) for k in n)
    rng = np.random.default_rng(np.uint64(seed & 0xFFFFFFFFFFFFFFFF))
    r = rng.standard_normal(shape)
    coarse = r
    for axis, size in enumerate(shape):
        coarse = _along(coarse_projection(size), coarse, axis)
    tile = r - coarse
    offsets = tuple(-(k // 2 + (1 if (k // 2) % 2 == 0 else 0)) for k in shape)
    return tile + np.roll(tile, offsets, axis=tuple(range(len(shape))))


def tile_cells(cells: float) -> tuple[int, int]:
    """(tile, period): the cells of a periodic noise's tile along one axis and the whole
    cells it repeats in a period, for `cells` = period x frequency wanted. The tile is even
    (the wavelet's downsampling halves it) and in [PERIOD_MIN_TILE, MAX_TILE]; a longer
    period repeats it m times (period = m tile, as the plain noise repeats its own tile)."""
    m = max(1, math.ceil(cells / MAX_TILE))
    tile = min(MAX_TILE, max(PERIOD_MIN_TILE, 2 * round(cells / (2 * m))))
    return tile, m * tile


def tile_variance(tile: np.ndarray) -> float:
    """Exact spatial variance of n(x) = sum_c N_c B(x - c) over one period of the tile.

    The mean square over a period is N^T (G x ... x G) N / n^d (the Gram matrix of the
    periodic basis), and the mean is mean(N) because every B integrates to 1.
    """
    gn = tile
    for axis, size in enumerate(tile.shape):
        gn = _along(gram_matrix(size), gn, axis)
    return float(np.sum(tile * gn) / tile.size - np.mean(tile) ** 2)


def bspline(t: np.ndarray) -> np.ndarray:
    """The centred quadratic B-spline b(t), support [-1.5, 1.5]."""
    a = np.abs(t)
    return np.where(a < 0.5, 0.75 - a * a, np.where(a < 1.5, 0.5 * (1.5 - a) ** 2, 0.0))


def reference_evaluate(tile: np.ndarray, x: np.ndarray, normals=None) -> np.ndarray:
    """Slow numpy sum_c N_c B(x - c) (projected with `normals`); x in lattice units, (M, d).

    The kernels are held to this in tests.
    """
    n, dim = np.array(tile.shape), tile.ndim
    out = np.zeros(len(x))
    reach = 1 if normals is None else 4
    base = np.floor(x + 0.5).astype(np.int64)
    offsets = np.stack(
        np.meshgrid(*[np.arange(-reach, reach + 1)] * dim, indexing="ij"), -1
    ).reshape(-1, dim)
    for off in offsets:
        c = base + off
        d = x - c
        if normals is not None:
            d = d - normals * (0.5 * np.sum(normals * d, axis=1))[:, None]
        w = np.prod(bspline(d), axis=1)
        out += w * tile[tuple((c % n).T)]
    return out


# ---------------------------------------------------------------------------------------
# kernels


@wp.struct
class WaveletParams:
    frequency: float
    octaves: int
    lacunarity: float
    gain: float
    f_min: float
    f_max: float
    sizes: wp.vec3i  # tile cells along x, y, z
    scales: wp.vec3  # lattice cells per unit along x, y, z (`LatticeNoise.lattice_scales`)
    shift: wp.vec3  # offset between octaves, lattice units
    taps: int  # 3: the quadratic B-spline's support in cells


@wp.func
def wavelet_wrap(i: int, n: int) -> int:
    r = i % n
    if r < 0:
        r = r + n
    return r


@wp.func
def wavelet_bspline(t: float) -> float:
    a = wp.abs(t)
    if a < 0.5:
        return 0.75 - a * a
    if a < 1.5:
        return 0.5 * (1.5 - a) * (1.5 - a)
    return 0.0


@wp.func
def wavelet_weights(d: float) -> wp.vec3:
    # b at d + 1, d, d - 1 for the cells c - 1, c, c + 1 (d = x - c in [-0.5, 0.5))
    return wp.vec3(0.5 * (0.5 - d) * (0.5 - d), 0.75 - d * d, 0.5 * (0.5 + d) * (0.5 + d))


@wp.func
def wavelet_line(
    tile: wp.array(dtype=wp.float32),
    prm: WaveletParams,
    total: float,
    w_outer: float,
    w: wp.vec3,
    base: int,
    start: int,
    size: int,
) -> float:
    # total plus one lattice line of the tensor product: w_outer w_i N[base + start + i]
    # (the line's axis `size` cells long)
    for i in range(prm.taps):
        total += w_outer * w[i] * tile[base + wavelet_wrap(start + i, size)]
    return total


@wp.func
def wavelet_solid(tile: wp.array(dtype=wp.float32), prm: WaveletParams, x: wp.vec3) -> float:
    n = prm.sizes
    c = wp.vec3(wp.floor(x[0] + 0.5), wp.floor(x[1] + 0.5), wp.floor(x[2] + 0.5))
    d = x - c
    wx = wavelet_weights(d[0])
    wy = wavelet_weights(d[1])
    wz = wavelet_weights(d[2])
    ci = int(c[0]) - 1
    cj = int(c[1]) - 1
    ck = int(c[2]) - 1
    total = float(0.0)
    for a in range(prm.taps):
        row = wavelet_wrap(ci + a, n[0]) * n[1]
        for b in range(prm.taps):
            col = (row + wavelet_wrap(cj + b, n[1])) * n[2]
            total = wavelet_line(tile, prm, total, wx[a] * wy[b], wz, col, ck, n[2])
    return total


@wp.func
def wavelet_planar(tile: wp.array(dtype=wp.float32), prm: WaveletParams, x: wp.vec3) -> float:
    n = prm.sizes
    c = wp.vec2(wp.floor(x[0] + 0.5), wp.floor(x[1] + 0.5))
    wx = wavelet_weights(x[0] - c[0])
    wy = wavelet_weights(x[1] - c[1])
    ci = int(c[0]) - 1
    cj = int(c[1]) - 1
    total = float(0.0)
    for a in range(prm.taps):
        row = wavelet_wrap(ci + a, n[0]) * n[1]
        total = wavelet_line(tile, prm, total, wx[a], wy, row, cj, n[1])
    return total


@wp.func
def wavelet_projected(
    tile: wp.array(dtype=wp.float32), prm: WaveletParams, x: wp.vec3, m: wp.vec3
) -> float:
    # every basis function stretched by 2 along the unit normal m (module docstring)
    n = prm.sizes
    l1 = wp.abs(m[0]) + wp.abs(m[1]) + wp.abs(m[2])
    h = wp.vec3(
        1.5 * (1.0 + wp.abs(m[0]) * l1),
        1.5 * (1.0 + wp.abs(m[1]) * l1),
        1.5 * (1.0 + wp.abs(m[2]) * l1),
    )
    lo_i = int(wp.ceil(x[0] - h[0]))
    lo_j = int(wp.ceil(x[1] - h[1]))
    lo_k = int(wp.ceil(x[2] - h[2]))
    hi_i = int(wp.floor(x[0] + h[0]))
    hi_j = int(wp.floor(x[1] + h[1]))
    hi_k = int(wp.floor(x[2] + h[2]))
    total = float(0.0)
    for i in range(lo_i, hi_i + 1):
        for j in range(lo_j, hi_j + 1):
            for k in range(lo_k, hi_k + 1):
                d = x - wp.vec3(float(i), float(j), float(k))
                e = d - m * (0.5 * wp.dot(m, d))
                w = wavelet_bspline(e[0]) * wavelet_bspline(e[1]) * wavelet_bspline(e[2])
                if w > 0.0:
                    ij = wavelet_wrap(i, n[0]) * n[1] + wavelet_wrap(j, n[1])
                    idx = ij * n[2] + wavelet_wrap(k, n[2])
                    total += w * tile[idx]
    return total


@wp.kernel
def wavelet_kernel(
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    footprint_u: wp.array(dtype=wp.vec3),
    footprint_v: wp.array(dtype=wp.vec3),
    tile: wp.array(dtype=wp.float32),
    filtered: int,
    mode: int,  # 0 planar, 1 solid, 2 surface (projected)
    prm: WaveletParams,
    # outputs
    values: wp.array(dtype=wp.float32),
):
    tid = wp.tid()
    f_c = float(1.0e30)
    if filtered != 0:
        f_c = clamping.clamp_nyquist(footprint_u[tid], footprint_v[tid], prm.frequency)
    m = wp.vec3(0.0)
    if mode == 2:
        m = wp.normalize(normals[tid])
    total = float(0.0)
    amplitude = float(1.0)
    scale = prm.scales
    for k in range(prm.octaves):
        # Sec. 1 per octave: its Nyquist frequency is f_c / lacunarity^k
        w = clamping.clamp_weight(f_c, prm.f_min, prm.f_max)
        if w > 0.0:
            x = wp.cw_mul(points[tid], scale) + prm.shift * float(k)
            v = float(0.0)
            if mode == 0:
                v = wavelet_planar(tile, prm, x)
            elif mode == 1:
                v = wavelet_solid(tile, prm, x)
            else:
                v = wavelet_projected(tile, prm, x, m)
            total += amplitude * w * v
        amplitude = amplitude * prm.gain
        f_c = f_c / prm.lacunarity
        scale = scale * prm.lacunarity
    values[tid] = total


# ---------------------------------------------------------------------------------------
# host side


class WaveletNoise(LatticeNoise):
    """Wavelet noise: a band-limited B-spline tile, fractal sums, frequency clamping.

    Surface mode projects the solid noise along the normals (`reads_normals`).

    Parameters
    ----------
    frequency : float
        Lattice cells per unit of noise space.
    seed : int
        Selects the tile (built once, here, in numpy).
    tile_size : int
        Even, in [8, 128]: cells per axis of the periodic tile (n^3 floats for solid and
        surface modes, n^2 for planar).
    octaves : int in [1, 16]
    lacunarity : float in (1, 16]
    gain : float in (0, 1]
    f_min, f_max : float
        The clamping band in cycles per lattice cell (supplement Sec. 1: 1/4, 1/2).
    period : float or 2-3 floats, optional
        Makes the noise repeat exactly with this period along each axis (`period`): the
        tile is built to the period instead, about period x frequency cells along each
        repeating axis (even, at least PERIOD_MIN_TILE; a period of more than MAX_TILE
        cells repeats a tile of its own whole times; `tile_cells`), the lattice stretched
        to fit (by at most one cell a tile); every octave repeats too (a whole-number
        lacunarity).
    """

    reads_normals = True

    def __init__(
        self,
        frequency: float = 8.0,
        seed: int = 0,
        tile_size: int = 64,
        octaves: int = 1,
        lacunarity: float = 2.0,
        gain: float = 0.5,
        f_min: float = clamping.WAVELET_BAND[0],
        f_max: float = clamping.WAVELET_BAND[1],
        period=None,
    ):
        self._check_field(frequency, seed)
        check_int("tile_size", tile_size)
        if tile_size < MIN_TILE or tile_size > MAX_TILE or tile_size % 2:
            raise ArgumentError(
                "tile_size", f"must be even and in [{MIN_TILE}, {MAX_TILE}], got {tile_size}"
            )
        self.tile_size = int(tile_size)
        self._check_octaves(octaves, lacunarity, gain, f_min, f_max)
        self._check_period(period)
        # cells of the tile and of one period along each axis (a free axis: the tile's own)
        self.tile_shape = np.full(3, self.tile_size, dtype=np.int64)
        self.period_cells = np.zeros(3, dtype=np.int64)
        if self.period is not None:
            for axis in np.flatnonzero(self.period > 0):
                wanted = self.period[axis] * self.frequency
                self.tile_shape[axis], self.period_cells[axis] = tile_cells(wanted)
        self._tiles: dict[tuple[str, int], wp.array] = {}
        self._surface_variance: float | None = None

    @functools.cached_property
    def tile(self) -> np.ndarray:
        """The solid (and surface) modes' 3D tile, built on first use."""
        return build_tile(self.tile_shape, self.seed, 3)

    @functools.cached_property
    def tile2(self) -> np.ndarray:
        """The planar mode's 2D tile, built on first use."""
        return build_tile(self.tile_shape[:2], self.seed, 2)

    def params(self) -> WaveletParams:
        prm = self._octave_params(WaveletParams())
        prm.sizes = wp.vec3i(*self.tile_shape.tolist())
        prm.scales = wp.vec3(*self.lattice_scales(self.period_cells).tolist())
        prm.shift = wp.vec3(*(s * self.tile_size for s in OCTAVE_SHIFT))
        prm.taps = 3
        return prm

    def _device_tile(self, planar: bool, dev: str) -> wp.array:
        key = (dev, int(planar))
        if key not in self._tiles:
            data = self.tile2 if planar else self.tile
            self._tiles[key] = wp.array(
                np.ascontiguousarray(data, dtype=np.float32).ravel(), dtype=wp.float32, device=dev
            )
        return self._tiles[key]

    def _launch3(self, points, normals, fu, fv, filtered: int, mode: str, values, dev: str):
        mode_id = {"planar": 0, "solid": 1, "surface": 2}[mode]
        tile = self._device_tile(mode == "planar", dev)
        load(dev)
        # the tile is shared by every point: not sliced per CPU chunk
        shared = [tile, filtered, mode_id, self.params()]
        per_point = [points, normals, fu, fv]
        _runtime.launch_points(wavelet_kernel, points.shape[0], per_point, shared, [values], dev)

    def variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """Variance of the unclamped noise (all octaves; nothing is truncated: `truncated`
        changes nothing).

        Solid and planar: exact over the tile's period (`tile_variance`). Surface (the
        projected noise): measured once on VARIANCE_SAMPLES random points and normals
        (standard error about 1 %). An octave sum multiplies it by sum_k gain^(2k): the
        octaves read disjoint bands of the tile and are nearly uncorrelated.
        """
        check_mode(mode)
        if mode == "planar":
            v = tile_variance(self.tile2)
        elif mode == "solid":
            v = tile_variance(self.tile)
        else:
            if self._surface_variance is None:
                one = WaveletNoise(frequency=1.0, seed=self.seed, tile_size=self.tile_size)
                rng = np.random.default_rng(0x5EED)
                pts = rng.uniform(0.0, self.tile_size, (VARIANCE_SAMPLES, 3))
                nrm = rng.standard_normal((VARIANCE_SAMPLES, 3))
                vals = one.evaluate(pts, normals=nrm, mode="surface", device="cpu")
                self._surface_variance = float(np.var(vals.astype(np.float64)))
            v = self._surface_variance
        return v * octave_variance_factor(self.octaves, self.gain)


def load(device=None) -> None:
    """Compile and load the wavelet kernel once for `device` (before threads launch it)."""
    _runtime.load_modules([sys.modules[__name__]], _runtime.resolve_device(device))

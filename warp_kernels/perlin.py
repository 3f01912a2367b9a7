"""Perlin noise with frequency clamping, the first baseline of the 2011 paper's comparison.

The lattice noise itself is Warp's built-in gradient noise `wp.noise(state, x)` (one
lattice cell per unit, the field picked by `state = wp.rand_init(seed, octave)`);
`frequency` scales the lattice to cells per unit of noise space. Perlin noise is not
band-limited: its energy spreads over roughly [0.25, 0.95] cycles per cell, the band the
supplement (Sec. 1) found by experiment for clamping it. Filtering is frequency clamping:
each octave is multiplied by its weight w (`clamping`), a pixel footprint of None leaves
the noise unclamped.

Surface mode evaluates the solid noise at the surface points (Perlin noise has no
projected variant); planar mode is Warp's 2D noise.
"""

from __future__ import annotations

import sys

import numpy as np
import warp as wp

from . import _runtime, clamping
from .args import check_mode, fold_seed
from .fractal import octave_variance_factor
from .lattice import LatticeNoise
from .period import lattice_cells

# no adjoints: nothing here is differentiated (faster compiles, import order irrelevant)
wp.set_module_options({"enable_backward": False})

# points drawn to measure the variance once (its standard error is about 1 %)
VARIANCE_SAMPLES = 1 << 16
VARIANCE_CELLS = 64.0  # the measurement spans this many lattice cells per axis
FREE_PERIOD = wp.constant(1 << 30)  # the lattice period of an axis that does not repeat


@wp.struct
class PerlinParams:
    frequency: float
    octaves: int
    lacunarity: float
    gain: float
    f_min: float
    f_max: float
    seed: int
    scales: wp.vec3  # lattice cells per unit along x, y, z (`LatticeNoise.lattice_scales`)
    cells: wp.vec3i  # cells per period along x, y, z (0: free); all 0: not periodic


@wp.func
def perlin_period(cells: int, m: int) -> int:
    # octave m's period in lattice cells along one axis; a free axis repeats past any point
    if cells == 0:
        return FREE_PERIOD
    return cells * m


@wp.func
def perlin_octave(prm: PerlinParams, x: wp.vec3, k: int, planar: int) -> float:
    # octave k: its own lattice field, frequency * lacunarity^k cells per unit
    state = wp.rand_init(prm.seed, k)
    g = wp.pow(prm.lacunarity, float(k))
    y = wp.cw_mul(x, prm.scales * g)
    if prm.cells[0] + prm.cells[1] + prm.cells[2] == 0:
        if planar != 0:
            return wp.noise(state, wp.vec2(y[0], y[1]))
        return wp.noise(state, y)
    # periodic: Warp's pnoise wraps the lattice every cells * lacunarity^k cells (equal to
    # wp.noise inside the first period); a free axis gets a period past any coordinate
    m = int(g + 0.5)
    px = perlin_period(prm.cells[0], m)
    py = perlin_period(prm.cells[1], m)
    if planar != 0:
        return wp.pnoise(state, wp.vec2(y[0], y[1]), px, py)
    return wp.pnoise(state, y, px, py, perlin_period(prm.cells[2], m))


@wp.kernel
def perlin_kernel(
    points: wp.array(dtype=wp.vec3),
    footprint_u: wp.array(dtype=wp.vec3),
    footprint_v: wp.array(dtype=wp.vec3),
    filtered: int,
    planar: int,
    prm: PerlinParams,
    # outputs
    values: wp.array(dtype=wp.float32),
):
    tid = wp.tid()
    x = points[tid]
    f_c = float(1.0e30)
    if filtered != 0:
        f_c = clamping.clamp_nyquist(footprint_u[tid], footprint_v[tid], prm.frequency)
    total = float(0.0)
    amplitude = float(1.0)
    for k in range(prm.octaves):
        # Sec. 1 per octave: its Nyquist frequency is f_c / lacunarity^k
        w = clamping.clamp_weight(f_c, prm.f_min, prm.f_max)
        if w > 0.0:
            total += amplitude * w * perlin_octave(prm, x, k, planar)
        amplitude = amplitude * prm.gain
        f_c = f_c / prm.lacunarity
    values[tid] = total


class PerlinNoise(LatticeNoise):
    """Perlin noise (Warp's `wp.noise`), fractal sums and frequency clamping.

    Parameters
    ----------
    frequency : float
        Lattice cells per unit of noise space.
    seed : int
        Selects the lattice field of every octave.
    octaves : int in [1, 16]
    lacunarity : float in (1, 16]
    gain : float in (0, 1]
    f_min, f_max : float
        The clamping band in cycles per lattice cell (supplement Sec. 1: 0.25, 0.95).
    period : float or 2-3 floats, optional
        Makes the noise repeat exactly with this period along each axis (`period`): the
        lattice holds round(period x frequency) whole cells a period along each repeating
        axis (stretched by at most half a cell), every octave too (the lacunarity must
        then be a whole number).
    """

    def __init__(
        self,
        frequency: float = 8.0,
        seed: int = 0,
        octaves: int = 1,
        lacunarity: float = 2.0,
        gain: float = 0.5,
        f_min: float = clamping.PERLIN_BAND[0],
        f_max: float = clamping.PERLIN_BAND[1],
        period=None,
    ):
        self._check_field(frequency, seed)
        self._check_octaves(octaves, lacunarity, gain, f_min, f_max)
        self._check_period(period)
        self._variance: dict[bool, float] = {}

    def params(self) -> PerlinParams:
        prm = self._octave_params(PerlinParams())
        prm.seed = fold_seed(self.seed)
        cells = np.zeros(3, dtype=np.int64)
        if self.period is not None:
            cells = lattice_cells(self.period, self.frequency)
        prm.scales = wp.vec3(*self.lattice_scales(cells).tolist())
        prm.cells = wp.vec3i(*cells.tolist())
        return prm

    def variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """Variance of the unclamped noise (all octaves), measured once per dimension.

        Perlin noise has no simple closed form, so one octave is sampled at
        VARIANCE_SAMPLES uniform points over VARIANCE_CELLS cells per axis (this seed's
        field; the same for every Warp device up to rounding), and the octave sum's
        variance is sum_k gain^(2k) times it (the octaves' fields are independent).
        Surface mode slices the solid noise, whose pointwise variance it shares.
        Perlin noise is not truncated: `truncated` changes nothing.
        """
        planar = check_mode(mode) == "planar"
        if planar not in self._variance:
            one = PerlinNoise(frequency=1.0, seed=self.seed, f_min=self.f_min, f_max=self.f_max)
            rng = np.random.default_rng(0x5EED)
            pts = rng.uniform(0.0, VARIANCE_CELLS, (VARIANCE_SAMPLES, 2 if planar else 3))
            v = one.evaluate(pts, mode="planar" if planar else "solid", device="cpu")
            self._variance[planar] = float(np.var(v.astype(np.float64)))
        return self._variance[planar] * octave_variance_factor(self.octaves, self.gain)

    def _launch3(self, points, normals, fu, fv, filtered: int, mode: str, values, dev: str):
        load(dev)
        shared = [filtered, int(mode == "planar"), self.params()]
        _runtime.launch_points(
            perlin_kernel, points.shape[0], [points, fu, fv], shared, [values], dev
        )


def load(device=None) -> None:
    """Compile and load the Perlin kernel once for `device` (before threads launch it)."""
    _runtime.load_modules([sys.modules[__name__]], _runtime.resolve_device(device))

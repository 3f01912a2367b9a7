"""Frequency clamping: the filter that Perlin and wavelet noise get (supplement Sec. 1).

A band-limited noise whose frequencies lie in [f_min, f_max] (cycles per lattice cell) is
multiplied by a weight w that depends on where the Nyquist frequency f_c of the pixel
sampling falls in that band:

* f_max <= f_c: every frequency is detail, w = 1;
* f_min > f_c: every frequency aliases, w = 0;
* f_min <= f_c < f_max: w = smoothstep(f_min, f_max, f_c).

f_c = 1 / (2 Delta), with Delta the sampling interval in noise space (Eqn 1): the larger of
|dx_tex/dx_scr,x| and |dx_tex/dx_scr,y|. gabortex's footprints hold the 1-sigma axes of a
Gaussian pixel filter of sigma 0.5 pixel, so one pixel step is twice a column, and
`frequency` (lattice cells per unit) turns noise-space lengths into lattice units:
Delta = 2 max(|J_0|, |J_1|) frequency. Octave k of a fractal sum runs at
frequency * lacunarity^k, so its Delta grows by lacunarity^k and its f_c shrinks by it.

The numpy functions here are the reference; `clamp_weight` and `clamp_nyquist` are the
same formulas as Warp functions for the kernels, and tests compare the two.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .args import ArgumentError, as_float

# The supplement's bands, in cycles per lattice cell.
WAVELET_BAND = (0.25, 0.5)  # "motivated by the theoretical framework of wavelet noise"
PERLIN_BAND = (0.25, 0.95)  # "determined experimentally"

# Footprints so small that 1 / (2 Delta) would overflow float32 count as no footprint.
TINY_DELTA = 1.0e-30


@wp.func
def clamp_weight(f_c: float, f_min: float, f_max: float) -> float:
    # the three cases of Sec. 1; smoothstep alone would do it, but keep them explicit
    if f_c >= f_max:
        return 1.0
    if f_c < f_min:
        return 0.0
    return wp.smoothstep(f_min, f_max, f_c)


@wp.func
def clamp_nyquist(j0: wp.vec3, j1: wp.vec3, frequency: float) -> float:
    # f_c = 1 / (2 Delta), Delta = 2 max(|J_0|, |J_1|) frequency (Eqn 1)
    delta = 2.0 * wp.max(wp.length(j0), wp.length(j1)) * frequency
    if delta <= TINY_DELTA:
        return 1.0e30
    return 0.5 / delta


def check_band(f_min, f_max) -> tuple[float, float]:
    """Validate a clamping band: finite, 0 <= f_min < f_max."""
    lo = as_float("f_min", f_min)
    hi = as_float("f_max", f_max)
    if not math.isfinite(lo) or lo < 0.0:
        raise ArgumentError("f_min", f"must be finite and >= 0, got {f_min!r}")
    if not math.isfinite(hi) or hi <= lo:
        raise ArgumentError("f_max", f"must be finite and > f_min ({lo}), got {f_max!r}")
    return lo, hi


def smoothstep(edge0: float, edge1: float, x) -> np.ndarray:
    """3 t^2 - 2 t^3 of t = clip((x - edge0) / (edge1 - edge0), 0, 1), like GLSL and Warp."""
    t = np.clip((np.asarray(x, dtype=np.float64) - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def nyquist_frequency(footprint, frequency: float) -> np.ndarray:
    """f_c = 1 / (2 Delta) in cycles per lattice cell, per footprint.

    Parameters
    ----------
    footprint : (N, d, 2) float
        Columns are the 1-sigma axes (sigma = 0.5 pixel) of the pixel filter in noise space.
    frequency : float
        Lattice cells per unit of noise space.

    Returns
    -------
    f_c : (N,) float64; infinite where the footprint is zero (nothing to clamp).
    """
    fp = np.asarray(footprint, dtype=np.float64)
    delta = 2.0 * np.linalg.norm(fp, axis=1).max(axis=1) * frequency
    with np.errstate(divide="ignore"):
        return np.where(delta > TINY_DELTA, 0.5 / np.maximum(delta, TINY_DELTA), np.inf)


def clamp_weights(f_c, f_min: float, f_max: float) -> np.ndarray:
    """Sec. 1's weight w(f_c) for a band [f_min, f_max]: (N,) float64 in [0, 1]."""
    f_c = np.asarray(f_c, dtype=np.float64)
    w = smoothstep(f_min, f_max, f_c)
    return np.where(f_c >= f_max, 1.0, np.where(f_c < f_min, 0.0, w))


def octave_weights(
    footprint, frequency: float, octaves: int, lacunarity: float, f_min: float, f_max: float
) -> np.ndarray:
    """Clamping weight of every octave of a fractal sum: (N, octaves) float64.

    Octave k has frequency * lacunarity^k, so its Nyquist frequency in its own lattice
    units is f_c / lacunarity^k.
    """
    f_c = nyquist_frequency(footprint, frequency)
    scale = float(lacunarity) ** np.arange(octaves)
    return clamp_weights(f_c[:, None] / scale[None, :], f_min, f_max)

"""Octave sums are sums of independent draws: every octave of a Perlin, wavelet or
`Fractal` sum reads a field of its own (its own lattice seed, its own tile offset or its
own Gabor seed), so the cross-correlation between two octaves is zero up to its
sampling error, whether the two are compared at the same points or with the finer one
scaled back onto the coarser one's lattice (where a shared field would match exactly).

Octave k is read through the public sum itself: with gain 1, the sum of k + 1 octaves
minus the sum of k octaves is octave k alone.

Statistics: the points lie on a jittered grid whose spacing (2.5 lattice cells) is past
the fields' correlation length, so the n samples are close to independent and the
sample correlation of two independent fields has standard error 1/sqrt(n) (n about 2700,
SE = 0.019); the tolerance is 5 SE. A shared field correlates at 1.
"""

import math

import numpy as np
import pytest

from warp_kernels import Fractal, GaborNoise, PerlinNoise, WaveletNoise

LACUNARITY = 2.0
SPACING = 2.5  # grid spacing in lattice cells of the coarsest octave (frequency 1)
SIDE = 14  # points per axis: n = SIDE^3 (planar: the square nearest in count)
TOLERANCE_SE = 5.0


def sums(kind: str, octaves: int):
    """The octave sum of `octaves` octaves (gain 1) of one noise type, frequency 1."""
    common = dict(octaves=octaves, lacunarity=LACUNARITY, gain=1.0)
    if kind == "perlin":
        return PerlinNoise(frequency=1.0, seed=5, **common)
    if kind == "wavelet":
        return WaveletNoise(frequency=1.0, seed=5, tile_size=64, **common)
    base = {
        "fractal-gabor": lambda: GaborNoise(frequency=1.0, bandwidth=1.0, impulses=8.0, seed=5),
        "fractal-perlin": lambda: PerlinNoise(frequency=1.0, seed=5),
        "fractal-wavelet": lambda: WaveletNoise(frequency=1.0, seed=5, tile_size=64),
    }[kind]()
    return Fractal(base, **common)


def grid_points(mode: str) -> np.ndarray:
    """A jittered grid of about SIDE^3 points, (n, 3) (planar: (n, 2) in the plane)."""
    rng = np.random.default_rng(17)
    if mode == "planar":
        side = int(round(SIDE**1.5))
        ij = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), -1)
        return (ij.reshape(-1, 2) + rng.uniform(0.25, 0.75, (side * side, 2))) * SPACING
    ijk = np.stack(np.meshgrid(*[np.arange(SIDE)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return (ijk + rng.uniform(0.25, 0.75, ijk.shape)) * SPACING


def octave(kind: str, k: int, points: np.ndarray, mode: str) -> np.ndarray:
    """Octave k at the points: the sum of k + 1 octaves minus the sum of k."""
    upper = sums(kind, k + 1).evaluate(points, mode=mode, device="cpu").astype(np.float64)
    if k == 0:
        return upper
    lower = sums(kind, k).evaluate(points, mode=mode, device="cpu").astype(np.float64)
    return upper - lower


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    return float(np.dot(a, b) / math.sqrt(np.dot(a, a) * np.dot(b, b)))


KINDS = ["perlin", "wavelet", "fractal-gabor", "fractal-perlin", "fractal-wavelet"]


@pytest.mark.parametrize("mode", ["solid", "planar"])
@pytest.mark.parametrize("kind", KINDS)
def test_octaves_are_uncorrelated(kind, mode):
    """Octaves 0, 1 and 2 pairwise: uncorrelated at the same points and with the finer
    octave's lattice scaled onto the coarser one's (x / lacunarity^(k - j))."""
    x = grid_points(mode)
    n = len(x)
    se = 1.0 / math.sqrt(n)
    for j, k in [(0, 1), (1, 2), (0, 2)]:
        scale = LACUNARITY ** (j - k)
        coarse = octave(kind, j, x, mode)
        same = octave(kind, k, x, mode)
        aligned = octave(kind, k, x * scale, mode)
        # the octaves are live: each has the spread of a noise, not a constant
        assert coarse.std() > 0.05 and same.std() > 0.05 and aligned.std() > 0.05
        for name, fine in [("same points", same), ("aligned lattices", aligned)]:
            r = correlation(coarse, fine)
            assert abs(r) < TOLERANCE_SE * se, f"octaves {j},{k} ({name}): r = {r:.3f}"

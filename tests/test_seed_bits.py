"""Seeds: every bit of an accepted seed makes noise of its own, for every noise type
(kernels fold a seed into 32 bits; the fold must keep every bit's say), and a seed the
core would truncate to another accepted seed (past 64 bits, or negative) is refused
rather than silently aliased."""

import numpy as np
import pytest

from warp_kernels import Fractal, GaborNoise, PerlinNoise, WaveletNoise

BASE_SEED = 0x5EED_0F_6AB0_12C3
BITS = 64  # seeds are unsigned 64-bit words


def make(kind: str, seed: int):
    if kind == "gabor":
        return GaborNoise(frequency=2.0, impulses=8.0, seed=seed)
    if kind == "perlin":
        return PerlinNoise(frequency=2.0, seed=seed)
    if kind == "wavelet":
        return WaveletNoise(frequency=2.0, seed=seed, tile_size=8)
    if kind == "perlin-octaves":
        return PerlinNoise(frequency=2.0, seed=seed, octaves=2)
    return Fractal(GaborNoise(frequency=2.0, impulses=8.0), octaves=2, seed=seed)


KINDS = ["gabor", "perlin", "wavelet", "perlin-octaves", "fractal-gabor"]
POINTS = np.random.default_rng(4).uniform(-3.0, 3.0, (24, 3))


def values(kind: str, seed: int) -> np.ndarray:
    return make(kind, seed).evaluate(POINTS, mode="solid", device="cpu").astype(np.float64)


@pytest.mark.parametrize("kind", KINDS)
def test_every_seed_bit_changes_the_noise(kind):
    """Flipping any one bit of a seed gives other noise (not one value the same: a field
    of its own, not a shifted copy that happens to agree at a point)."""
    base = values(kind, BASE_SEED)
    assert np.std(base) > 0.05
    same = []
    for bit in range(BITS):
        other = values(kind, BASE_SEED ^ (1 << bit))
        if np.max(np.abs(other - base)) < 1e-3 * np.std(base):
            same.append(bit)
    assert not same, f"these seed bits change nothing: {same}"


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(
    "seed, alias",
    [(1 << 64, 0), ((1 << 64) + BASE_SEED, BASE_SEED), (-1, 0), (-(1 << 63), 1 << 63)],
)
def test_a_seed_is_refused_or_makes_its_own_noise(kind, seed, alias):
    """A seed beyond the 64 bits every bit of which counts is either refused or gives
    noise other than the in-range seed it would truncate to."""
    try:
        got = values(kind, seed)
    except ValueError as exc:
        assert "seed" in str(exc)
        return
    assert np.max(np.abs(got - values(kind, alias))) > 1e-3


def test_octave_seeds_wrap_at_the_top_of_the_range():
    """The largest seed is accepted by an octave sum too (its octaves' seeds wrap)."""
    top = Fractal(GaborNoise(frequency=2.0, impulses=8.0), octaves=3, seed=(1 << 64) - 1)
    assert [layer.seed for layer in top.layers] == [(1 << 64) - 1, 0, 1]

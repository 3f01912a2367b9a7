"""The film sampler: where each pixel's samples sit on the film (pbrt-v4 `samplers.h`).

The pixel filter is a Gaussian of sigma 0.5 pixel. Sample s of pixel k sits at the pixel
centre plus a Gaussian offset: a 2D R2 low-discrepancy point (Roberts 2018) rotated per
pixel by a hash (Cranley-Patterson) and mapped by Box-Muller to N(0, sigma^2 I), so the
mean over a pixel's samples converges faster than with independent draws. With one sample
per pixel there is no offset. `film_samples` is the kernel's slow numpy twin.
"""

from __future__ import annotations

import sys

import numpy as np
import warp as wp

from . import _runtime
from .args import fold_seed_u32
from .camera import Camera

# no adjoints: nothing here is differentiated (faster compiles, import order irrelevant)
wp.set_module_options({"enable_backward": False})

PIXEL_SIGMA = 0.5  # the Gaussian pixel filter, in pixels
PLASTIC = 1.32471795724474602596  # R2 low-discrepancy sequence (Roberts 2018)
R2_ALPHA0 = wp.constant(1.0 / PLASTIC)
R2_ALPHA1 = wp.constant(1.0 / PLASTIC**2)


# ---------------------------------------------------------------------------------------
# helpers


@wp.func
def film_pcg(v: wp.uint32) -> wp.uint32:
    # PCG output permutation (Jarzynski & Olano 2020); `film_hash` is its numpy twin
    state = v * wp.uint32(747796405) + (wp.uint32(0) - wp.uint32(1403630843))  # 2891336453 mod 2^32
    word = ((state >> ((state >> wp.uint32(28)) + wp.uint32(4))) ^ state) * wp.uint32(277803737)
    return (word >> wp.uint32(22)) ^ word


@wp.func
def film_unit(h: wp.uint32) -> float:
    # the top 24 bits as a float in [0, 1)
    return float(h >> wp.uint32(8)) * (1.0 / 16777216.0)


@wp.func
def film_offset(pixel: int, sample: int, key: wp.uint32, sigma: float) -> wp.vec2:
    # a rotated R2 point (Cranley-Patterson, per pixel), Box-Muller to N(0, sigma^2)
    h0 = film_pcg(wp.uint32(pixel) ^ key)
    h1 = film_pcg(h0)
    k = float(sample) + 0.5
    u0 = film_unit(h0) + k * R2_ALPHA0
    u1 = film_unit(h1) + k * R2_ALPHA1
    u0 = u0 - wp.floor(u0)
    u1 = u1 - wp.floor(u1)
    r = sigma * wp.sqrt(-2.0 * wp.log(wp.max(1.0 - u0, 1.0e-7)))
    theta = 2.0 * wp.pi * u1
    return wp.vec2(r * wp.cos(theta), r * wp.sin(theta))


# ---------------------------------------------------------------------------------------
# kernels


@wp.kernel
def film_kernel(
    first: int,
    width: int,
    sample: int,
    jitter: int,
    key: wp.uint32,
    sigma: float,
    # outputs
    p_film: wp.array(dtype=wp.vec2),
):
    # film position of one pixel's sample: the centre, or a Gaussian offset from it
    tid = wp.tid()
    pixel = first + tid
    centre = wp.vec2(float(pixel % width) + 0.5, float(pixel // width) + 0.5)
    offset = wp.vec2(0.0)
    if jitter != 0:
        offset = film_offset(pixel, sample, key, sigma)
    p_film[tid] = centre + offset


# ---------------------------------------------------------------------------------------
# host side


def load(device=None) -> None:
    """Compile and load the film kernel once for `device`."""
    _runtime.load_modules([sys.modules[__name__]], _runtime.resolve_device(device))


def film_hash(v) -> np.ndarray:
    """numpy twin of `film_pcg` (PCG output permutation) on uint32 arrays."""
    with np.errstate(over="ignore"):  # uint32 arithmetic wraps, as in the kernel
        state = np.asarray(v, dtype=np.uint32) * np.uint32(747796405) + np.uint32(2891336453)
        shift = (state >> np.uint32(28)) + np.uint32(4)
        word = ((state >> shift) ^ state) * np.uint32(277803737)
        return (word >> np.uint32(22)) ^ word


def film_key(seed: int) -> int:
    """The per-render hash key of the film sampler (any Python int seed)."""
    return int(film_hash(np.uint32(fold_seed_u32(seed))))


def film_samples(pixels, sample: int, sigma: float, seed: int = 0) -> np.ndarray:
    """Film offsets (n, 2) of sample `sample` of the given pixels: slow twin of the kernel.

    A 2D R2 low-discrepancy sequence (Roberts 2018), rotated per pixel by a hash
    (Cranley-Patterson) and mapped by Box-Muller to N(0, sigma^2 I): the mean over a
    pixel's samples converges faster than with independent draws.
    """
    h0 = film_hash(np.asarray(pixels, dtype=np.uint32) ^ np.uint32(film_key(seed)))
    h1 = film_hash(h0)
    k = sample + 0.5
    u0 = np.mod((h0 >> 8) / 16777216.0 + k / PLASTIC, 1.0)
    u1 = np.mod((h1 >> 8) / 16777216.0 + k / PLASTIC**2, 1.0)
    r = sigma * np.sqrt(-2.0 * np.log(np.maximum(1.0 - u0, 1e-7)))
    return np.stack([r * np.cos(2 * np.pi * u1), r * np.sin(2 * np.pi * u1)], -1)


def film_positions(
    camera: Camera, first: int, n: int, sample: int, spp: int, sigma: float, seed: int, device: str
):
    """(n,) wp.vec2 film positions of pixels first..first+n for one sample, on the device."""
    load(device)
    p_film = wp.empty(n, dtype=wp.vec2, device=device)
    wp.launch(
        film_kernel,
        dim=n,
        inputs=[first, camera.width, sample, int(spp > 1), wp.uint32(film_key(seed)), sigma],
        outputs=[p_film],
        device=device,
    )
    return p_film


__all__ = ["PIXEL_SIGMA", "film_hash", "film_key", "film_positions", "film_samples"]

"""The noise interface: what renders, bakes and the service may ask of a noise object.

pbrt-v4's textures see only a texture context; here a noise sees points, normals and
Gaussian footprints J (columns = the filter's 1-sigma axes in noise space, Sigma_f = J J^T),
in one of three modes: "planar" (2D points), "solid" (3D points) and "surface" (3D points
on a surface with its normals; Eqn 14's projected noise for Gabor noise). Every noise of
the core implements `Noise`: `GaborNoise`, `PerlinNoise`, `WaveletNoise`, the octave sum
`Fractal`, and `MappedNoise` (an object-to-noise map in front of any of them).

Two entry points evaluate the same kernels:

- `evaluate` takes host arrays of any float type, checks them and returns numpy values;
- `launch` takes Warp arrays already on the device (the renderer's hits), checks only
  their dtypes and returns a Warp array, with no copy to the host.

`variance(mode, truncated)` is the variance of the unfiltered noise, which colour maps
and grey images normalise by; `truncated=True` applies the energy Gabor kernels lose by
being cut at t (noises without truncation return the same number either way).
`power_spectrum(xi)` is the analytic spectrum S(xi) (Eqns 9, 12); only noises whose
`has_spectrum()` is true define it (Perlin and wavelet noise have none in closed form,
so an octave sum or a mapping of them has none either).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Noise(Protocol):
    """A noise field of the core (see the module docstring for the conventions)."""

    def evaluate(
        self, points, normals=None, footprint=None, mode: str = "solid", device=None
    ) -> np.ndarray:
        """Values at host points.

        points : (N, 3) float, or (N, 2) in planar mode
        normals : (N, 3) float, required in surface mode
        footprint : (N, 3, 2) float, or (N, 2, 2) in planar mode, optional (None: unfiltered)
        Returns (N,) float32.
        """
        ...

    def launch(
        self,
        points,
        normals=None,
        footprint_u=None,
        footprint_v=None,
        mode: str = "solid",
        values=None,
        device=None,
    ):
        """Values at device points, on the device.

        points : wp.array of vec3 (vec2 in planar mode), length N
        normals : wp.array of vec3 (surface mode), or None
        footprint_u, footprint_v : wp.array of vec3 (vec2 planar): J's columns, or None
        values : wp.array of float32 (N,) to write into, or None to allocate one
        Returns values : wp.array of float32 (N,).
        """
        ...

    def variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """Variance of the unfiltered noise in `mode`."""
        ...

    def has_spectrum(self) -> bool:
        """Whether `power_spectrum` is defined for this noise."""
        ...

    def power_spectrum(self, xi) -> np.ndarray:
        """S(xi) at frequencies xi (M, n), n = 2 planar, 3 solid; raises NotImplementedError
        where `has_spectrum()` is false."""
        ...


def check_noise(noise) -> None:
    """Raise ValueError("noise: ...") unless `noise` implements `Noise`."""
    if not isinstance(noise, Noise):
        raise ValueError(
            "noise: expected a noise object (evaluate, launch, variance, has_spectrum, "
            f"power_spectrum: warp_kernels.noise.Noise), got {type(noise).__name__}"
        )


def no_spectrum(noise) -> NotImplementedError:
    """The error `power_spectrum` raises for a noise with no analytic spectrum."""
    return NotImplementedError(f"{type(noise).__name__} has no analytic power spectrum")


__all__ = ["Noise", "check_noise", "no_spectrum"]

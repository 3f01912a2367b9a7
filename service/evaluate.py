"""From request parameters to values: noise construction, transforms, chunks.

No noise math lives here: the noise is a `warp_kernels` object (octaves included: the
core's `Fractal`, or the baselines' own octave sums); this module maps points, normals
and footprints into noise space and evaluates in bounded chunks, so that memory stays
bounded and a timed-out request stops at the next chunk boundary.
"""

from __future__ import annotations

import inspect
import threading
from dataclasses import dataclass

import numpy as np

import warp_kernels

from .problems import Problem
from .schemas import NoiseParams

_NOISE_ARGS = (
    "frequency",
    "bandwidth",
    "impulses",
    "spectrum",
    "direction",
    "angle",
    "truncation",
    "seed",
    "period",
    "band",
)
_CLASSES = {"gabor": "GaborNoise", "perlin": "PerlinNoise", "wavelet": "WaveletNoise"}


class Cancelled(Exception):
    """The request's time ran out; evaluation stopped between chunks."""


def available_types() -> list[str]:
    """Noise types whose class `warp_kernels` exports right now."""
    return [t for t, cls in _CLASSES.items() if hasattr(warp_kernels, cls)]


def noise_class(kind: str):
    cls = getattr(warp_kernels, _CLASSES[kind], None)
    if cls is None:
        raise Problem(
            422,
            f"type: {kind} noise is not available yet (available: {', '.join(available_types())})",
            field="noise.type",
            kind="not-available",
        )
    return cls


SINGULAR = 1e-9  # |det A| / prod |rows of A| below this: the transform is singular


def affine(transform, dim: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The transform as (A (dim, dim), t (dim,)); planar mode keeps the (x, y) block."""
    if transform is None:
        return None
    if transform.matrix is not None:
        m = np.asarray(transform.matrix, dtype=np.float64)
        a, t = m[:3, :3], m[:3, 3]
    else:
        s = 1.0 if transform.scale is None else transform.scale
        a = np.diag(np.broadcast_to(np.asarray(s, dtype=np.float64), (3,)))
        t = np.zeros(3) if transform.offset is None else np.asarray(transform.offset, float)
    a, t = a[:dim, :dim], t[:dim]
    # singular relative to its own size, not in absolute terms (a model in metres scaled by
    # 3e-10 is fine): |det A| against the product of its row lengths (Hadamard's bound)
    rows = float(np.prod(np.linalg.norm(a, axis=1)))
    if not rows > 0 or not abs(np.linalg.det(a)) > SINGULAR * rows:
        raise Problem(422, "transform: singular in this mode", field="noise.transform")
    return a, t


@dataclass
class Composed:
    """A core noise object (GaborNoise, Fractal, PerlinNoise, WaveletNoise) seen through an
    object-to-noise transform, with the request's filter switch."""

    noise: object
    transform: tuple[np.ndarray, np.ndarray] | None
    filter: bool

    def layers(self) -> list[tuple[object, float]]:
        """(noise, weight) per separately built octave: a Fractal's layers, else itself."""
        if isinstance(self.noise, warp_kernels.Fractal):
            return [(layer, self.noise.gain**k) for k, layer in enumerate(self.noise.layers)]
        return [(self.noise, 1.0)]

    def variance(self, mode: str, truncated: bool = False) -> float:
        """Variance of the unfiltered noise (all octaves); the transform does not change it.

        Gabor noise's is analytic (with the truncation loss when asked); Perlin and wavelet
        noise have no truncation, and their own `variance` says how it is obtained.
        """
        if truncated and all(isinstance(n, warp_kernels.GaborNoise) for n, _ in self.layers()):
            return float(self.noise.variance(mode, truncated=True))
        return float(self.noise.variance(mode))

    def evaluate(self, points, normals=None, footprint=None, mode="solid", device=None):
        """The core's evaluate() in object space: what renders and bakes call per hit."""
        points, normals, footprint = to_noise_space(self, points, normals, footprint)
        return self.noise.evaluate(
            points, normals=normals, footprint=footprint, mode=mode, device=device
        )

    def has_spectrum(self) -> bool:
        return all(hasattr(n, "power_spectrum") for n, _ in self.layers())

    def power_spectrum(self, xi: np.ndarray) -> np.ndarray:
        """S(xi) in object space: sum_k w_k^2 S_k(A^-T xi) / |det A| (independent octaves).

        xi : (M, n) float64, n = 2 planar, 3 solid.
        """
        det = 1.0
        if self.transform is not None:
            a = self.transform[0]
            xi = xi @ np.linalg.inv(a)  # rows: (A^-T xi)^T = xi^T A^-1
            det = abs(float(np.linalg.det(a)))
        total = np.zeros(len(xi))
        for noise, w in self.layers():
            total += w * w * noise.power_spectrum(xi)
        return total / det


def build(
    params: NoiseParams,
    dim: int,
    period=None,
    max_octaves: int = 16,
    max_impulses: float = float("inf"),
) -> Composed:
    """The core noise object for `params`; `period` (noise space) overrides params.period.

    Gabor octaves are the core's `Fractal` (octave k: frequency F0 lacunarity^k, seed + k,
    each filtered analytically with the same footprint); Perlin and wavelet noise sum
    their octaves in their own kernels. A parameter the chosen type does not take is a
    422 rather than silently ignored.
    """
    if params.octaves > max_octaves:
        raise Problem(422, f"octaves: at most {max_octaves} on this server", field="noise.octaves")
    if params.impulses > max_impulses:
        raise Problem(
            422, f"impulses: at most {max_impulses:g} on this server", field="noise.impulses"
        )
    cls = noise_class(params.type)
    accepted = set(inspect.signature(cls).parameters)
    for name in sorted(params.model_fields_set & (set(_NOISE_ARGS) | {"tile_size"})):
        if name not in accepted and getattr(params, name) is not None:
            raise Problem(
                422, f"{name}: not a parameter of {params.type} noise", field=f"noise.{name}"
            )
    if period is not None and "period" not in accepted:
        raise Problem(422, f"tileable: {params.type} noise takes no period", field="tileable")
    args = {k: getattr(params, k) for k in (*_NOISE_ARGS, "tile_size") if k in accepted}
    args = {k: v for k, v in args.items() if v is not None or k == "period"}
    if period is not None:
        args["period"] = period
    try:
        if params.type == "gabor":
            noise = warp_kernels.GaborNoise(**args)
            if params.octaves > 1:
                noise = warp_kernels.Fractal(
                    noise, octaves=params.octaves, lacunarity=params.lacunarity, gain=params.gain
                )
        else:
            noise = cls(
                **args, octaves=params.octaves, lacunarity=params.lacunarity, gain=params.gain
            )
    except ValueError as exc:  # the core's own checks: "<field>: ..."
        message = str(exc)
        head = message.partition(": ")[0]
        field = f"noise.{head}" if head.isidentifier() else "noise"
        raise Problem(422, message, field=field) from exc
    return Composed(noise, affine(params.transform, dim), params.filter)


def to_noise_space(noise: Composed, points, normals, footprint):
    """Apply the object-to-noise map: p -> A p + t, n -> A^-T n, J -> A J."""
    if noise.transform is None:
        return points, normals, footprint
    a, t = noise.transform
    points = points @ a.T + t
    if normals is not None:
        normals = normals @ np.linalg.inv(a)  # rows: (A^-T n)^T = n^T A^-1
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = normals / np.where(length > 0, length, 1.0)
    if footprint is not None:
        footprint = np.einsum("ij,njk->nik", a, footprint)
    return points, normals, footprint


def array_source(points, normals=None, footprint=None):
    """A chunk source over whole arrays: fetch(start, stop) -> (points, normals, footprint)."""

    def fetch(start: int, stop: int):
        return (
            points[start:stop],
            None if normals is None else normals[start:stop],
            None if footprint is None else footprint[start:stop],
        )

    return fetch


def evaluate(
    noise: Composed,
    n: int,
    fetch,
    mode: str,
    device: str,
    chunk: int,
    cancel: threading.Event | None = None,
) -> np.ndarray:
    """Values of the layered noise at n points, chunk by chunk.

    fetch(start, stop) gives one chunk in object space: points (M, 3) [(M, 2) planar],
    normals (M, 3) or None, footprint (M, 3, 2) [(M, 2, 2)] or None (ignored when
    noise.filter is false). Only one chunk's temporaries exist at a time.

    Returns
    -------
    values : (n,) float32; without a transform exactly what the core object's
        `evaluate` returns for the same arrays.
    """
    values = np.zeros(n, dtype=np.float32)
    for start in range(0, n, chunk):
        if cancel is not None and cancel.is_set():
            raise Cancelled()
        stop = min(n, start + chunk)
        p, nr, fp = fetch(start, stop)
        if not noise.filter:
            fp = None
        p, nr, fp = to_noise_space(noise, p, nr, fp)
        values[start:stop] = noise.noise.evaluate(
            p, normals=nr, footprint=fp, mode=mode, device=device
        )
    return values


def build_for_mesh(
    params: NoiseParams, mode: str, max_octaves: int, max_impulses: float
) -> Composed:
    """The noise of a render or bake: any type, octave sum and transform (object to noise
    space, applied to each hit point, normal and footprint). In `uv` mode the noise is
    planar over texture coordinates, where a 3D transform has no meaning: a 422."""
    if mode == "uv" and params.transform is not None:
        raise Problem(
            422,
            "transform: not available in uv mode (scale the uvs instead)",
            field="noise.transform",
        )
    return build(params, 3, max_octaves=max_octaves, max_impulses=max_impulses)

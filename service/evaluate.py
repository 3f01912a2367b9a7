"""From request parameters to values: noise construction, transforms, fractal sums, chunks.

No noise math lives here: each layer is a `warp_kernels` noise object, and this module only
composes them (an affine map into noise space, a weighted sum of octaves) and schedules the
evaluation in bounded chunks, so that memory stays bounded and a timed-out request stops
at the next chunk boundary.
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
    if abs(np.linalg.det(a)) < 1e-12:
        raise Problem(422, "transform: singular in this mode", field="noise.transform")
    return a, t


@dataclass
class Layered:
    """A fractal sum of noise layers: sum_k gain^k * noise_k(lacunarity^k * x)."""

    layers: list  # noise objects, one per octave
    scales: list[float]  # lacunarity^k
    weights: list[float]  # gain^k
    transform: tuple[np.ndarray, np.ndarray] | None
    filter: bool

    def variance(self, mode: str, truncated: bool = False) -> float | None:
        """Analytic variance of the sum (independent layers), None where a layer has none."""
        total = 0.0
        for noise, w in zip(self.layers, self.weights, strict=True):
            if not hasattr(noise, "variance"):
                return None
            try:
                v = noise.variance(mode, truncated=truncated)
            except TypeError:
                v = noise.variance(mode)
            total += w * w * v
        return total

    def power_spectrum(self, xi: np.ndarray) -> np.ndarray:
        """S(xi) of the sum in object space: sum_k w_k^2 S(A^-T xi / L^k) / (L^k)^n / |det A|.

        xi : (M, n) float64. Layer k at L^k x has the spectrum S(xi / L^k) / L^(k n).
        """
        n = xi.shape[1]
        det = 1.0
        if self.transform is not None:
            a = self.transform[0]
            xi = xi @ np.linalg.inv(a)  # rows: (A^-T xi)^T = xi^T A^-1
            det = abs(float(np.linalg.det(a)))
        total = np.zeros(len(xi))
        for noise, s, w in zip(self.layers, self.scales, self.weights, strict=True):
            total += w * w * noise.power_spectrum(xi / s) / s**n
        return total / det


def build(params: NoiseParams, dim: int, period=None, max_octaves: int = 16) -> Layered:
    """Noise layers for `params`; `period` (noise space) overrides params.period.

    Layer k is evaluated at L^k x, so its own period is L^k times the requested one: then
    the sum repeats with the requested period for any lacunarity.
    """
    if params.octaves > max_octaves:
        raise Problem(422, f"octaves: at most {max_octaves} on this server", field="noise.octaves")
    cls = noise_class(params.type)
    accepted = set(inspect.signature(cls).parameters)
    args = {k: getattr(params, k) for k in _NOISE_ARGS if k in accepted}
    if period is not None:
        args["period"] = period
    base_period = args.get("period")
    layers, scales, weights = [], [], []
    for k in range(params.octaves):
        scale = params.lacunarity**k
        layer_args = dict(args)
        if "seed" in accepted:
            layer_args["seed"] = params.seed + k
        if base_period is not None:
            layer_args["period"] = (np.asarray(base_period, dtype=np.float64) * scale).tolist()
        layers.append(cls(**layer_args))
        scales.append(scale)
        weights.append(params.gain**k)
    return Layered(layers, scales, weights, affine(params.transform, dim), params.filter)


def to_noise_space(noise: Layered, points, normals, footprint):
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
    noise: Layered,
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
    values : (n,) float32; with one layer and no transform exactly what the core's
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
        for layer, s, w in zip(noise.layers, noise.scales, noise.weights, strict=True):
            ps = p if s == 1.0 else p * s
            fs = fp if (fp is None or s == 1.0) else fp * s
            v = layer.evaluate(ps, normals=nr, footprint=fs, mode=mode, device=device)
            if len(noise.layers) == 1:
                values[start:stop] = v
            else:
                values[start:stop] += np.float32(w) * v
    return values

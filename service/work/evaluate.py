"""Noise values at many points, in bounded chunks.

The noise is a request's `noise_build.BuiltNoise` (a core object, mapped into noise space
by the core's `MappedNoise` when the request has a transform). Evaluation runs chunk by
chunk, so that memory stays bounded and a timed-out request stops at the next chunk
boundary.
"""

from __future__ import annotations

import threading

import numpy as np

from service.work.noise_build import BuiltNoise
from warp_kernels.noise import VECTOR_OUTPUTS, output_width

__all__ = ["Cancelled", "array_source", "evaluate", "output_shape"]


class Cancelled(Exception):
    """The request's time ran out; evaluation stopped between chunks."""


def array_source(points, normals=None, footprint=None):
    """A chunk source over whole arrays: fetch(start, stop) -> (points, normals, footprint)."""

    def fetch(start: int, stop: int):
        return (
            points[start:stop],
            None if normals is None else normals[start:stop],
            None if footprint is None else footprint[start:stop],
        )

    return fetch


def output_shape(n: int, output: str, mode: str) -> tuple[int, ...]:
    """(n,) for a scalar output, (n, k) for a vector one (the core's `output_width`)."""
    return (n, output_width(output, mode)) if output in VECTOR_OUTPUTS else (n,)


def evaluate(
    noise: BuiltNoise,
    n: int,
    fetch,
    mode: str,
    device: str,
    chunk: int,
    cancel: threading.Event | None = None,
    output: str = "value",
) -> np.ndarray:
    """The request's `output` of its noise at n points, chunk by chunk.

    fetch(start, stop) gives one chunk in object space: points (M, 3) [(M, 2) planar],
    normals (M, 3) or None, footprint (M, 3, 2) [(M, 2, 2)] or None (ignored when
    noise.filter is false). Only one chunk's temporaries exist at a time.

    Returns
    -------
    values : (n,) float32, or (n, k) float32 for a vector output (gradient: k = 3 solid,
        2 planar and surface); exactly what the core object's `evaluate` returns for the
        same arrays.
    """
    if 0 < n <= chunk:  # one chunk: the core's own array, not a copy of it
        if cancel is not None and cancel.is_set():
            raise Cancelled()
        p, nr, fp = fetch(0, n)
        values = noise.noise.evaluate(
            p,
            normals=nr,
            footprint=None if not noise.filter else fp,
            mode=mode,
            device=device,
            output=output,
        )
        return np.asarray(values, dtype=np.float32).reshape(output_shape(n, output, mode))
    values = np.empty(output_shape(n, output, mode), dtype=np.float32)  # every row written
    for start in range(0, n, chunk):
        if cancel is not None and cancel.is_set():
            raise Cancelled()
        stop = min(n, start + chunk)
        p, nr, fp = fetch(start, stop)
        if not noise.filter:
            fp = None
        values[start:stop] = noise.noise.evaluate(
            p, normals=nr, footprint=fp, mode=mode, device=device, output=output
        )
    return values

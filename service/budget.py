"""Work that stops in time, and work refused before it starts.

The cost of one noise value varies by orders of magnitude with its parameters (a
footprint spanning many cells, a short `period`, many octaves): a fixed chunk of points
can take milliseconds or minutes. So the service measures instead of guessing: before a
point, vertex or texel request is evaluated, a probe of a few hundred of its own points
(spread over the request) is timed on the worker. From it come

- the request's estimated seconds; above the budget (the request's time limit unless
  `GABORTEX_WORK_BUDGET_S` says otherwise) the request is refused with 413 naming the
  field, before the real work starts;
- the chunk size, so that one chunk takes about `CHUNK_S` and a cancelled or timed-out
  request frees its worker within a second.

Renders and bakes hand their noise evaluation to the core; `Stoppable` wraps their noise
so that it too is evaluated in timed chunks that check for cancellation in between.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .evaluate import Cancelled
from .problems import Problem

CHUNK_S = 0.1  # seconds one chunk of noise evaluation aims at
FIRST_PROBE = 256  # points of the first, quick probe
PROBE_BLOCKS = 2  # blocks of the second probe, spread across the request
PROBE_POINTS = 2048  # points per block: launch overhead small against their work
MIN_CHUNK = 256
# the first probe overstates cheap points by its launch overhead (a few us each): it
# refuses alone only when its estimate is this many times the budget
FIRST_MARGIN = 4.0


def _seconds_per_point(evaluate_block, n: int, blocks: int, size: int, cancel=None) -> float:
    """Seconds per point over `blocks` blocks of `size` points spread across [0, n),
    stopping between blocks when `cancel` is set."""
    size = max(1, min(n, size))
    starts = np.unique(np.linspace(0, n - size, blocks).astype(np.int64))
    t0 = time.perf_counter()
    for s in starts:
        if cancel is not None and cancel.is_set():
            raise Cancelled()
        evaluate_block(int(s), int(s) + size)
    return (time.perf_counter() - t0) / (size * len(starts))


def plan_chunks(
    noise,
    n: int,
    fetch,
    mode: str,
    device: str,
    max_chunk: int,
    budget_s: float,
    field: str,
    what: str,
    cancel=None,
) -> int:
    """The chunk size for evaluating n points of `fetch`, or 413 when their estimated time
    exceeds `budget_s`.

    fetch(start, stop) -> (points, normals, footprint) in object space, as for
    `evaluate.evaluate`; noise : the request's noise (its `evaluate` maps to noise space).
    A first probe of FIRST_PROBE points refuses what is far over the budget at little
    cost; a second one of PROBE_BLOCKS x PROBE_POINTS points spread over the request
    gives the estimate and the chunk size.
    """
    if n == 0:
        return max_chunk
    if cancel is not None and cancel.is_set():
        raise Cancelled()

    def block(start: int, stop: int) -> None:
        p, nr, fp = fetch(start, stop)
        noise.evaluate(p, nr, fp if noise.filter else None, mode=mode, device=device)

    per_point = _seconds_per_point(block, n, 1, FIRST_PROBE)
    if per_point * n <= FIRST_MARGIN * budget_s and n > FIRST_PROBE:
        # blocks of at most one chunk's time each, so that the probe stops in time too
        size = int(np.clip(CHUNK_S / max(per_point, 1e-12), 16, PROBE_POINTS))
        per_point = _seconds_per_point(block, n, PROBE_BLOCKS, size, cancel)
        margin = 1.0
    else:
        margin = 1.0 if n <= FIRST_PROBE else FIRST_MARGIN
    estimate = per_point * n
    if estimate > margin * budget_s:
        raise Problem(
            413,
            f"{field}: {n} {what} would take about {estimate:.3g} s to evaluate "
            f"({per_point * 1e6:.3g} us each), more than this server's budget of "
            f"{budget_s:g} s; send fewer, or cheaper parameters (smaller footprints, fewer "
            "octaves, a longer period)",
            field=field,
            kind="too-costly",
        )
    return int(np.clip(CHUNK_S / max(per_point, 1e-12), MIN_CHUNK, max_chunk))


class Stoppable:
    """A request's noise whose `evaluate` runs in chunks of about CHUNK_S seconds and
    raises `Cancelled` between them once `should_stop()` says so: what renders and bakes
    get, so that they stop at the next chunk. Everything else is the wrapped noise's."""

    def __init__(self, noise, should_stop: Callable[[], bool], max_chunk: int):
        self._noise = noise
        self._should_stop = should_stop
        self._chunk = MIN_CHUNK  # grows once the cost per point is known
        self._max_chunk = max_chunk

    # every method of `warp_kernels.noise.Noise` written out: a runtime-checkable protocol
    # looks methods up statically on Python 3.12+, where __getattr__ would not count

    def launch(
        self,
        points,
        normals=None,
        footprint_u=None,
        footprint_v=None,
        mode="solid",
        values=None,
        device=None,
        *,
        output="value",
    ):
        """Renders launch once per tile pass on device arrays; they stop between passes."""
        if self._should_stop():
            raise Cancelled()
        return self._noise.launch(
            points, normals, footprint_u, footprint_v, mode, values, device, output=output
        )

    def outputs(self, mode: str = "solid") -> tuple[str, ...]:
        return self._noise.outputs(mode)

    def variance(self, mode: str, truncated: bool = False) -> float:
        return self._noise.variance(mode, truncated=truncated)

    def gradient_variance(self, mode: str = "solid", truncated: bool = False) -> float:
        return self._noise.gradient_variance(mode, truncated=truncated)

    def has_spectrum(self) -> bool:
        return self._noise.has_spectrum()

    def power_spectrum(self, xi):
        return self._noise.power_spectrum(xi)

    @property
    def filter(self) -> bool:
        return self._noise.filter

    def evaluate(
        self, points, normals=None, footprint=None, mode="solid", device=None, *, output="value"
    ):
        n = len(points)
        out = None
        start = 0
        while start < n:
            if self._should_stop():
                raise Cancelled()
            stop = min(n, start + self._chunk)
            t0 = time.perf_counter()
            part = self._noise.evaluate(
                points[start:stop],
                None if normals is None else normals[start:stop],
                None if footprint is None else footprint[start:stop],
                mode=mode,
                device=device,
                output=output,
            )
            if out is None:  # (N,) or (N, k): the first chunk says which
                out = np.empty((n, *part.shape[1:]), dtype=np.float32)
            out[start:stop] = part
            per_point = (time.perf_counter() - t0) / (stop - start)
            self._chunk = int(np.clip(CHUNK_S / max(per_point, 1e-12), MIN_CHUNK, self._max_chunk))
            start = stop
        if out is None:  # no points: the noise says what shape an empty result has
            return self._noise.evaluate(
                points, normals, footprint, mode=mode, device=device, output=output
            )
        return out

"""Work that stops in time, and work refused before it starts.

The cost of one noise value varies by orders of magnitude with its parameters (a
footprint spanning many cells, a short `period`, many octaves): a fixed chunk of points
can take milliseconds or minutes. So the service measures instead of guessing: before a
point, vertex or texel request is evaluated, a probe of a few hundred of its own points
(spread over the request) is timed on the worker, evaluating the request's own output
(the phase or the gradient of the complex noise costs more than its value). From it come

- the request's estimated seconds; above the budget (the request's time limit unless
  `GABORTEX_WORK_BUDGET_S` says otherwise) the request is refused with 413 naming the
  field, before the real work starts;
- the chunk size, so that one chunk takes about `CHUNK_S` and a cancelled or timed-out
  request frees its worker within a second.

A call costs a fixed time besides its points (on CUDA: launches, staging, a synchronise;
tens of microseconds to a millisecond, against nanoseconds a point), so that the seconds
per point of a small probe overstate cheap points many times over. The two probes have
different sizes, and a line through their times, t = fixed + n x per point, separates
the two (`_fit`): the estimate is then per point x n plus fixed per chunk.

Renders and bakes take no chunk size from the probe (they launch per tile, or evaluate
through `Stoppable`), only its estimate (`estimate_seconds`): where the first, quick
probe's upper bound (every second on its points) is already far within what would change
the answer (the budget, and the time above which the work is a job), the second probe is
skipped: its line would lower that estimate unless the rows it adds cost more per point.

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


def _block_seconds(evaluate_block, n: int, blocks: int, size: int, cancel=None):
    """(mean seconds per call, points per call) over `blocks` calls of `size` points
    spread across [0, n), stopping between calls when `cancel` is set."""
    size = max(1, min(n, size))
    starts = np.unique(np.linspace(0, n - size, blocks).astype(np.int64))
    t0 = time.perf_counter()
    for s in starts:
        if cancel is not None and cancel.is_set():
            raise Cancelled()
        evaluate_block(int(s), int(s) + size)
    return (time.perf_counter() - t0) / len(starts), size


def _fit(small: tuple[float, int], large: tuple[float, int]) -> tuple[float, float]:
    """(fixed seconds per call, seconds per point) of the line t = fixed + n x per_point
    through two probes' (seconds, points). Where the probes cannot separate the two (equal
    sizes; the larger no slower: noise, or a first call's one-time costs), every second
    is put on the points, as an upper bound: (0, seconds / points of the larger)."""
    (t_a, n_a), (t_b, n_b) = sorted([small, large], key=lambda p: p[1])
    upper = t_b / n_b
    if n_b <= n_a or not t_b > t_a:
        return 0.0, upper
    per_point = (t_b - t_a) / (n_b - n_a)
    fixed = min(max(t_a - n_a * per_point, 0.0), t_a)
    return fixed, per_point


# the first probe times half the request's probe rows (spread over it): it skips the
# second probe only when its upper bound is within this share of every threshold
FIRST_ENOUGH = 0.5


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
    output: str = "value",
) -> int:
    """The chunk size for evaluating n points of `fetch`, or 413 when their estimated time
    exceeds `budget_s` (`_plan`)."""
    return _plan(noise, n, fetch, mode, device, max_chunk, budget_s, field, what, cancel, output)[0]


def estimate_seconds(
    noise,
    n: int,
    fetch,
    mode: str,
    device: str,
    budget_s: float,
    field: str,
    what: str,
    cancel=None,
    output: str = "value",
    decide_s: float | None = None,
) -> float:
    """The estimated seconds of evaluating n points of `fetch` (arguments as for
    `plan_chunks`), or 413 above `budget_s`: for work that takes no chunk size from it.

    decide_s : another threshold the caller compares the estimate with (the seconds above
    which work becomes a job). When the first probe is quick and its upper bound is at
    most FIRST_ENOUGH of both thresholds, that bound is returned without the second probe.
    """
    enough = FIRST_ENOUGH * min(budget_s, budget_s if decide_s is None else decide_s)
    return _plan(
        noise, n, fetch, mode, device, 1 << 62, budget_s, field, what, cancel, output, enough
    )[1]


def _plan(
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
    output: str = "value",
    enough_s: float | None = None,
) -> tuple[int, float]:
    """(chunk size, estimated seconds) for evaluating n points of `fetch`, or 413 when
    their estimated time exceeds `budget_s`.

    fetch(start, stop) -> (points, normals, footprint) in object space, as for
    `evaluate.evaluate`; noise : the request's noise (its `evaluate` maps to noise space);
    output : the output the request evaluates (the probe times that one).
    A first probe of FIRST_PROBE points refuses what is far over the budget at little
    cost (when it took longer than a chunk: then the call's fixed cost is a small part);
    a second one of PROBE_BLOCKS x PROBE_POINTS points spread over the request gives,
    with the first, the line of fixed and per-point cost (`_fit`): the estimate and the
    chunk size. enough_s : a quick first probe whose upper bound, per point x n, is at
    most this is the answer (chunk 0: not planned). Where every point costs the same, the
    fitted estimate is at most that bound (the call's fixed cost spread over chunks of at
    least FIRST_PROBE points, not over each FIRST_PROBE points); the second probe raises
    it only where the rows it adds cost more per point, which FIRST_ENOUGH leaves room for.
    """
    if n == 0:
        return max_chunk, 0.0
    if cancel is not None and cancel.is_set():
        raise Cancelled()

    def block(start: int, stop: int) -> None:
        p, nr, fp = fetch(start, stop)
        noise.evaluate(p, nr, fp if noise.filter else None, mode=mode, device=device, output=output)

    first = _block_seconds(block, n, 1, FIRST_PROBE)
    fixed, per_point = 0.0, first[0] / first[1]
    # a quick first probe may be mostly the call's fixed cost: never refused on it alone
    quick = first[0] <= CHUNK_S
    if quick and enough_s is not None and per_point * n <= enough_s:
        return 0, per_point * n
    if n > FIRST_PROBE and (quick or per_point * n <= FIRST_MARGIN * budget_s):
        # blocks of at most one chunk's time each, so that the probe stops in time too
        size = int(np.clip(CHUNK_S / max(per_point, 1e-12), 16, PROBE_POINTS))
        fixed, per_point = _fit(first, _block_seconds(block, n, PROBE_BLOCKS, size, cancel))
        margin = 1.0
    else:
        margin = 1.0 if n <= FIRST_PROBE else FIRST_MARGIN
    chunk = int(np.clip((CHUNK_S - min(fixed, CHUNK_S / 2)) / max(per_point, 1e-12), 1, 2**62))
    chunk = int(np.clip(chunk, MIN_CHUNK, max_chunk))
    estimate = per_point * n + fixed * -(-n // chunk)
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
    return chunk, estimate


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

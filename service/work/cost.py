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

Renders and bakes are estimated up front too (`check_render`, `check_bake`; refused with
413 before they start). A render evaluates the noise once per sample that hits the mesh
(at most pixels x spp), a bake once per covered texel (at most resolution^2). Their cost
per evaluation depends on the noise (octaves, impulses, period) and on the footprints (a
pixel or texel seen far away or at a grazing angle spans many cells), so it is measured,
not guessed: the noise is timed at a few hundred of the mesh's own vertices with the
footprint a pixel (or a texel) would have there, through `plan_chunks`, and the count of
evaluations is the upper bound above. Ray casting and rasterization are not in the
estimate: they are bounded by the face, pixel and sample limits. A bake with a normal map
or a bumped render evaluates the gradient beside the value: its probe times both
(`with_gradient`).
"""

from __future__ import annotations

import asyncio
import functools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from service.problems import Problem
from service.work import geometry
from service.work.evaluate import Cancelled
from warp_kernels.bake import TEXEL_SIGMA
from warp_kernels.mesh import gather_rows
from warp_kernels.noise import EvalContext, ForwardingNoise
from warp_kernels.render import NOISE_MODE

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


@dataclass(frozen=True)
class Workload:
    """What the probe times: n points of `fetch` through a request's `noise`, in `mode`
    on `device`, for `output`; a 413 names `field` and counts the points as `what`.

    fetch(start, stop) -> (points, normals, footprint) in object space, as for
    `evaluate.evaluate`; noise : the request's noise (its `evaluate` maps to noise space);
    output : the output the request evaluates (the probe times that one); rows : the
    first rows fetch can give yet (a body still arriving), the probe's points drawn from
    them, or None: all n."""

    noise: object
    n: int
    fetch: Callable
    mode: str
    device: str
    field: str
    what: str
    cancel: threading.Event | None = None
    output: str = "value"
    rows: int | None = None


def plan_chunks(work: Workload, *, max_chunk: int, budget_s: float) -> int:
    """The chunk size for evaluating the work's points, or 413 when their estimated time
    exceeds `budget_s` (`_plan`)."""
    return _plan(work, max_chunk=max_chunk, budget_s=budget_s)[0]


def estimate_seconds(work: Workload, *, budget_s: float, decide_s: float | None = None) -> float:
    """The estimated seconds of evaluating the work's points, or 413 above `budget_s`: for
    work that takes no chunk size from it.

    decide_s : another threshold the caller compares the estimate with (the seconds above
    which work becomes a job). When the first probe is quick and its upper bound is at
    most FIRST_ENOUGH of both thresholds, that bound is returned without the second probe.
    """
    enough = FIRST_ENOUGH * min(budget_s, budget_s if decide_s is None else decide_s)
    return _plan(work, max_chunk=1 << 62, budget_s=budget_s, enough_s=enough)[1]


def _plan(
    work: Workload, *, max_chunk: int, budget_s: float, enough_s: float | None = None
) -> tuple[int, float]:
    """(chunk size, estimated seconds) for evaluating the work's n points, or 413 when
    their estimated time exceeds `budget_s`.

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
    noise, n, cancel = work.noise, work.n, work.cancel
    if n == 0:
        return max_chunk, 0.0
    if cancel is not None and cancel.is_set():
        raise Cancelled()

    def block(start: int, stop: int) -> None:
        p, nr, fp = work.fetch(start, stop)
        fp = fp if noise.filter else None
        noise.evaluate(p, nr, fp, mode=work.mode, device=work.device, output=work.output)

    # one point off the clock first: what a noise does once, on its first use (a wavelet
    # tile built to its period, 0.3 s for 128^3 cells; a table put on the device), is
    # not a cost per point, and timed it would be multiplied by n
    span = n if work.rows is None else max(1, min(n, work.rows))  # rows the probe may read
    block(0, 1)
    first = _block_seconds(block, span, 1, FIRST_PROBE)
    fixed, per_point = 0.0, first[0] / first[1]
    # a quick first probe may be mostly the call's fixed cost: never refused on it alone
    quick = first[0] <= CHUNK_S
    if quick and enough_s is not None and per_point * n <= enough_s:
        return 0, per_point * n
    if n > FIRST_PROBE and (quick or per_point * n <= FIRST_MARGIN * budget_s):
        # blocks of at most one chunk's time each, so that the probe stops in time too
        size = int(np.clip(CHUNK_S / max(per_point, 1e-12), 16, PROBE_POINTS))
        fixed, per_point = _fit(first, _block_seconds(block, span, PROBE_BLOCKS, size, cancel))
        margin = 1.0
    else:
        margin = 1.0 if n <= FIRST_PROBE else FIRST_MARGIN
    chunk = int(np.clip((CHUNK_S - min(fixed, CHUNK_S / 2)) / max(per_point, 1e-12), 1, 2**62))
    chunk = int(np.clip(chunk, MIN_CHUNK, max_chunk))
    estimate = per_point * n + fixed * -(-n // chunk)
    if estimate > margin * budget_s:
        raise Problem(
            413,
            f"{work.field}: {n} {work.what} would take about {estimate:.3g} s to evaluate "
            f"({per_point * 1e6:.3g} us each), more than this server's budget of "
            f"{budget_s:g} s; send fewer, or cheaper parameters (smaller footprints, fewer "
            "octaves, a longer period)",
            field=work.field,
            kind="too-costly",
        )
    return chunk, estimate


class Stoppable(ForwardingNoise):
    """A request's noise whose `evaluate` runs in chunks of about CHUNK_S seconds and
    raises `Cancelled` between them once `should_stop()` says so: what renders and bakes
    get, so that they stop at the next chunk. Everything else is the wrapped noise's."""

    def __init__(self, noise, should_stop: Callable[[], bool], max_chunk: int):
        super().__init__(noise)
        self._should_stop = should_stop
        self._chunk = MIN_CHUNK  # grows once the cost per point is known
        self._max_chunk = max_chunk

    def launch(self, ctx: EvalContext, values=None):
        """Renders launch once per tile pass on device arrays; they stop between passes."""
        if self._should_stop():
            raise Cancelled()
        return self.noise.launch(ctx, values)

    @property
    def filter(self) -> bool:
        return self.noise.filter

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
            part = self.noise.evaluate(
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
            return self.noise.evaluate(
                points, normals, footprint, mode=mode, device=device, output=output
            )
        return out


# -- renders and bakes ----------------------------------------------------------------------

PROBE_VERTICES = 512  # vertices the probe points are drawn from (spread over the mesh)


async def refuse_if_costly(scheduler, as_job: bool, check, *args, **kwargs) -> float:
    """Run `check(*args, **kwargs, cancel=...)` (`check_render`, `check_bake`): on the
    worker for a request answered now (it waits for the worker anyway, and the probe's
    timing is then undisturbed), in a thread beside it for a job, whose POST answers at
    once (202 or 413) even while the worker is busy. Returns the estimated seconds."""
    if as_job:
        return await asyncio.to_thread(check, *args, **kwargs, cancel=None)
    return await scheduler.submit(functools.partial(check, *args, **kwargs))


async def becomes_job(scheduler, settings, as_job: bool, check, **kwargs) -> bool:
    """Whether work runs as a job: it is one already (`as_job`), or its noise work is
    estimated longer than the seconds after which work becomes one; 413 above its time
    limit (both from `settings.work_limits`). `check` (`check_render`, `check_bake`)
    takes `kwargs` and those limits; it runs as `refuse_if_costly` says."""
    limit_s, job_after_s = settings.work_limits(as_job)
    seconds = await refuse_if_costly(
        scheduler, as_job, check, **kwargs, budget_s=limit_s, decide_s=job_after_s
    )
    return as_job or seconds > job_after_s


class with_gradient(ForwardingNoise):  # noqa: N801 (reads as the function it stands for)
    """`noise` for the probe of work that evaluates the gradient beside each value (a
    normal-map bake, a bumped render): each probed evaluation does both."""

    def __init__(self, noise):
        super().__init__(noise)
        self.filter = noise.filter

    def evaluate(
        self, points, normals=None, footprint=None, mode="solid", device=None, output="value"
    ):
        kw = {"mode": mode, "device": device}
        self.noise.evaluate(points, normals, footprint, output="gradient", **kw)
        return self.noise.evaluate(points, normals, footprint, output=output, **kw)


def _spread(n: int, m: int) -> np.ndarray:
    """About m of n rows spread evenly, every other one first: the probe's first block
    (`FIRST_PROBE`, half of them) is then spread over the whole mesh too."""
    k = np.unique(np.linspace(0, n - 1, min(n, m)).astype(np.int64))
    return np.concatenate([k[0::2], k[1::2]])


def _cyclic(points, normals, footprint):
    """fetch(start, stop) over an endless repetition of the probe arrays."""
    m = len(points)

    def fetch(start: int, stop: int):
        k = np.arange(start, stop) % m
        return points[k], None if normals is None else normals[k], footprint[k]

    return fetch


def check_render(
    noise,
    mode,
    vertices,
    normals,
    uvs,
    camera,
    samples,
    budget_s,
    field,
    device,
    cancel=None,
    decide_s=None,
) -> float:
    """The estimated seconds of `samples` noise evaluations at this camera's pixel
    footprints; 413 naming `field` when longer than `budget_s`. decide_s : the seconds
    above which the render becomes a job (`estimate_seconds`).

    vertices, normals : (V, 3) float64; uvs : (V, 2) float64 or None; camera : the render's
    `Camera`; mode : the render mode ("surface", "solid", "uv").
    """
    k = _spread(len(vertices), PROBE_VERTICES)
    # normals made on the device stay there: only the probe's rows come back
    p, nrm = vertices[k], gather_rows(normals, k)
    # a pixel's 1-sigma footprint at depth d is about d * tan(fov/2) / (H/2) / 2 wide
    depth = np.linalg.norm(p - np.asarray(camera.position), axis=1)
    radius = 0.5 * np.maximum(depth, 1e-12) * camera.pixel_scale()
    noise_mode = NOISE_MODE[mode]
    if noise_mode == "planar":
        extent = float(np.ptp(vertices, axis=0).max()) or 1.0
        scale = float(np.ptp(uvs, axis=0).max()) / extent
        fp = np.zeros((len(k), 2, 2))
        fp[:, 0, 0] = fp[:, 1, 1] = radius * scale
        fetch = _cyclic(uvs[k], None, fp)
    else:
        fp = geometry.surface_footprints(nrm, radius)
        fetch = _cyclic(p, nrm if noise_mode == "surface" else None, fp)
    what = "samples (pixels x spp)"
    work = Workload(noise, samples, fetch, noise_mode, device, field, what, cancel)
    return estimate_seconds(work, budget_s=budget_s, decide_s=decide_s)


def check_bake(
    noise, mode, vertices, faces, normals, resolution, budget_s, device, cancel=None,
    decide_s=None, texels=None,
) -> float:  # fmt: skip
    """The estimated seconds of resolution^2 texels of this noise (or `texels`, a MIP
    chain's, at level 0's footprint); 413 naming `resolution` when longer than `budget_s`.
    The texel footprint is that of the surface spread over the texture (sqrt(area /
    resolution^2) per texel side, TEXEL_SIGMA of it); decide_s as for `check_render`."""
    texels = texels or resolution * resolution
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # |.| = 2 * area
    area = 0.5 * float(np.linalg.norm(cross, axis=1).sum())
    radius = TEXEL_SIGMA * math.sqrt(max(area, 1e-300) / (resolution * resolution))
    k = _spread(len(vertices), PROBE_VERTICES)
    nrm = normals[k]
    fp = geometry.surface_footprints(nrm, np.full(len(k), radius))
    fetch = _cyclic(vertices[k], nrm if mode == "surface" else None, fp)
    work = Workload(noise, texels, fetch, mode, device, "resolution", "texels", cancel)
    return estimate_seconds(work, budget_s=budget_s, decide_s=decide_s)

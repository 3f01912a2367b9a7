"""Admission, device choice and off-loop evaluation.

Each evaluation request is admitted into a bounded queue (429 with Retry-After when it is
full), waits for the kernels to be loaded, then runs in a worker thread so that the event
loop keeps answering health checks.

Admission is a reservation: `Admission` (ASGI middleware) takes a `Slot` for every
evaluation POST before its body is read, and the work the request submits (or the job it
starts) holds the same slot; the slot is freed when the last of them lets go, whatever
the path (an answer, an error, a client gone mid-body, a cancelled task). So a burst of
requests cannot all read and decode their bodies and then be refused: those beyond the
queue are refused before a byte of their body is read.

A request that exceeds its time limit answers 503; its worker notices at the next chunk
boundary (`evaluate.Cancelled`) and stops, and the request keeps its place in the queue
until the worker is really free, so a flood of timed-out requests cannot pile up work
behind the queue's back.

Keys share the queue and the workers fairly:
- one key holds at most `key_slots` of the queue's places (bodies in flight included), so
  that slow uploads or a burst of one key leave room for the others;
- jobs run in a lane of their own (`job_workers` threads, `JobLane`), never on the workers
  that answer requests, and hold no place in the queue while they wait or run: a long job
  cannot make another key's one-point request wait for it. The lane takes the next job
  from the key with the fewest jobs running, the one served longest ago first, so a key
  with many jobs waits behind one with few.
In open mode (no keys) every client is one key: the per-key bounds are the queue's own.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import ctypes
import ctypes.util
import logging
import math
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor

import warp_kernels
from service.edge.auth import OPEN
from service.problems import Problem, send_problem
from service.work.evaluate import Cancelled

log = logging.getLogger("service")

# the routes whose requests are admitted (POST) before their body is read
EVALUATION_PATHS = frozenset(
    {"/v1/noise/points", "/v1/noise/mesh", "/v1/texture", "/v1/spectrum", "/v1/render", "/v1/bake"}
)
_REQUEST_SLOT: contextvars.ContextVar[Slot | None] = contextvars.ContextVar(
    "gabortex_request_slot", default=None
)


def _malloc_trim():
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc: nothing to hand back
        return None


_TRIM = _malloc_trim()


def release_memory() -> None:
    """Hand freed heap pages back to the system after each evaluation (glibc keeps them
    in its arenas otherwise, and a burst of large requests leaves the RSS at its peak)."""
    if _TRIM is not None:
        _TRIM(0)


def choose_device(requested: str | None) -> str:
    """CUDA when present, else the CPU; `GABORTEX_DEVICE` (requested) overrides."""
    return warp_kernels.resolve_device(requested)


class Slot:
    """One place in the queue, held by the request that reserved it and by the work it
    submits; freed (the queue's count drops) when the last holder releases it."""

    def __init__(self, scheduler: Scheduler, owner: str = OPEN):
        self._scheduler = scheduler
        self.owner = owner
        self._holds = 1

    @property
    def held(self) -> bool:
        return self._holds > 0

    def hold(self) -> Slot:
        self._holds += 1
        return self

    def release(self) -> None:
        if self._holds:
            self._holds -= 1
            if not self._holds:
                self._scheduler._free(self.owner)


class Admission:
    """ASGI middleware: an evaluation POST reserves its slot before its body is read
    (429 problem+json when the queue is full), and releases it when it ends, however."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        app_state = getattr(scope.get("app"), "state", None)
        scheduler = getattr(app_state, "scheduler", None)
        if (
            scheduler is None
            or scope["type"] != "http"
            or scope.get("method") != "POST"
            or scope.get("path") not in EVALUATION_PATHS
        ):
            return await self.app(scope, receive, send)
        try:
            slot = scheduler.reserve(scope.get("state", {}).get("principal", OPEN))
        except Problem as exc:
            return await send_problem(scope, send, exc)
        token = _REQUEST_SLOT.set(slot)
        try:
            await self.app(scope, receive, send)
        finally:
            _REQUEST_SLOT.reset(token)
            slot.release()


class Scheduler:
    """A bounded queue in front of a small pool of evaluation threads, and a lane of job
    threads beside it.

    queue_depth : requests admitted at once (running + waiting).
    workers : evaluations running at the same time (each uses every CPU core already).
    key_slots : places in the queue one key may hold (None: the whole queue).
    job_workers : jobs running at the same time, on threads of their own.
    """

    def __init__(
        self,
        queue_depth: int,
        workers: int,
        timeout_s: float,
        startup_timeout_s: float,
        key_slots: int | None = None,
        job_workers: int = 1,
    ):
        self.queue_depth = queue_depth
        self.workers = workers
        self.timeout_s = timeout_s
        self.startup_timeout_s = startup_timeout_s
        self.key_slots = min(queue_depth, key_slots or queue_depth)
        self.admitted = 0
        self.held: dict[str, int] = {}  # places in the queue by key
        self.ready = asyncio.Event()
        self.settled = asyncio.Event()  # start-up ended, ready or failed
        self.failed: str | None = None
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix="gabortex-eval")
        self._job_pool = ThreadPoolExecutor(job_workers, thread_name_prefix="gabortex-job")
        self.lane = JobLane(job_workers)
        self._cancels: set[threading.Event] = set()  # of the evaluations not yet finished
        self._mean_s = 0.5  # running mean of evaluation times, for Retry-After

    def refuse_if_full(self, owner: str = OPEN) -> None:
        """429 now when the queue is full, or when `owner` holds its share of it."""
        if self.admitted >= self.queue_depth:
            raise Problem(
                429,
                f"the evaluation queue is full ({self.queue_depth} requests); retry later",
                headers={"Retry-After": str(self.retry_after())},
            )
        held = self.held.get(owner, 0)
        if owner != OPEN and held >= self.key_slots:
            wait = max(1, math.ceil(self._mean_s * held / self.workers))
            raise Problem(
                429,
                f"this key holds {held} of the evaluation queue's places, its share "
                f"({self.key_slots} of {self.queue_depth}); retry when one of them is answered",
                headers={"Retry-After": str(wait)},
            )

    def reserve(self, owner: str = OPEN) -> Slot:
        """A place in the queue for `owner`, taken now (429 when it is full, or when the
        key holds its share)."""
        self.refuse_if_full(owner)
        self.admitted += 1
        self.held[owner] = self.held.get(owner, 0) + 1
        return Slot(self, owner)

    def _free(self, owner: str) -> None:
        self.admitted -= 1
        left = self.held.get(owner, 1) - 1
        if left > 0:
            self.held[owner] = left
        else:
            self.held.pop(owner, None)

    def claim(self) -> Slot:
        """The slot the current request reserved (held once more), else a new one: the
        work of an admitted request never meets a full queue."""
        slot = _REQUEST_SLOT.get()
        if slot is not None and slot.held and slot._scheduler is self:
            return slot.hold()
        return self.reserve()

    def retry_after(self) -> int:
        """Seconds until a slot is likely free: the queue ahead, drained by the workers."""
        return max(1, math.ceil(self._mean_s * self.admitted / self.workers))

    async def run_startup(self, fn) -> None:
        """Run the start-up work (kernel loading, warm evaluation) in a thread, then ready."""
        try:
            await asyncio.get_running_loop().run_in_executor(self._pool, fn)
        except Exception as exc:  # the service stays up and says why it is not ready
            self.failed = f"{type(exc).__name__}: {exc}"
            log.exception("start-up failed; /readyz stays 503")
            raise
        else:
            self.ready.set()
        finally:
            self.settled.set()  # wakes the requests waiting for start-up either way

    async def submit(self, fn, *args, timeout_s: float | None = None, slot: Slot | None = None):
        """Run fn(*args, cancel=event) in a worker; 429 when full, 503 past the time limit.

        timeout_s overrides the request time limit; slot : a hold on a slot (`claim`)
        that this call takes over and releases once the worker is done; None: the
        current request's slot, or a new one.
        """
        limit = self.timeout_s if timeout_s is None else timeout_s
        slot = self.claim() if slot is None else slot
        released = False

        def release(_=None):
            nonlocal released
            if not released:
                released = True
                slot.release()

        try:
            await self._wait_ready()
        except BaseException:
            release()
            raise
        return await self._run(self._pool, fn, args, limit, release, threading.Event())

    async def submit_job(self, fn, owner: str, timeout_s: float, stop: threading.Event):
        """Run fn(cancel=event) on the job lane once it is `owner`'s turn (`JobLane`);
        `stop` (the job cancelled) set while it waits for its turn ends the wait
        (`Cancelled`). The time limit counts from the turn. No place in the request queue
        is held."""
        await self._wait_ready()
        try:
            await self.lane.acquire(owner, stop)
        except Cancelled:
            raise Problem(503, "evaluation cancelled", kind="timeout") from None
        t0 = time.monotonic()

        def release(_=None):
            self.lane.release(owner, time.monotonic() - t0)

        return await self._run(self._job_pool, fn, (), timeout_s, release, threading.Event())

    async def _run(self, pool, fn, args, limit: float, release, cancel: threading.Event):
        self._cancels.add(cancel)
        loop = asyncio.get_running_loop()
        started = time.monotonic()
        done = False

        def finished(_=None):
            nonlocal done
            if not done:
                done = True
                self._cancels.discard(cancel)
                release()

        def call():
            if cancel.is_set():
                raise Cancelled()
            t0 = time.monotonic()
            try:
                return fn(*args, cancel=cancel)
            finally:
                if pool is self._pool:
                    self._mean_s = 0.8 * self._mean_s + 0.2 * (time.monotonic() - t0)
                release_memory()

        try:
            future = loop.run_in_executor(pool, call)
        except BaseException:
            finished()
            raise
        future.add_done_callback(finished)
        try:
            return await asyncio.wait_for(asyncio.shield(future), limit)
        except TimeoutError:
            cancel.set()
            raise Problem(
                503,
                f"evaluation exceeded the time limit of {limit:g} s "
                f"(after {time.monotonic() - started:.2f} s)",
                kind="timeout",
                headers={"Retry-After": str(self.retry_after())},
            ) from None
        except Cancelled:
            raise Problem(503, "evaluation cancelled", kind="timeout") from None

    async def _wait_ready(self) -> None:
        if self.ready.is_set():
            return
        try:
            await asyncio.wait_for(self.settled.wait(), self.startup_timeout_s)
        except TimeoutError:
            raise Problem(
                503, "kernels are still loading", kind="not-ready", headers={"Retry-After": "5"}
            ) from None
        if self.failed:
            raise Problem(503, f"kernels failed to load: {self.failed}", kind="not-ready")

    def shutdown(self) -> None:
        """Stop: queued work is dropped, running work stops at its next chunk."""
        for cancel in list(self._cancels):
            cancel.set()
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._job_pool.shutdown(wait=False, cancel_futures=True)


class JobLane:
    """Turns on the job threads, shared fairly between keys: when a thread frees, the
    next job is the oldest of the key with the fewest jobs running, among those the key
    served longest ago. A key that starts many jobs thus waits behind one that starts few,
    and every key's first job is next but one whatever the others queued."""

    def __init__(self, workers: int):
        self.workers = workers
        self.busy = 0
        self.running: dict[str, int] = {}
        self.waiting: dict[str, deque[asyncio.Future]] = {}
        self._turn = 0
        self._served: dict[str, int] = {}  # key -> the turn it last got
        self.mean_s = 5.0  # running mean of job times, for Retry-After

    def ahead_of(self, owner: str) -> int:
        """Jobs of `owner` queued or running on this lane."""
        return self.running.get(owner, 0) + len(self.waiting.get(owner, ()))

    def wait_s(self, jobs: int) -> float:
        """About how long `jobs` jobs take on the lane."""
        return self.mean_s * max(1, jobs) / self.workers

    async def acquire(self, owner: str, cancel: threading.Event | None = None) -> None:
        future = asyncio.get_running_loop().create_future()
        self.waiting.setdefault(owner, deque()).append(future)
        self._grant()
        try:
            while not future.done():
                if cancel is not None and cancel.is_set():
                    raise Cancelled()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(asyncio.shield(future), 0.25)
        except BaseException:
            queue = self.waiting.get(owner)
            if future.done() and not future.cancelled():
                self.release(owner)  # granted meanwhile: handed on
            elif queue is not None and future in queue:
                queue.remove(future)
                if not queue:
                    del self.waiting[owner]
            raise

    def release(self, owner: str, seconds: float | None = None) -> None:
        if seconds is not None:
            self.mean_s = 0.8 * self.mean_s + 0.2 * seconds
        self.busy -= 1
        left = self.running.get(owner, 1) - 1
        if left > 0:
            self.running[owner] = left
        else:
            self.running.pop(owner, None)
        self._grant()

    def _grant(self) -> None:
        while self.busy < self.workers and self.waiting:
            owner = min(
                self.waiting, key=lambda o: (self.running.get(o, 0), self._served.get(o, -1))
            )
            queue = self.waiting[owner]
            future = queue.popleft()
            if not queue:
                del self.waiting[owner]
            if future.done():  # its waiter left
                continue
            self.busy += 1
            self.running[owner] = self.running.get(owner, 0) + 1
            self._served[owner] = self._turn
            self._turn += 1
            future.set_result(None)

"""Long renders and bakes as jobs: `run_or_start`, an in-memory store, progress,
cancellation, expiry.

`run_or_start` is the one way a route runs a render or bake: now (the answer is its
result, with its stage timings in `X-Gabortex-Timings`) or as a job (202 and a Location).

A job's work runs through the same `Scheduler` as every request (admission, worker
threads, device), under the job time limit instead of the request one. Its state moves
queued -> running -> done | failed | cancelled; a finished job keeps its result (or its
error) until it is fetched, which removes the job, or until `job_ttl_s` passes, when the
result is dropped and its slot freed at once; the id then reads `expired` (a small record
that holds no slot) for another TTL before it disappears. The store bounds both the jobs
it holds and the bytes of their results; a full store's 429 says, in Retry-After, when
the next held result expires.
Cancelling (DELETE) is cooperative: the work's progress callback raises at the next tile,
and the job is removed at once.

Progress reaches the event loop from the worker thread through `call_soon_threadsafe`, so
that server-sent event streams wake up without polling.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from fastapi import Request
from fastapi.responses import JSONResponse, Response

from .auth import OPEN, principal_of
from .deps import state
from .evaluate import Cancelled
from .problems import Problem, problem_body, value_error_problem

log = logging.getLogger("service")

FINAL = ("done", "failed", "cancelled", "expired")
TIMINGS_HEADER = "X-Gabortex-Timings"


@dataclass
class Outcome:
    """What a render or bake produces: the encoded body, its media type, stage seconds,
    and headers the answer carries (what reading the mesh changed)."""

    body: bytes
    media_type: str
    timings: dict = field(default_factory=dict)
    headers: dict = field(default_factory=dict)


# work(should_stop, progress) -> Outcome; should_stop() -> bool, progress(done, total)
Work = Callable[[Callable[[], bool], Callable[[int, int], None]], Outcome]


@dataclass
class Job:
    id: str
    kind: str
    created: float
    loop: asyncio.AbstractEventLoop
    owner: str = OPEN
    state: str = "queued"
    done: int = 0
    total: int = 1
    expires: float | None = None
    outcome: Outcome | None = None
    error: dict | None = None
    cancel: threading.Event = field(default_factory=threading.Event)
    task: asyncio.Task | None = None
    changed: asyncio.Event = field(default_factory=asyncio.Event)

    @property
    def finished(self) -> bool:
        return self.state in FINAL

    def notify(self) -> None:
        """Wake the streams waiting on this job (event loop thread only)."""
        event, self.changed = self.changed, asyncio.Event()
        event.set()

    def notify_threadsafe(self) -> None:
        """Wake the streams from a worker thread; a closed loop (shutdown) has none left."""
        try:
            self.loop.call_soon_threadsafe(self.notify)
        except RuntimeError:
            pass

    def status(self) -> dict:
        """The JobStatus JSON."""
        out = self.outcome
        return job_status(
            self,
            out.media_type if out else None,
            out.timings if out else None,
        )


def job_status(job, media_type: str | None, timings: dict | None) -> dict:
    """The JobStatus JSON of any store's job record (`id`, `kind`, `state`, ...)."""
    return {
        "id": job.id,
        "kind": job.kind,
        "state": job.state,
        "progress": {"done": job.done, "total": job.total},
        "created": job.created,
        "expires": job.expires,
        "media_type": media_type,
        "result": f"/v1/jobs/{job.id}/result" if job.state == "done" else None,
        "error": job.error,
        "timings": timings,
    }


class JobStore:
    """Jobs of this process by id (the in-memory store; `service.job_store` has the
    interface and the shared Redis store); at most `max_jobs` held and `max_bytes` of
    results (429 beyond), results kept `ttl_s` seconds.

    `clock` (wall seconds) can be replaced in tests to expire jobs without waiting.
    """

    def __init__(
        self,
        max_jobs: int,
        ttl_s: float,
        timeout_s: float,
        clock=time.time,
        max_bytes: int | None = None,
    ):
        self.max_jobs = max_jobs
        self.ttl_s = ttl_s
        self.timeout_s = timeout_s
        self.clock = clock
        self.max_bytes = max_bytes
        self._jobs: dict[str, Job] = {}
        self._expired: dict[str, Job] = {}  # records of expired jobs: no slot, no result

    def __len__(self) -> int:
        return len(self._jobs)

    @property
    def held_bytes(self) -> int:
        """Bytes of the results held (finished and not yet fetched)."""
        return sum(len(j.outcome.body) for j in self._jobs.values() if j.outcome is not None)

    def sweep(self) -> None:
        """Expire finished jobs past their time (their slot and bytes freed at once, a
        record kept for 410s); forget the records a TTL later."""
        now = self.clock()
        for job in list(self._jobs.values()):
            if job.finished and job.expires is not None and now >= job.expires:
                del self._jobs[job.id]
                job.state, job.outcome, job.error = "expired", None, None
                job.expires = now + self.ttl_s
                self._expired[job.id] = job
                job.notify()
        for job in list(self._expired.values()):
            if now >= job.expires:
                del self._expired[job.id]
        while len(self._expired) > 16 * self.max_jobs:  # bounded whatever the traffic
            del self._expired[next(iter(self._expired))]

    def next_expiry_s(self) -> float | None:
        """Seconds until the next held result expires (None: none is waiting to)."""
        times = [j.expires for j in self._jobs.values() if j.finished and j.expires is not None]
        return max(0.0, min(times) - self.clock()) if times else None

    async def get(self, job_id: str, owner: str | None = None, fetched: bool = False) -> Job:
        return self.find(job_id, owner)

    def find(self, job_id: str, owner: str | None = None) -> Job:
        """The job `job_id`; 404 when there is none, or when it belongs to another key
        than `owner` (None: any), so that a job's id is no use to anyone else."""
        self.sweep()
        job = self._jobs.get(job_id) or self._expired.get(job_id)
        if job is None or (owner is not None and job.owner != owner):
            raise Problem(
                404,
                f"id: no job {job_id!r} (finished and fetched, expired, or never created)",
                field="id",
                kind="no-such-job",
            )
        return job

    async def remove(self, job: Job) -> None:
        self.forget(job)

    def forget(self, job: Job) -> None:
        self._jobs.pop(job.id, None)
        self._expired.pop(job.id, None)

    async def take_result(self, job: Job) -> Outcome | None:
        """The done job's outcome, removing the job (None: another request took it)."""
        held = self._jobs.pop(job.id, None)
        return held.outcome if held is not None else None

    def events(self, job: Job):
        """The job's server-sent events (`event_stream`)."""
        return event_stream(job)

    async def start(
        self, kind: str, scheduler, work: Work, total: int = 1, owner: str = OPEN
    ) -> Job:
        """A new job running `work` through `scheduler`; 429 when the store is full (or,
        for a request that holds no slot, the queue), so that the POST says so rather than
        a job that fails at once. The job's work holds the request's queue slot.

        total : the tiles the work expects to report (its progress calls correct it);
        owner : the API key's principal the job belongs to.
        """
        self.sweep()
        retry = {"Retry-After": str(scheduler.retry_after())}
        full = None
        if len(self._jobs) >= self.max_jobs:
            full = f"too many jobs held ({self.max_jobs}); fetch or delete finished ones"
        elif self.max_bytes is not None and self.held_bytes >= self.max_bytes:
            full = (
                f"job results hold {self.held_bytes} bytes (limit {self.max_bytes}); "
                "fetch or delete finished ones"
            )
        if full:
            wait = self.next_expiry_s()
            if wait is not None:  # a slot opens when the next held result expires
                retry = {"Retry-After": str(max(1, math.ceil(wait)))}
            raise Problem(429, full, headers=retry)
        slot = scheduler.claim()  # the request's slot: the job's work keeps it
        job = Job(secrets.token_urlsafe(12), kind, self.clock(), asyncio.get_running_loop(), owner)
        job.total = max(1, int(total))
        self._jobs[job.id] = job
        job.task = asyncio.create_task(self._run(job, scheduler, work, slot))
        return job

    async def cancel(self, job: Job) -> Job:
        """Stop the job's work at its next tile and forget the job; the job as cancelled."""
        job.cancel.set()
        if not job.finished:
            job.state = "cancelled"
            job.notify()
        self.forget(job)
        return job

    async def _run(self, job: Job, scheduler, work: Work, slot=None) -> None:
        def call(cancel: threading.Event) -> Outcome:
            def should_stop() -> bool:
                return cancel.is_set() or job.cancel.is_set()

            def progress(done: int, total: int) -> None:
                if should_stop():
                    raise Cancelled()
                job.done, job.total = done, total
                job.notify_threadsafe()

            if should_stop():
                raise Cancelled()
            job.state = "running"
            job.notify_threadsafe()
            return work(should_stop, progress)

        instance = f"/v1/jobs/{job.id}"
        start = time.perf_counter()
        try:
            outcome = await scheduler.submit(call, timeout_s=self.timeout_s, slot=slot)
            outcome.timings["request"] = time.perf_counter() - start
        except Problem as exc:
            self._fail(job, problem_body(exc, instance))
        except ValueError as exc:
            self._fail(job, problem_body(value_error_problem(exc), instance))
        except Exception:
            log.exception("job %s failed", job.id)
            self._fail(job, problem_body(Problem(500, "internal error", kind="internal"), instance))
        else:
            if not job.cancel.is_set():
                job.state, job.outcome = "done", outcome
                job.done = job.total
                job.expires = self.clock() + self.ttl_s
        finally:
            job.notify()

    def _fail(self, job: Job, body: dict) -> None:
        if job.cancel.is_set():
            job.state = "cancelled"
            return
        job.state, job.error = "failed", body
        job.expires = self.clock() + self.ttl_s

    def cancel_all(self) -> None:
        """Shutdown: every job stops at its next tile."""
        for job in list(self._jobs.values()):
            job.cancel.set()


def sse(event: str, data: dict) -> bytes:
    """One server-sent event: `event: <name>` and one line of JSON data."""
    return f"event: {event}\ndata: {json.dumps(data)}\n\n".encode()


async def event_stream(job: Job, keepalive_s: float = 15.0):
    """`progress` events (JobStatus JSON) whenever state or progress change, then one `done`
    event with the final status; a comment line every `keepalive_s` seconds otherwise."""
    last = None
    while True:
        changed = job.changed  # taken before reading the state: no change is missed
        if job.finished:
            yield sse("done", job.status())
            return
        now = (job.state, job.done, job.total)
        if now != last:
            last = now
            yield sse("progress", job.status())
        try:
            await asyncio.wait_for(changed.wait(), keepalive_s)
        except TimeoutError:
            yield b": keep-alive\n\n"


def timings_header(timings: dict) -> dict[str, str]:
    """Server-side seconds per stage as one JSON header (`{"ray_cast": 0.0123, ...}`)."""
    return {TIMINGS_HEADER: json.dumps({k: round(float(v), 6) for k, v in timings.items()})}


async def run_or_start(
    request: Request, kind: str, work: Work, as_job: bool, timings: dict, tiles: int = 1
):
    """Run `work` now and answer its result, or start it as a job and answer 202.

    timings : stages already measured by the route (mesh decoding), merged into the
    outcome's; tiles : the progress steps the work will report.
    """
    st = state(request)
    if as_job:
        job = await st.jobs.start(
            kind, st.scheduler, _with_timings(work, timings), tiles, principal_of(request)
        )
        return JSONResponse(
            job.status(), status_code=202, headers={"Location": f"/v1/jobs/{job.id}"}
        )
    start = time.perf_counter()

    def call(cancel):
        def progress(done: int, total: int) -> None:
            if cancel.is_set():
                raise Cancelled()

        return work(cancel.is_set, progress)

    outcome = await st.scheduler.submit(call)
    all_timings = {**timings, **outcome.timings, "request": time.perf_counter() - start}
    return Response(
        outcome.body, media_type=outcome.media_type, headers=timings_header(all_timings)
    )


def _with_timings(work: Work, timings: dict) -> Work:
    def wrapped(should_stop, progress) -> Outcome:
        outcome = work(should_stop, progress)
        outcome.timings = {**timings, **outcome.timings}
        return outcome

    return wrapped

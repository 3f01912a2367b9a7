"""Long renders and bakes as jobs: `run_or_start`, and the one runner every store shares.

`run_or_start` is the one way a route runs a render or bake: now (the answer is its
result, with its stage timings in `X-Gabortex-Timings`) or as a job (202 and a Location).

`JobStore` is the runner: submission (a queue slot and a store slot, or a 429 saying when
one frees), the work's progress and cancellation, the mapping of its failure to a
problem+json body, the 404 of an unknown id, and the server-sent event stream. What it
leaves to a backend is where the records live: `MemoryJobStore` (this process) and
`RedisJobStore` (shared by every process) implement the storage methods below.

A job's work runs on the job lane of the `Scheduler` of the process that accepted it
(threads of its own, taken in turn fairly between keys), under the job time limit instead
of the request one; it holds no place in the request queue, so jobs never keep a request
from being answered. Its state moves queued -> running -> done | failed | cancelled; a
finished job keeps its result (or its error) until it is fetched, which removes the job,
or until `job_ttl_s` passes, when the result is dropped and its slot freed at once; the id
then reads `expired` (a small record that holds no slot) for another TTL before it
disappears. Cancelling (DELETE) is cooperative: the work's progress callback raises at
the next tile, and the job is removed at once.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import json
import math
import secrets
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field

from fastapi.responses import JSONResponse, Response

from service.answers.headers import check_headers
from service.edge.auth import OPEN
from service.problems import Problem, error_problem
from service.schemas import JobStatus
from service.work.evaluate import Cancelled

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


class JobRecord:
    """What every store's job record has: `id kind owner created state done total expires
    error media_type timings` (fields or properties of the store's own class); its answer
    is the JobStatus model."""

    @property
    def finished(self) -> bool:
        return self.state in FINAL

    def answer(self) -> JobStatus:
        """The job as the API states it."""
        return JobStatus(
            id=self.id,
            kind=self.kind,
            state=self.state,
            progress={"done": self.done, "total": self.total},
            created=self.created,
            expires=self.expires,
            media_type=self.media_type,
            result=f"/v1/jobs/{self.id}/result" if self.state == "done" else None,
            error=self.error,
            timings=self.timings,
        )

    def status(self) -> dict:
        """The JobStatus JSON."""
        return self.answer().model_dump(mode="json")


class StoreFull(Exception):
    """A store without room for one more job: `what` is "jobs" or "bytes"."""

    def __init__(self, what: str):
        super().__init__(what)
        self.what = what


def new_id() -> str:
    """A job id: unguessable, so that knowing one is no way into another's job, and never
    starting with '-', so that a command line never takes it for an option
    (`gabortex job wait <id>`)."""
    while True:
        job_id = secrets.token_urlsafe(12)
        if not job_id.startswith("-"):
            return job_id


def no_such_job(job_id: str) -> Problem:
    return Problem(
        404,
        f"id: no job {job_id!r} (finished and fetched, expired, or never created)",
        field="id",
        kind="no-such-job",
    )


class JobStore(abc.ABC):
    """The runner over a store of job records: at most `max_jobs` held and `max_bytes` of
    results (429 beyond), results kept `ttl_s` seconds, work limited to `timeout_s`; one
    key holds at most `key_jobs` of them, `key_active_jobs` of those queued or running.

    `clock` (wall seconds) can be replaced in tests to expire jobs without waiting.
    """

    def __init__(
        self,
        max_jobs: int,
        ttl_s: float,
        timeout_s: float,
        max_bytes: int | None,
        clock,
        key_jobs: int | None = None,
        key_active_jobs: int | None = None,
    ):
        self.max_jobs = max_jobs
        self.key_jobs = min(max_jobs, key_jobs or max_jobs)
        self.key_active_jobs = min(self.key_jobs, key_active_jobs or self.key_jobs)
        self.ttl_s = ttl_s
        self.timeout_s = timeout_s
        self.max_bytes = max_bytes
        self.clock = clock
        self._local: dict[str, threading.Event] = {}  # this process's running jobs
        self._tasks: set[asyncio.Task] = set()

    # -- storage: what a backend provides -------------------------------------------------
    @abc.abstractmethod
    async def _admit(self, kind: str, owner: str, total: int) -> JobRecord:
        """A new queued record holding a slot; StoreFull when there is none ("jobs",
        "bytes"), or when `owner` holds its share (`quota`: "key-jobs", "key-active")."""

    @abc.abstractmethod
    async def _next_expiry(self, owner: str | None = None) -> float | None:
        """Seconds until the next held result (of `owner`; None: of anyone) expires
        (None: none is waiting to)."""

    @abc.abstractmethod
    async def _find(self, job_id: str, fetched: bool) -> JobRecord | None:
        """The record of `job_id` (None: none); `fetched`: also one whose result was just
        handed out."""

    @abc.abstractmethod
    def _running(self, job: JobRecord) -> None:
        """The work started (worker thread)."""

    @abc.abstractmethod
    def _progress(self, job: JobRecord, done: int, total: int) -> None:
        """Tiles done (worker thread)."""

    @abc.abstractmethod
    async def _finish(
        self, job: JobRecord, outcome: Outcome | None, error: dict | None, cancelled: bool
    ) -> None:
        """The work ended: done with `outcome`, failed with `error`, or it was cancelled."""

    @abc.abstractmethod
    async def _forget(self, job: JobRecord) -> None:
        """The record and its result removed, its slot freed."""

    @abc.abstractmethod
    def _updates(self, job: JobRecord, keepalive_s: float) -> AsyncIterator[JobRecord | None]:
        """The record each time it may have changed, at least every `keepalive_s`
        seconds; None once it is gone."""

    @abc.abstractmethod
    async def take_result(self, job: JobRecord) -> Outcome | None:
        """The done job's outcome, the job out of its slot (None: another request took
        it)."""

    @abc.abstractmethod
    async def peek_result(self, job: JobRecord) -> Outcome | None:
        """The done job's outcome, the job left as it is (a HEAD or a ranged read; None:
        no result held)."""

    def _holding(self, job: JobRecord, cancel: threading.Event):
        """What the store keeps up while the work runs (a lease); nothing by default."""
        return contextlib.nullcontext()

    def _abandon(self, job_id: str) -> None:
        """Shutdown with `job_id` unfinished; nothing by default."""
        return None

    def _changed(self, job: JobRecord) -> None:
        """The record changed in place (event loop thread); nothing by default."""
        return None

    # -- the runner ---------------------------------------------------------------------
    async def start(
        self, kind: str, scheduler, work: Work, total: int = 1, owner: str = OPEN
    ) -> JobRecord:
        """A new job running `work` on this process's `scheduler`'s job lane; 429 when the
        store is full or the key holds its share of it, so that the POST says so rather
        than a job that fails at once. The job holds no place in the request queue.

        total : the tiles the work expects to report (its progress calls correct it);
        owner : the API key's principal the job belongs to.
        """
        try:
            job = await self._admit(kind, owner, max(1, int(total)))
        except StoreFull as full:
            raise Problem(
                429,
                self._full_detail(full.what),
                headers={"Retry-After": str(await self._retry_after(full.what, owner, scheduler))},
            ) from None
        cancel = threading.Event()
        self._local[job.id] = cancel
        task = asyncio.create_task(self._run(job, scheduler, work, cancel))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return job

    async def _retry_after(self, what: str, owner: str, scheduler) -> int:
        """Seconds until the store may take a job of `owner`: its running jobs done (the
        job lane's pace) for its share of running jobs, the next held result's expiry
        otherwise (a result fetched frees its slot sooner)."""
        if what == "key-active":
            wait = scheduler.lane.wait_s(scheduler.lane.ahead_of(owner) - self.key_active_jobs + 1)
        else:
            wait = await self._next_expiry(owner if what == "key-jobs" else None)
            if wait is None:  # nothing finished yet: the next job to finish
                wait = scheduler.lane.wait_s(1)
        return max(1, math.ceil(wait))

    def _full_detail(self, what: str) -> str:
        if what == "jobs":
            return f"too many jobs held ({self.max_jobs}); fetch or delete finished ones"
        if what == "key-jobs":
            return (
                f"this key holds {self.key_jobs} jobs, its share of the {self.max_jobs} "
                "held at once; fetch or delete finished ones"
            )
        if what == "key-active":
            return (
                f"this key has {self.key_active_jobs} jobs queued or running, as many as one "
                "key may; start more when one has finished"
            )
        return (
            f"job results hold {self.held_bytes} bytes (limit {self.max_bytes}); "
            "fetch or delete finished ones"
        )

    def quota(self, owner: str) -> tuple[int, int]:
        """(jobs held, jobs queued or running) `owner` may have; open mode: the store's."""
        if owner == OPEN:
            return self.max_jobs, self.max_jobs
        return self.key_jobs, self.key_active_jobs

    async def _run(self, job, scheduler, work: Work, job_cancel: threading.Event) -> None:
        def call(cancel: threading.Event) -> Outcome:  # the lane's (time limit)
            def should_stop() -> bool:
                return cancel.is_set() or job_cancel.is_set()

            def progress(done: int, total: int) -> None:
                if should_stop():
                    raise Cancelled()
                self._progress(job, done, total)

            if should_stop():
                raise Cancelled()
            self._running(job)
            return work(should_stop, progress)

        start = time.perf_counter()
        outcome = error = None
        try:
            with self._holding(job, job_cancel):
                try:
                    outcome = await scheduler.submit_job(
                        call, job.owner, self.timeout_s, job_cancel
                    )
                    outcome.timings["request"] = time.perf_counter() - start
                except Exception as exc:
                    outcome, error = None, error_problem(exc, f"/v1/jobs/{job.id}")
                await self._finish(job, outcome, error, job_cancel.is_set())
        finally:
            self._local.pop(job.id, None)

    async def get(self, job_id: str, owner: str | None = None, fetched: bool = False):
        """The job `job_id`; 404 when there is none, or when it belongs to another key
        than `owner` (None: any), so that a job's id is no use to anyone else. `fetched`:
        a fetched job's result may be asked for again (see `take_result`)."""
        job = await self._find(job_id, fetched)
        if job is None or (owner is not None and job.owner != owner):
            raise no_such_job(job_id)
        return job

    async def remove(self, job: JobRecord) -> None:
        await self._forget(job)

    async def cancel(self, job: JobRecord) -> JobRecord:
        """Stop the job's work at its next tile and forget the job; the job as cancelled."""
        local = self._local.get(job.id)
        if local is not None:
            local.set()
        if not job.finished:
            job.state = "cancelled"
            self._changed(job)
        await self._forget(job)
        return job

    def cancel_all(self) -> None:
        """Shutdown: every job this process runs stops at its next tile."""
        for job_id, cancel in list(self._local.items()):
            cancel.set()
            self._abandon(job_id)

    async def events(self, job: JobRecord, keepalive_s: float = 15.0):
        """`progress` events (JobStatus JSON) whenever state or progress change, then one
        `done` event with the final status; a comment line every `keepalive_s` seconds
        otherwise. A job removed meanwhile (cancelled, fetched) ends as it was last seen,
        cancelled if it had not finished."""
        last, quiet = None, time.monotonic()
        async for now in self._updates(job, keepalive_s):
            if now is None:
                if not job.finished:
                    job.state = "cancelled"
                yield sse("done", job.status())
                return
            job = now
            if job.finished:
                yield sse("done", job.status())
                return
            seen = (job.state, job.done, job.total)
            if seen != last:
                last, quiet = seen, time.monotonic()
                yield sse("progress", job.status())
            elif time.monotonic() - quiet >= keepalive_s:
                quiet = time.monotonic()
                yield b": keep-alive\n\n"


def sse(event: str, data: dict) -> bytes:
    """One server-sent event: `event: <name>` and one line of JSON data."""
    return f"event: {event}\ndata: {json.dumps(data)}\n\n".encode()


def timings_header(timings: dict) -> dict[str, str]:
    """Server-side seconds per stage as one JSON header (`{"ray_cast": 0.0123, ...}`)."""
    return {TIMINGS_HEADER: json.dumps({k: round(float(v), 6) for k, v in timings.items()})}


async def run_or_start(
    st,
    owner: str,
    *,
    kind: str,
    work: Work,
    as_job: bool,
    timings: dict,
    tiles: int = 1,
    headers: dict[str, str] | None = None,
) -> Response:
    """Run `work` now and answer its result, or start it as a job and answer 202.

    st : the routes' `deps.Runtime` (its jobs and scheduler); owner : the API key's
    principal a job belongs to; timings : stages already measured by the route (mesh
    decoding), merged into the outcome's; tiles : the progress steps the work will report;
    headers : what the answer carries beside its own (the mesh changes), the 202 too.
    They are checked before a job is made: a job whose 202 could not be sent would hold
    its slot with nobody knowing its id.
    """
    jobs, scheduler = st.jobs, st.scheduler
    extra = check_headers(dict(headers or {}))
    if as_job:
        job = await jobs.start(kind, scheduler, _with_timings(work, timings), tiles, owner)
        return JSONResponse(
            job.status(), status_code=202, headers={**extra, "Location": f"/v1/jobs/{job.id}"}
        )
    start = time.perf_counter()

    def call(cancel):
        def progress(done: int, total: int) -> None:
            if cancel.is_set():
                raise Cancelled()

        return work(cancel.is_set, progress)

    outcome = await scheduler.submit(call)
    all_timings = {**timings, **outcome.timings, "request": time.perf_counter() - start}
    return Response(
        outcome.body,
        media_type=outcome.media_type,
        headers={**extra, **timings_header(all_timings)},
    )


def _with_timings(work: Work, timings: dict) -> Work:
    def wrapped(should_stop, progress) -> Outcome:
        outcome = work(should_stop, progress)
        outcome.timings = {**timings, **outcome.timings}
        return outcome

    return wrapped

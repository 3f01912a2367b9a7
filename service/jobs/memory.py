"""Jobs of this process, in its memory (`GABORTEX_JOB_STORE=memory`, the default).

Progress reaches the event loop from the worker thread through `call_soon_threadsafe`,
so that server-sent event streams wake up without polling.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

from service.edge.auth import OPEN
from service.jobs.runner import JobRecord, JobStore, Outcome, StoreFull, new_id


@dataclass
class Job(JobRecord):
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
    changed: asyncio.Event = field(default_factory=asyncio.Event)

    @property
    def media_type(self) -> str | None:
        return self.outcome.media_type if self.outcome else None

    @property
    def timings(self) -> dict | None:
        return self.outcome.timings if self.outcome else None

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


class MemoryJobStore(JobStore):
    """Jobs of this process by id; behind a load balancer each replica would know only
    its own (`RedisJobStore` shares them)."""

    def __init__(
        self,
        max_jobs: int,
        ttl_s: float,
        timeout_s: float,
        clock=time.time,
        max_bytes: int | None = None,
        key_jobs: int | None = None,
        key_active_jobs: int | None = None,
    ):
        super().__init__(max_jobs, ttl_s, timeout_s, max_bytes, clock, key_jobs, key_active_jobs)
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

    def next_expiry_s(self, owner: str | None = None) -> float | None:
        times = [
            j.expires
            for j in self._jobs.values()
            if j.finished and j.expires is not None and owner in (None, j.owner)
        ]
        return max(0.0, min(times) - self.clock()) if times else None

    async def _next_expiry(self, owner: str | None = None) -> float | None:
        return self.next_expiry_s(owner)

    async def _admit(self, kind: str, owner: str, total: int) -> Job:
        self.sweep()
        if len(self._jobs) >= self.max_jobs:
            raise StoreFull("jobs")
        if self.max_bytes is not None and self.held_bytes >= self.max_bytes:
            raise StoreFull("bytes")
        held, active = self.quota(owner)
        mine = [j for j in self._jobs.values() if j.owner == owner]
        if len(mine) >= held:
            raise StoreFull("key-jobs")
        if sum(not j.finished for j in mine) >= active:
            raise StoreFull("key-active")
        job = Job(new_id(), kind, self.clock(), asyncio.get_running_loop(), owner)
        job.total = total
        self._jobs[job.id] = job
        return job

    async def _find(self, job_id: str, fetched: bool) -> Job | None:
        self.sweep()
        return self._jobs.get(job_id) or self._expired.get(job_id)

    def _running(self, job: Job) -> None:
        job.state = "running"
        job.notify_threadsafe()

    def _progress(self, job: Job, done: int, total: int) -> None:
        job.done, job.total = done, total
        job.notify_threadsafe()

    async def _finish(self, job: Job, outcome, error, cancelled: bool) -> None:
        if cancelled:
            if error is not None:
                job.state = "cancelled"
        elif error is not None:
            job.state, job.error = "failed", error
            job.expires = self.clock() + self.ttl_s
        else:
            job.state, job.outcome = "done", outcome
            job.done = job.total
            job.expires = self.clock() + self.ttl_s
        job.notify()

    def _changed(self, job: Job) -> None:
        job.notify()

    async def _forget(self, job: Job) -> None:
        self._jobs.pop(job.id, None)
        self._expired.pop(job.id, None)

    async def take_result(self, job: Job) -> Outcome | None:
        held = self._jobs.pop(job.id, None)
        return held.outcome if held is not None else None

    async def peek_result(self, job: Job) -> Outcome | None:
        held = self._jobs.get(job.id)
        return held.outcome if held is not None else None

    async def _updates(self, job: Job, keepalive_s: float):
        while True:
            changed = job.changed  # taken before the state is read: no change is missed
            yield job
            try:
                await asyncio.wait_for(changed.wait(), keepalive_s)
            except TimeoutError:
                pass

"""Jobs in Redis, shared by every process that names the same URL and prefix.

With the in-memory store each replica behind a load balancer or on Ray Serve would know
only its own jobs. `RedisJobStore` keeps every job's state, progress and result in Redis,
so that a job started through one process is visible, followable, fetchable and
cancellable through any other, with the same limits and answers (the runner,
`service.jobs.runner.JobStore`, is shared).

The work itself still runs in the process that accepted the job, through its scheduler.
That process (the owner) holds a lease on the job (a Redis key with a short expiry,
renewed while the work runs) and polls the job's cancel flag, so that a DELETE through
any process stops the work at its next tile. A job whose lease lapsed while it was queued
or running belonged to a process that died: the first reader marks it failed (503,
`replica-lost`) and frees its slot, so no job is left running forever.

Redis keys, under the prefix (`gabortex` by default):
  {p}:job:{id}         hash: kind owner created state done total expires media_type
                       timings error size worker (host:pid of the process running it)
  {p}:job:{id}:result  the result's bytes
  {p}:job:{id}:lease   the owner's lease (expires `lease_s` after its last renewal)
  {p}:job:{id}:cancel  set by a DELETE; the owner stops at its next tile
  {p}:held             sorted set of the ids holding a slot (score: created)
  {p}:expiries         sorted set of finished ids by their expiry time
  {p}:bytes            bytes of the results held
  {p}:owner:{o}:held   sorted set of the ids of key `o` holding a slot (its share)
  {p}:owner:{o}:active sorted set of the ids of key `o` queued or running
  {p}:changed          pub/sub channel: the id of each job whose record changed

Event streams do not poll: each process subscribes once to `{p}:changed` and wakes the
streams of the job named; streams of one job in one process share one read, at most one
every `stream_interval_s`, and the owner's lease is checked every `lease_s` (a lost job
is noticed within one lease). Without the subscription (Redis restarting) streams read
once a second until it is back.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import socket
import threading
import time
from dataclasses import dataclass

from service.edge.auth import OPEN
from service.jobs.runner import JobRecord, JobStore, Outcome, StoreFull, new_id
from service.problems import Problem, problem_body

log = logging.getLogger("service")


@dataclass
class RedisJob(JobRecord):
    """A job as read from Redis at one moment (what `status()` reports)."""

    id: str
    kind: str
    owner: str
    created: float
    state: str
    done: int
    total: int
    expires: float | None
    error: dict | None
    media_type: str | None
    timings: dict | None


# admission: a slot and the byte bound checked and taken in one step for every process
_ADMIT = """
if redis.call('ZCARD', KEYS[1]) >= tonumber(ARGV[1]) then return 1 end
if tonumber(redis.call('GET', KEYS[2]) or '0') >= tonumber(ARGV[2]) then return 2 end
if redis.call('ZCARD', KEYS[5]) >= tonumber(ARGV[11]) then return 3 end
if redis.call('ZCARD', KEYS[6]) >= tonumber(ARGV[12]) then return 4 end
redis.call('ZADD', KEYS[1], ARGV[3], ARGV[4])
redis.call('ZADD', KEYS[5], ARGV[3], ARGV[4])
redis.call('ZADD', KEYS[6], ARGV[3], ARGV[4])
redis.call('HSET', KEYS[3], 'kind', ARGV[5], 'owner', ARGV[6], 'created', ARGV[3],
  'state', 'queued', 'done', '0', 'total', ARGV[7], 'size', '0', 'worker', ARGV[10])
redis.call('PEXPIRE', KEYS[3], ARGV[8])
redis.call('SET', KEYS[4], '1', 'PX', ARGV[9])
return 0
"""

# progress and state changes of a job still unfinished (a removed job is not recreated)
_UPDATE = """
local state = redis.call('HGET', KEYS[1], 'state')
if not state or state == 'done' or state == 'failed' or state == 'cancelled'
  or state == 'expired' or state == 'fetched' then return 0 end
redis.call('HSET', KEYS[1], unpack(ARGV, 3))
redis.call('PUBLISH', ARGV[1], ARGV[2])
return 1
"""

# the end of a job: its result (or error) stored, its bytes counted, its expiry queued
_FINISH = """
local state = redis.call('HGET', KEYS[1], 'state')
if not state or state == 'done' or state == 'failed' or state == 'cancelled'
  or state == 'expired' or state == 'fetched' then return 0 end
if ARGV[1] == 'done' then
  redis.call('HSET', KEYS[1], 'done', redis.call('HGET', KEYS[1], 'total'))
end
redis.call('HSET', KEYS[1], 'state', ARGV[1], 'expires', ARGV[2],
  'media_type', ARGV[4], 'timings', ARGV[5], 'error', ARGV[6], 'size', ARGV[7])
if tonumber(ARGV[7]) > 0 then
  redis.call('SET', KEYS[2], ARGV[8])
  redis.call('INCRBY', KEYS[3], ARGV[7])
end
redis.call('ZADD', KEYS[4], ARGV[2], ARGV[9])
redis.call('PEXPIRE', KEYS[1], ARGV[10])
redis.call('PEXPIRE', KEYS[2], ARGV[10])
redis.call('DEL', KEYS[5])
local owner = redis.call('HGET', KEYS[1], 'owner') or ''
redis.call('ZREM', ARGV[11] .. ':owner:' .. owner .. ':active', ARGV[9])
redis.call('PUBLISH', ARGV[11] .. ':changed', ARGV[9])
return 1
"""

# a done job's result handed out: the job leaves its slot at once (reads of it answer 404),
# yet the result can be fetched again until the answer has been sent (the route then
# removes the job), or for `grace` ms at most, should the replica sending it die
_FETCH = """
local state = redis.call('HGET', KEYS[1], 'state')
if state ~= 'done' and state ~= 'fetched' then return nil end
local body = redis.call('GET', KEYS[2])
if not body then return nil end
if state == 'done' then
  local owner = redis.call('HGET', KEYS[1], 'owner') or ''
  redis.call('ZREM', ARGV[3] .. ':owner:' .. owner .. ':held', ARGV[1])
  if redis.call('ZREM', KEYS[3], ARGV[1]) == 1 then
    local size = tonumber(redis.call('HGET', KEYS[1], 'size') or '0')
    if size > 0 then redis.call('DECRBY', KEYS[4], size) end
  end
  redis.call('ZREM', KEYS[5], ARGV[1])
  redis.call('HSET', KEYS[1], 'state', 'fetched')
  redis.call('PEXPIRE', KEYS[1], ARGV[2])
  redis.call('PEXPIRE', KEYS[2], ARGV[2])
end
return {body, redis.call('HGET', KEYS[1], 'media_type'), redis.call('HGET', KEYS[1], 'timings')}
"""

# a job leaves its slot (fetched, cancelled, expired): only the first caller frees it
_RELEASE = """
local owner = redis.call('HGET', KEYS[2], 'owner') or ''
redis.call('ZREM', ARGV[2] .. ':owner:' .. owner .. ':held', ARGV[1])
redis.call('ZREM', ARGV[2] .. ':owner:' .. owner .. ':active', ARGV[1])
if redis.call('ZREM', KEYS[1], ARGV[1]) == 0 then return 0 end
local size = tonumber(redis.call('HGET', KEYS[2], 'size') or '0')
if size > 0 then redis.call('DECRBY', KEYS[3], size) end
redis.call('ZREM', KEYS[4], ARGV[1])
return 1
"""


async def call_redis(what: str, fn, *args, **kwargs):
    """`fn(*args, **kwargs)` in a worker thread (a large result never holds the event
    loop); Redis unreachable answers 503 + Retry-After (a client retries), never a 500.
    what : the store in the message and the problem's type ("job store", "mesh store")."""
    import redis

    try:
        return await asyncio.to_thread(fn, *args, **kwargs)
    except redis.RedisError as exc:
        log.warning("%s: %s", what, exc)
        raise Problem(
            503,
            f"the {what} is unreachable; retry later",
            kind=f"{what.replace(' ', '-')}-unavailable",
            headers={"Retry-After": "1"},
        ) from exc


class RedisJobStore(JobStore):
    """Jobs in Redis, shared by every process that names the same URL and prefix.

    Redis calls run in worker threads (`asyncio.to_thread`) so that a large result never
    holds the event loop; `clock` (wall seconds) is the store's time.
    """

    def __init__(
        self,
        url: str,
        max_jobs: int,
        ttl_s: float,
        timeout_s: float,
        max_bytes: int | None = None,
        prefix: str = "gabortex",
        clock=time.time,
        lease_s: float = 10.0,
        poll_s: float = 0.1,
        refetch_s: float = 60.0,
        key_jobs: int | None = None,
        key_active_jobs: int | None = None,
        stream_interval_s: float = 0.25,
    ):
        import redis  # the optional dependency, imported only where Redis is asked for

        bound = max_bytes if max_bytes is not None else 2**62
        super().__init__(max_jobs, ttl_s, timeout_s, bound, clock, key_jobs, key_active_jobs)
        self.url = url
        self.redis = redis.Redis.from_url(url, socket_timeout=10, health_check_interval=30)
        self.stream_interval_s = stream_interval_s
        self._waiters: dict[str, set[asyncio.Event]] = {}  # job id -> its streams' wake-ups
        self._reads: dict[tuple[str, bool], asyncio.Future] = {}  # reads shared by streams
        self._listener: asyncio.Task | None = None
        self._listening = False
        self.prefix = prefix
        self.lease_s = lease_s
        self.poll_s = poll_s
        self.refetch_s = refetch_s
        self._admit_script = self.redis.register_script(_ADMIT)
        self._update_script = self.redis.register_script(_UPDATE)
        self._finish_script = self.redis.register_script(_FINISH)
        self._release_script = self.redis.register_script(_RELEASE)
        self._fetch_script = self.redis.register_script(_FETCH)
        self._written: dict[str, float] = {}  # when each running job's progress was written
        self.worker = f"{socket.gethostname()}:{os.getpid()}"  # who runs a job (operators)

    async def _call(self, fn, *args):
        return await call_redis("job store", fn, *args)

    # -- keys ----------------------------------------------------------------------------
    def _k(self, *parts: str) -> str:
        return ":".join((self.prefix, *parts))

    def _job(self, job_id: str) -> str:
        return self._k("job", job_id)

    def _owner(self, owner: str, what: str) -> str:
        return self._k("owner", owner, what)

    def _keep_ms(self) -> int:
        """How long Redis keeps a record at most (the store's logic expires it sooner)."""
        return int(1000 * (self.timeout_s + 3 * self.ttl_s + 60))

    # -- reading -------------------------------------------------------------------------
    def _read(self, job_id: str) -> RedisJob | None:
        h = self.redis.hgetall(self._job(job_id))
        if not h:
            return None
        h = {k.decode(): v.decode() for k, v in h.items()}
        return RedisJob(
            id=job_id,
            kind=h.get("kind", ""),
            owner=h.get("owner", OPEN),
            created=float(h.get("created", 0.0)),
            state=h.get("state", "queued"),
            done=int(h.get("done", 0)),
            total=int(h.get("total", 1)),
            expires=float(h["expires"]) if h.get("expires") else None,
            error=json.loads(h["error"]) if h.get("error") else None,
            media_type=h.get("media_type") or None,
            timings=json.loads(h["timings"]) if h.get("timings") else None,
        )

    def _sweep(self) -> None:
        """Expire finished jobs past their time (slot and bytes freed at once, a record
        kept for 410s another TTL); mark jobs whose owner's lease lapsed as failed."""
        now = self.clock()
        for raw in self.redis.zrangebyscore(self._k("expiries"), "-inf", now):
            job_id = raw.decode()
            key = self._job(job_id)
            if self._release_slot(job_id):
                state = self.redis.hget(key, "state")
                if state and state.decode() in ("done", "failed"):
                    pipe = self.redis.pipeline()
                    pipe.delete(key + ":result")
                    pipe.hset(key, mapping={"state": "expired", "expires": now + self.ttl_s})
                    pipe.hdel(key, "error", "media_type", "timings")
                    pipe.pexpire(key, int(1000 * (self.ttl_s + 60)))
                    pipe.publish(self._k("changed"), job_id)
                    pipe.execute()

    def _release_slot(self, job_id: str) -> bool:
        keys = [self._k("held"), self._job(job_id), self._k("bytes"), self._k("expiries")]
        return bool(self._release_script(keys=keys, args=[job_id, self.prefix]))

    def _lost(self, job: RedisJob) -> RedisJob:
        """`job` failed if it is unfinished and its owner's lease lapsed (the process that
        ran it died); the job as it stands."""
        if job.finished or self.redis.exists(self._job(job.id) + ":lease"):
            return job
        instance = f"/v1/jobs/{job.id}"
        detail = (
            "the server process running this job stopped before it finished (the job was "
            "lost with it); start the job again"
        )
        lost = Problem(503, detail, kind="replica-lost")
        self._end(job.id, "failed", error=problem_body(lost, instance))
        return self._read(job.id) or job

    def _lookup(self, job_id: str, fetched: bool) -> RedisJob | None:
        self._sweep()
        job = self._read(job_id)
        if job is not None and job.state == "expired" and self.clock() >= (job.expires or 0):
            self.redis.delete(self._job(job_id))
            job = None
        if job is not None and job.state == "fetched":
            if not fetched:
                return None
            job.state = "done"  # the same result asked for again: see take_result
            return job
        return self._lost(job) if job is not None else None

    async def _find(self, job_id: str, fetched: bool) -> RedisJob | None:
        return await self._call(self._lookup, job_id, fetched)

    def __len__(self) -> int:
        return int(self.redis.zcard(self._k("held")))

    @property
    def held_bytes(self) -> int:
        return int(self.redis.get(self._k("bytes")) or 0)

    def next_expiry_s(self, owner: str | None = None) -> float | None:
        if owner is None:
            first = self.redis.zrange(self._k("expiries"), 0, 0, withscores=True)
            return max(0.0, first[0][1] - self.clock()) if first else None
        ids = self.redis.zrange(self._owner(owner, "held"), 0, -1)
        times = [t for t in (self.redis.zmscore(self._k("expiries"), ids) if ids else []) if t]
        return max(0.0, min(times) - self.clock()) if times else None

    async def _next_expiry(self, owner: str | None = None) -> float | None:
        return await self._call(self.next_expiry_s, owner)

    # -- removing ------------------------------------------------------------------------
    def _drop(self, job_id: str) -> None:
        key = self._job(job_id)
        self._release_slot(job_id)
        pipe = self.redis.pipeline()
        pipe.set(key + ":cancel", "1", px=self._keep_ms())
        pipe.delete(key, key + ":result", key + ":lease")
        pipe.publish(self._k("changed"), job_id)
        pipe.execute()

    async def _forget(self, job: RedisJob) -> None:
        await self._call(self._drop, job.id)

    def _take(self, job_id: str) -> Outcome | None:
        key = self._job(job_id)
        keys = [key, key + ":result", self._k("held"), self._k("bytes"), self._k("expiries")]
        args = [job_id, int(1000 * self.refetch_s), self.prefix]
        got = self._fetch_script(keys=keys, args=args)
        if got is None:
            return None
        body, media_type, timings = got
        return Outcome(body, media_type.decode(), json.loads(timings or b"{}"))

    def _peek(self, job_id: str) -> Outcome | None:
        key = self._job(job_id)
        pipe = self.redis.pipeline()
        pipe.hmget(key, "state", "media_type", "timings")
        pipe.get(key + ":result")
        (state, media_type, timings), body = pipe.execute()
        if state not in (b"done", b"fetched") or body is None:
            return None
        return Outcome(body, media_type.decode(), json.loads(timings or b"{}"))

    async def peek_result(self, job: RedisJob) -> Outcome | None:
        """The result as `take_result` reads it, nothing changed (a HEAD, a ranged read)."""
        return await self._call(self._peek, job.id)

    async def take_result(self, job: RedisJob) -> Outcome | None:
        """The done job's outcome, the job out of its slot (its status 404); the result
        itself stays until `remove` (once the answer is sent) or for `refetch_s`, so that
        an answer cut short by a replica that died can be fetched again, not lost."""
        return await self._call(self._take, job.id)

    def _abandon(self, job_id: str) -> None:
        """Shutdown: the job is reported failed, not cancelled (nobody asked), so that its
        client knows to start it again."""
        detail = "the server process running this job shut down; start the job again"
        body = problem_body(Problem(503, detail, kind="replica-lost"), f"/v1/jobs/{job_id}")
        try:
            self._end(job_id, "failed", error=body)
        except Exception:  # Redis gone at shutdown: the lease lapses, readers fail it
            log.warning("job %s: could not record its end at shutdown", job_id)

    # -- running -------------------------------------------------------------------------
    def _admit_job(self, job_id: str, kind: str, owner: str, total: int) -> int:
        key = self._job(job_id)
        self._sweep()
        for raw in self.redis.zrange(self._owner(owner, "active"), 0, -1):
            job = self._read(raw.decode())  # a job whose process died leaves the key's share
            if job is None:
                self.redis.zrem(self._owner(owner, "active"), raw)
            else:
                self._lost(job)
        held, active = self.quota(owner)
        return int(
            self._admit_script(
                keys=[
                    self._k("held"),
                    self._k("bytes"),
                    key,
                    key + ":lease",
                    self._owner(owner, "held"),
                    self._owner(owner, "active"),
                ],
                args=[
                    self.max_jobs,
                    self.max_bytes,
                    self.clock(),
                    job_id,
                    kind,
                    owner,
                    total,
                    self._keep_ms(),
                    int(1000 * self.lease_s),
                    self.worker,
                    held,
                    active,
                ],
            )
        )

    async def _admit(self, kind: str, owner: str, total: int) -> RedisJob:
        job_id = new_id()
        full = await self._call(self._admit_job, job_id, kind, owner, total)
        if full:
            raise StoreFull({1: "jobs", 2: "bytes", 3: "key-jobs", 4: "key-active"}[full])
        return RedisJob(job_id, kind, owner, self.clock(), "queued", 0, total, *[None] * 4)

    def _set(self, job_id: str, **fields) -> None:
        args = [self._k("changed"), job_id, *(x for k, v in fields.items() for x in (k, v))]
        self._update_script(keys=[self._job(job_id)], args=args)

    def _end(self, job_id: str, state: str, outcome: Outcome | None = None, error=None) -> None:
        key = self._job(job_id)
        body = outcome.body if outcome else b""
        self._finish_script(
            keys=[key, key + ":result", self._k("bytes"), self._k("expiries"), key + ":lease"],
            args=[
                state,
                self.clock() + self.ttl_s,
                "",
                outcome.media_type if outcome else "",
                json.dumps(outcome.timings) if outcome else "",
                json.dumps(error) if error else "",
                len(body),
                body,
                job_id,
                self._keep_ms(),
                self.prefix,
            ],
        )

    def _beat(self, job_id: str, cancel: threading.Event) -> None:
        """Renew the lease; a cancel flag set through any process stops the work."""
        key = self._job(job_id)
        pipe = self.redis.pipeline()
        pipe.set(key + ":lease", "1", px=int(1000 * self.lease_s))
        pipe.exists(key + ":cancel")
        _, cancelled = pipe.execute()
        if cancelled:
            cancel.set()

    async def _watch(self, job_id: str, cancel: threading.Event) -> None:
        while True:
            try:
                await asyncio.to_thread(self._beat, job_id, cancel)
            except Exception:  # Redis unreachable for a moment: the next beat tries again
                log.warning("job %s: lease renewal failed", job_id, exc_info=True)
            await asyncio.sleep(min(0.25, self.lease_s / 4))

    def _running(self, job: RedisJob) -> None:
        self._set(job.id, state="running")

    def _progress(self, job: RedisJob, done: int, total: int) -> None:
        now = time.monotonic()
        if now - self._written.get(job.id, 0.0) >= self.poll_s or done >= total:
            self._written[job.id] = now  # bounded Redis writes
            self._set(job.id, done=done, total=total)

    async def _finish(self, job: RedisJob, outcome, error, cancelled: bool) -> None:
        self._written.pop(job.id, None)
        if not cancelled:
            state = "done" if error is None else "failed"
            await asyncio.to_thread(self._end, job.id, state, outcome, error)

    @contextlib.contextmanager
    def _holding(self, job: RedisJob, cancel: threading.Event):
        """The owner's lease renewed while the work runs."""
        watcher = asyncio.create_task(self._watch(job.id, cancel))
        try:
            yield
        finally:
            watcher.cancel()

    # -- events --------------------------------------------------------------------------
    async def _updates(self, job: RedisJob, keepalive_s: float):
        """The record each time the job's channel message (or, every lease, the check of
        its owner's lease) says it may have changed; at most one read every
        `stream_interval_s`, shared by the streams of the job in this process."""
        wake = asyncio.Event()
        waiters = self._waiters.setdefault(job.id, set())
        waiters.add(wake)
        self._listen_soon()
        check_s = min(keepalive_s, self.lease_s)
        checked = -math.inf
        try:
            while True:
                wake.clear()
                lease = time.monotonic() - checked >= check_s
                if lease:
                    checked = time.monotonic()
                yield await self._shared_read(job.id, lease)
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(wake.wait(), check_s if self._listening else 1.0)
                await asyncio.sleep(self.stream_interval_s)  # a burst of changes: one read
        finally:
            waiters.discard(wake)
            if not waiters:
                self._waiters.pop(job.id, None)

    async def _shared_read(self, job_id: str, lease: bool) -> RedisJob | None:
        """One read of the record for every stream of the job waking at once."""
        key = (job_id, lease)
        read = self._reads.get(key)
        if read is None:
            read = asyncio.ensure_future(self._call(self._read_live, job_id, lease))
            self._reads[key] = read
            read.add_done_callback(lambda _: self._reads.pop(key, None))
        return await asyncio.shield(read)

    def _read_live(self, job_id: str, lease: bool = True) -> RedisJob | None:
        job = self._read(job_id)
        return self._lost(job) if job is not None and lease else job

    def _listen_soon(self) -> None:
        if self._listener is None or self._listener.done():
            self._listener = asyncio.create_task(self._listen())

    async def _listen(self) -> None:
        """While streams wait: one subscription to `{p}:changed` for all of them."""
        import redis
        import redis.asyncio

        client = redis.asyncio.Redis.from_url(self.url, socket_connect_timeout=5)
        try:
            while self._waiters:
                try:
                    async with client.pubsub() as pubsub:
                        await pubsub.subscribe(self._k("changed"))
                        self._listening = True
                        self._wake(list(self._waiters))  # what changed before it listened
                        while self._waiters:
                            message = await pubsub.get_message(
                                ignore_subscribe_messages=True, timeout=1.0
                            )
                            if message is not None and message["type"] == "message":
                                self._wake([message["data"].decode()])
                except (redis.RedisError, OSError) as exc:
                    log.warning("job events: subscription lost (%s); streams read each second", exc)
                    self._listening = False
                    await asyncio.sleep(1.0)
        finally:
            self._listening = False
            await client.aclose()

    def _wake(self, job_ids) -> None:
        for job_id in job_ids:
            for wake in self._waiters.get(job_id, ()):
                wake.set()

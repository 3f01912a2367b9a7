"""The Redis job store's limits with a clock the test moves: slots, bytes, TTL and the
expired record, the time limit, a lost owner's lease, cancellation through another store
instance (another process's view of the same Redis)."""

from __future__ import annotations

import asyncio
import threading

import pytest

from service.jobs.redis_store import RedisJobStore
from service.jobs.runner import Outcome
from service.problems import Problem
from service.work.evaluate import Cancelled
from service.work.scheduler import Scheduler
from warp_kernels.args import ArgumentError


def store(redis_server, prefix, **kw) -> RedisJobStore:
    args = {"max_jobs": 2, "ttl_s": 60.0, "timeout_s": 30.0, "max_bytes": 1000, **kw}
    s = RedisJobStore(redis_server.url, prefix=prefix, poll_s=0.02, **args)
    s.redis.delete(*s.redis.keys(prefix + ":*") or ["none"])
    return s


async def scheduler() -> Scheduler:
    sch = Scheduler(queue_depth=8, workers=2, timeout_s=30.0, startup_timeout_s=30.0)
    await sch.run_startup(lambda: None)
    return sch


def result_of(size: int):
    def work(should_stop, progress) -> Outcome:
        progress(1, 1)
        return Outcome(b"x" * size, "image/png", {"ray_cast": 0.5})

    return work


async def finished(s: RedisJobStore, job_id: str) -> dict:
    for _ in range(500):
        job = await s.get(job_id)
        if job.finished:
            return job.status()
        await asyncio.sleep(0.02)
    raise AssertionError(f"job {job_id} did not finish")


def test_slots_bytes_ttl_and_the_expired_record(redis_server):
    async def main():
        now = [1000.0]
        a = store(redis_server, "t1", max_jobs=3, clock=lambda: now[0])
        b = store(redis_server, "t1", max_jobs=3, clock=lambda: now[0])  # another process
        sch = await scheduler()
        j1 = await a.start("render", sch, result_of(200), owner="k1")
        j2 = await b.start("render", sch, result_of(600), owner="k1")
        st1 = await finished(b, j1.id)
        await finished(a, j2.id)
        now[0] += 10.0
        j3 = await a.start("render", sch, result_of(600), owner="k1")
        with pytest.raises(Problem) as full:
            await b.start("render", sch, result_of(1))
        assert full.value.status == 429 and "too many jobs held (3)" in full.value.detail
        assert st1["state"] == "done" and st1["expires"] == pytest.approx(1060.0)
        assert st1["media_type"] == "image/png" and st1["timings"]["ray_cast"] == 0.5
        assert st1["progress"] == {"done": 1, "total": 1}
        await finished(a, j3.id)
        assert b.held_bytes == 1400 and len(b) == 3
        with pytest.raises(Problem) as other:
            await b.get(j1.id, owner="k2")
        assert other.value.status == 404
        # fetched through b: the slot is free, the bytes held (1200 of 1000) still refuse
        out = await b.take_result(await b.get(j1.id, owner="k1"))
        assert out.body == b"x" * 200
        with pytest.raises(Problem):  # fetched: gone, except that the fetch may be repeated
            await a.get(j1.id)
        again = await a.take_result(await a.get(j1.id, owner="k1", fetched=True))
        assert again.body == out.body
        with pytest.raises(Problem) as heavy:
            await a.start("render", sch, result_of(1))
        assert heavy.value.status == 429 and "1200 bytes (limit 1000)" in heavy.value.detail
        assert heavy.value.headers["Retry-After"] == "50"  # j2 expires at 1060, now 1010
        await a.remove(j3)
        j4 = await a.start("render", sch, result_of(100))
        await finished(b, j4.id)
        assert a.held_bytes == 700 and len(a) == 2
        now[0] += 51.0  # past j2's expiry, before j4's
        expired = await b.get(j2.id)
        assert expired.state == "expired" and expired.status()["result"] is None
        assert a.held_bytes == 100 and len(a) == 1
        now[0] += 61.0  # the expired record lives one more TTL
        with pytest.raises(Problem) as gone:
            await b.get(j2.id)
        assert gone.value.status == 404
        sch.shutdown()

    asyncio.run(main())


def test_a_peek_at_a_result_leaves_the_job_its_slot_and_its_bytes(redis_server):
    """What a HEAD or a ranged read of a result reads: the result, nothing taken."""

    async def main():
        a = store(redis_server, "t5")
        b = store(redis_server, "t5")  # another process
        sch = await scheduler()
        job = await a.start("render", sch, result_of(300), owner="k1")
        await finished(a, job.id)
        seen = await b.peek_result(await b.get(job.id, owner="k1"))
        assert (seen.body, seen.media_type) == (b"x" * 300, "image/png")
        assert seen.timings["ray_cast"] == 0.5
        assert len(a) == 1 and a.held_bytes == 300  # nothing taken
        assert (await a.get(job.id)).state == "done"
        out = await a.take_result(await a.get(job.id, owner="k1"))
        assert out.body == seen.body and len(b) == 0 and b.held_bytes == 0
        await a.remove(job)
        assert await b.peek_result(job) is None  # gone: nothing to read
        sch.shutdown()

    asyncio.run(main())


def test_time_limit_and_failures_are_shared(redis_server):
    async def main():
        a = store(redis_server, "t2", timeout_s=0.2)
        b = store(redis_server, "t2")
        sch = await scheduler()
        gate = threading.Event()

        def slow(should_stop, progress):
            gate.wait(5)
            raise Cancelled()

        def bad(should_stop, progress):
            raise ArgumentError("frequency", "must be positive")

        slow_job = await a.start("render", sch, slow)
        bad_job = await a.start("bake", sch, bad)
        st = await finished(b, slow_job.id)
        assert st["state"] == "failed" and st["error"]["status"] == 503
        assert "time limit" in st["error"]["detail"]
        st = await finished(b, bad_job.id)
        assert st["state"] == "failed" and st["error"]["status"] == 422
        assert st["error"]["errors"][0]["field"] == "noise.frequency"
        gate.set()
        sch.shutdown()

    asyncio.run(main())


def test_cancel_through_another_process_stops_the_work(redis_server):
    async def main():
        a = store(redis_server, "t3")
        b = store(redis_server, "t3")
        sch = await scheduler()
        tiles, stopped = [], threading.Event()

        def long(should_stop, progress):
            try:
                for i in range(1000):
                    progress(i, 1000)
                    tiles.append(i)
                    threading.Event().wait(0.01)
            except Cancelled:
                stopped.set()
                raise
            return Outcome(b"done", "image/png", {})

        job = await a.start("render", sch, long)
        while len(tiles) < 5:
            await asyncio.sleep(0.01)
        running = await b.get(job.id)
        assert running.state == "running" and running.done >= 1
        cancelled = await b.cancel(running)
        assert cancelled.status()["state"] == "cancelled"
        for _ in range(200):
            if stopped.is_set():
                break
            await asyncio.sleep(0.02)
        assert stopped.is_set() and len(tiles) < 1000
        with pytest.raises(Problem):
            await a.get(job.id)
        await asyncio.sleep(0.1)  # the owner's end of the job must not bring it back
        assert len(a) == 0 and not a.redis.exists(a._job(job.id))
        sch.shutdown()

    asyncio.run(main())


def test_a_job_whose_owner_died_is_reported_failed(redis_server):
    async def main():
        a = store(redis_server, "t4", lease_s=0.3)
        b = store(redis_server, "t4", lease_s=0.3)
        sch = await scheduler()
        gate = threading.Event()

        def stuck(should_stop, progress):
            gate.wait(10)
            return Outcome(b"late", "image/png", {})

        job = await a.start("render", sch, stuck)
        await asyncio.sleep(0.1)
        # the owner stops renewing its lease (its process died): simulated by ending the
        # renewal task, which a dead process no longer runs
        for task in asyncio.all_tasks():
            if "_watch" in repr(task.get_coro()):
                task.cancel()
        await asyncio.sleep(0.5)
        lost = await b.get(job.id)
        assert lost.state == "failed" and lost.error["status"] == 503
        assert (
            "replica-lost" in lost.error["type"] and "start the job again" in lost.error["detail"]
        )
        gate.set()
        await asyncio.sleep(0.2)  # the late result does not overwrite the failure
        assert (await b.get(job.id)).state == "failed"
        sch.shutdown()

    asyncio.run(main())


def test_an_unreachable_redis_answers_503_not_500():
    from server_process import free_port

    async def main():
        s = RedisJobStore(f"redis://127.0.0.1:{free_port()}/0", 2, 60.0, 30.0)
        sch = await scheduler()
        for call in (s.get("someid"), s.start("render", sch, result_of(1))):
            with pytest.raises(Problem) as exc:
                await call
            assert exc.value.status == 503 and exc.value.headers["Retry-After"] == "1"
            assert "job store is unreachable" in exc.value.detail
        sch.shutdown()

    asyncio.run(main())


def test_each_keys_share_of_the_store_holds_for_every_process(redis_server):
    """Two processes' stores of one Redis: a key's jobs held and jobs queued or running
    count once for both; finishing frees a running share, fetching a held one; a job whose
    process died leaves the key's running share when the key next asks."""

    async def main():
        a = store(redis_server, "t6", max_jobs=8, key_jobs=3, key_active_jobs=2, lease_s=0.3)
        b = store(redis_server, "t6", max_jobs=8, key_jobs=3, key_active_jobs=2, lease_s=0.3)
        sch = await scheduler()
        gate = threading.Event()

        def held(should_stop, progress):
            gate.wait(10)
            return Outcome(b"x", "image/png", {})

        j1 = await a.start("render", sch, held, owner="k1")
        await b.start("render", sch, held, owner="k1")
        with pytest.raises(Problem) as active:
            await b.start("render", sch, result_of(1), owner="k1")
        assert active.value.status == 429 and "queued or running" in active.value.detail
        assert int(active.value.headers["Retry-After"]) >= 1
        other = await b.start("render", sch, result_of(1), owner="k2")  # another key's share
        await finished(b, other.id)
        gate.set()
        await finished(a, j1.id)
        j3 = await b.start("render", sch, result_of(1), owner="k1")  # running share freed
        await finished(a, j3.id)
        with pytest.raises(Problem) as held_full:  # 3 held: the key's share of the store
            await a.start("render", sch, result_of(1), owner="k1")
        assert "this key holds 3 jobs" in held_full.value.detail
        await b.take_result(await b.get(j1.id, owner="k1"))  # fetched: one held less
        stuck = threading.Event()

        def forever(should_stop, progress):
            stuck.wait(10)
            return Outcome(b"late", "image/png", {})

        lost = await a.start("render", sch, forever, owner="k1")
        await asyncio.sleep(0.1)  # running, its lease renewed
        for task in asyncio.all_tasks():  # its process died: no more lease renewals
            if "_watch" in repr(task.get_coro()):
                task.cancel()
        await asyncio.sleep(0.5)
        # k1 holds 3 again (lost one included) but runs none: the share of the store is full
        with pytest.raises(Problem) as again:
            await b.start("render", sch, result_of(1), owner="k1")
        assert "this key holds 3 jobs" in again.value.detail
        assert (await b.get(lost.id)).state == "failed"
        assert not b.redis.zscore(b._owner("k1", "active"), lost.id)
        stuck.set()
        sch.shutdown()

    asyncio.run(main())

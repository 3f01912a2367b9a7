"""Admission (429 + Retry-After), time limits (503), cancellation between chunks."""

from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest
from svc_helpers import app_client, assert_problem, rng_points

from service.problems import Problem
from service.schemas import NoiseParams
from service.work import evaluate, noise_build
from service.work.scheduler import Scheduler
from warp_kernels import GaborNoise


def blocking_job(release: threading.Event, started: threading.Event | None = None):
    """A job that holds its worker until released; `started` says it holds it now."""

    def job(cancel):
        if started is not None:
            started.set()
        assert release.wait(60)
        return "done"

    return job


def test_full_queue_answers_429_with_retry_after():
    with app_client(queue_depth=1) as c:
        release, started = threading.Event(), threading.Event()
        sched = c.app.state.scheduler
        held = c.portal.start_task_soon(sched.submit, blocking_job(release, started))
        assert started.wait(60)  # the job runs in the only worker
        assert sched.admitted == 1
        r = c.post("/v1/noise/points", json={"points": [[0, 0, 0]]})
        body = assert_problem(r, 429)
        assert "queue" in body["detail"]
        assert int(r.headers["retry-after"]) >= 1
        release.set()
        assert held.result(timeout=60) == "done"
        p = rng_points(16)
        r = c.post("/v1/noise/points", json={"points": p.tolist()})
        assert r.status_code == 200
        np.testing.assert_array_equal(
            np.float32(r.json()["values"]), GaborNoise().evaluate(p, device="cpu")
        )


def test_time_limit_answers_503_and_frees_the_slot():
    with app_client(queue_depth=4, request_timeout_s=0.2) as c:
        release, started = threading.Event(), threading.Event()
        sched = c.app.state.scheduler
        held = c.portal.start_task_soon(sched.submit, blocking_job(release, started))
        assert started.wait(60)
        r = c.post("/v1/noise/points", json={"points": [[0, 0, 0]]})  # waits behind the job
        body = assert_problem(r, 503)
        assert "time limit" in body["detail"]
        assert sched.admitted == 2  # the timed-out request holds its slot until its worker ends
        release.set()
        with pytest.raises(Problem) as err:  # the held job itself also ran past the limit
            held.result(timeout=60)
        assert err.value.status == 503
        p = rng_points(16)
        r = c.post("/v1/noise/points", json={"points": p.tolist()})
        assert r.status_code == 200
        np.testing.assert_array_equal(
            np.float32(r.json()["values"]), GaborNoise().evaluate(p, device="cpu")
        )
        assert sched.admitted == 0


def test_evaluation_stops_between_chunks_when_cancelled():
    cancel = threading.Event()
    calls = []
    p = rng_points(40)

    def fetch(start, stop):
        calls.append((start, stop))
        cancel.set()  # the time runs out during the first chunk
        return p[start:stop], None, None

    noise = noise_build.build(NoiseParams(), 3)
    with pytest.raises(evaluate.Cancelled):
        evaluate.evaluate(noise, 40, fetch, "solid", "cpu", 10, cancel)
    assert calls == [(0, 10)]
    values = evaluate.evaluate(noise, 40, evaluate.array_source(p), "solid", "cpu", 7)
    np.testing.assert_array_equal(
        values, GaborNoise().evaluate(p, device="cpu")
    )  # chunks change nothing


def test_scheduler_admission_counts():
    async def scenario():
        sched = Scheduler(queue_depth=2, workers=1, timeout_s=30, startup_timeout_s=30)
        sched.ready.set()
        release = threading.Event()
        first = asyncio.ensure_future(sched.submit(blocking_job(release)))
        second = asyncio.ensure_future(sched.submit(blocking_job(release)))
        await asyncio.sleep(0)
        assert sched.admitted == 2
        with pytest.raises(Problem) as err:
            await sched.submit(blocking_job(release))
        assert err.value.status == 429 and "Retry-After" in err.value.headers
        release.set()
        assert await first == "done" and await second == "done"
        await asyncio.sleep(0)
        assert sched.admitted == 0
        sched.shutdown()

    asyncio.run(scenario())


def test_shutdown_tells_running_work_to_stop():
    async def scenario():
        sched = Scheduler(queue_depth=2, workers=1, timeout_s=30, startup_timeout_s=30)
        sched.ready.set()
        started = threading.Event()

        def job(cancel):
            started.set()
            return "stopped" if cancel.wait(30) else "ran out"

        running = asyncio.ensure_future(sched.submit(job))
        await asyncio.to_thread(started.wait, 30)
        sched.shutdown()
        assert await running == "stopped"

    asyncio.run(scenario())


def test_the_stoppable_noise_of_renders_and_bakes_is_a_noise_on_every_python():
    """Renders and bakes refuse objects that are not `warp_kernels.noise.Noise`; Python 3.12+
    checks the protocol's methods statically (no __getattr__), so each must be written out."""
    import inspect

    from service.work.cost import Stoppable
    from warp_kernels.noise import Noise, check_noise

    stoppable = Stoppable(noise_build.build(NoiseParams(), 3), lambda: False, 1024)
    names = ("evaluate", "launch", "outputs", "variance", "gradient_variance")
    for name in (*names, "has_spectrum", "power_spectrum"):
        assert callable(inspect.getattr_static(stoppable, name)), name
    check_noise(stoppable)
    assert isinstance(stoppable, Noise)
    p = rng_points(64, 3)
    np.testing.assert_array_equal(
        stoppable.evaluate(p, mode="solid", device="cpu"),
        noise_build.build(NoiseParams(), 3).evaluate(p, mode="solid", device="cpu"),
    )
    # output= and the new methods reach the noise
    built = noise_build.build(NoiseParams(), 3)
    assert stoppable.outputs("solid") == built.outputs("solid")
    assert stoppable.gradient_variance("solid") == built.gradient_variance("solid")
    for output in ("phase", "gradient"):
        np.testing.assert_array_equal(
            stoppable.evaluate(p, mode="solid", device="cpu", output=output),
            built.evaluate(p, mode="solid", device="cpu", output=output),
        )
    assert stoppable.evaluate(p[:0], mode="solid", device="cpu", output="gradient").shape == (0, 3)

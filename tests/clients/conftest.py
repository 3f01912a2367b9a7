"""One real `gabortex-server` (CPU) per session for the client tests, and one server in
this process whose evaluation slots the tests can hold (`held_server`).

Small thresholds make jobs cheap to provoke: renders above 4096 samples are jobs, tiles
of 1024 pixels give several progress steps, and a queue of one request makes 429s easy
to produce. Tests that need a request to be still running when the next one arrives use
`held_server` instead, so that they do not depend on timing.
"""

from __future__ import annotations

import asyncio
import threading
import time

import httpx
import pytest
import uvicorn
from server_process import Server, free_port

from service.config import Settings
from service.edge.auth import OPEN
from service.main import create_app

SERVER_ENV = {
    "GABORTEX_DEVICE": "cpu",
    "GABORTEX_QUEUE_DEPTH": "1",
    "GABORTEX_ASYNC_SAMPLES": "4096",
    "GABORTEX_RENDER_TILE_PIXELS": "1024",
}


@pytest.fixture(scope="session")
def server_url():
    """The URL of a server started for this session, ready (kernels loaded)."""
    server = Server(SERVER_ENV)
    # /readyz answers 503 with Retry-After while kernels load; the client waits on it, bounded
    from gabortex_client import Client, Retry

    with Client(server.url, retries=Retry(attempts=200, backoff=0.1, max_delay=0.5)) as probe:
        try:
            probe.info()
            deadline = time.monotonic() + 600  # a cold Warp cache compiles for minutes
            while not probe.ready():
                assert server.proc.poll() is None and time.monotonic() < deadline, "".join(
                    server.log
                )
                probe._sleep(0.25)
        except Exception:
            server.kill()
            raise AssertionError("server did not start:\n" + "".join(server.log)) from None
    yield server.url
    server.stop()


class HeldServer:
    """A server in this process (uvicorn on a thread, real HTTP) whose evaluation slots a
    test can take and give back, so that "a request is still running" is a fact the test
    sets up rather than a race it hopes to win.

    queue depth 2 and one worker: `hold(1)` takes the worker, `hold(2)` fills the queue
    (the next request is answered 429); `hold(1, lane=True)` takes the job lane's one
    thread (the next job waits for its turn).
    """

    SETTINGS = {
        "device": "cpu",
        "queue_depth": 2,
        "workers": 1,
        "async_samples": 4096,
        "render_tile_pixels": 1024,
    }

    def __init__(self) -> None:
        self.app = create_app(Settings(**self.SETTINGS))
        port = free_port()
        self.url = f"http://127.0.0.1:{port}"
        config = uvicorn.Config(
            self.app, host="127.0.0.1", port=port, log_level="warning", lifespan="on"
        )
        self.server = uvicorn.Server(config)
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(
            target=self.loop.run_until_complete, args=(self.server.serve(),), daemon=True
        )

    def start(self) -> None:
        self.thread.start()
        deadline = time.monotonic() + 600  # a cold Warp cache compiles for minutes
        with httpx.Client(base_url=self.url, timeout=5.0) as probe:
            while time.monotonic() < deadline:
                try:
                    if probe.get("/readyz").status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                assert self.thread.is_alive(), "the held server stopped"
                time.sleep(0.1)  # a server starting up: nothing to wait on but its socket
        raise AssertionError("the held server did not get ready")

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(30)

    def hold(self, slots: int, lane: bool = False) -> Hold:
        """Take `slots` admissions of the scheduler (the first `workers` of them running
        in a worker, the rest queued behind), or with `lane` turns of the job lane, until
        the Hold is released."""
        return Hold(self, slots, lane)


class Hold:
    """Evaluation slots taken by work that waits for `release()`."""

    def __init__(self, srv: HeldServer, slots: int, lane: bool = False) -> None:
        self._free = threading.Event()
        running = threading.Event()
        scheduler = srv.app.state.scheduler

        def work(cancel):
            running.set()
            self._free.wait(120)

        async def occupy():
            if lane:
                stop = threading.Event()
                tasks = [
                    asyncio.ensure_future(scheduler.submit_job(work, OPEN, 120.0, stop))
                    for _ in range(slots)
                ]
                while scheduler.lane.busy + len(scheduler.lane.waiting) < slots:
                    await asyncio.sleep(0)
                return tasks
            tasks = [asyncio.ensure_future(scheduler.submit(work)) for _ in range(slots)]
            while scheduler.admitted < slots:  # each submit admits at its first step
                await asyncio.sleep(0)
            return tasks

        self._tasks = asyncio.run_coroutine_threadsafe(occupy(), srv.loop).result(30)
        self._loop = srv.loop
        assert running.wait(30), "the held work did not start"

    def release(self) -> None:
        """Let the held work finish and wait until its slots are free again."""
        self._free.set()

        async def drained():
            await asyncio.gather(*self._tasks)

        asyncio.run_coroutine_threadsafe(drained(), self._loop).result(30)

    def __enter__(self) -> Hold:
        return self

    def __exit__(self, *exc) -> None:
        if not self._free.is_set():
            self.release()


@pytest.fixture(scope="session")
def held_server():
    srv = HeldServer()
    srv.start()
    yield srv
    srv.stop()

"""Mesh decoding in its own bounded pool, under a clock, abandoned when its client leaves.

Decoding an upload is host work whose time depends on the file (a few seconds for the
largest accepted mesh): it must not run on the event loop, and it must not share
asyncio's default thread pool (a handful of threads on a small machine), which every
other request's JSON parsing and array checks use: six slow uploads there would make a
one-point JSON request of another key wait behind them. So decodes run in a pool of
their own (`Settings.decode_workers` threads; later ones wait for a thread), each under a
deadline (`Settings.decode_seconds`, 503 beyond it) and watched for its client's leaving;
either stops the reader at its next `meshio.clock.checkpoint` (every reader is linear in
its input and calls it between blocks), and a decode still waiting for a thread is
dropped before it starts.
"""

from __future__ import annotations

import asyncio
import threading
import time
from concurrent.futures import ThreadPoolExecutor

from starlette.requests import ClientDisconnect

from service.meshio import clock
from service.problems import Problem
from service.work.scheduler import release_memory

POLL_S = 0.1  # how often a waiting decode looks for its client's leaving


class Decoder:
    """A pool of `workers` decoding threads; `timeout_s`: each decode's time limit."""

    def __init__(self, workers: int, timeout_s: float):
        self.workers = workers
        self.timeout_s = timeout_s
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix="gabortex-decode")
        self._stops: set[threading.Event] = set()

    async def run(self, fn, *args, request=None, **kwargs):
        """fn(*args, **kwargs) in the pool; 503 past the time limit, `ClientDisconnect`
        when `request`'s client has gone (its reader stopped at the next checkpoint)."""
        stop = threading.Event()
        started = time.monotonic()
        deadline = started + self.timeout_s

        def call():
            if stop.is_set():  # given up while it waited for a thread
                raise clock.Stopped()
            try:
                with clock.stopping_when(stop.is_set):
                    return fn(*args, **kwargs)
            finally:
                release_memory()

        self._stops.add(stop)
        future = asyncio.get_running_loop().run_in_executor(self._pool, call)
        future.add_done_callback(lambda _: self._stops.discard(stop))
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise Problem(
                        503,
                        f"mesh: decoding exceeded its time limit of {self.timeout_s:g} s "
                        f"(after {time.monotonic() - started:.2f} s)",
                        field="mesh",
                        kind="timeout",
                        headers={"Retry-After": "1"},
                    )
                done, _ = await asyncio.wait({future}, timeout=min(POLL_S, left))
                if done:
                    try:
                        return future.result()
                    except clock.Stopped:  # the server is stopping
                        raise Problem(503, "mesh: decoding stopped", kind="timeout") from None
                if request is not None and await request.is_disconnected():
                    raise ClientDisconnect()
        finally:
            if not future.done():
                stop.set()
                future.cancel()  # not started yet: dropped; running: stops at a checkpoint

    def shutdown(self) -> None:
        for stop in list(self._stops):
            stop.set()
        self._pool.shutdown(wait=False, cancel_futures=True)

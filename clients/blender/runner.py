"""Network work off Blender's main thread, its result applied on it.

Blender's data may only be touched from the main thread, and a request to the service
may take minutes: a `Task` runs its `work` in a thread (the requests, the job followed
through its events) and hands what came back to `apply` from `poll`, which
`bpy.app.timers` calls on the main thread (so does `drive`, where no event loop runs
timers: Blender in background mode). Cancelling marks the task, asks the service to
cancel the job it is following, and discards whatever the thread still brings back:
`apply` runs once with the whole result, or never, so nothing is half-applied.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from . import core


class Cancelled(Exception):
    """The task was cancelled before its result was applied."""


class Task:
    """One unit of network work and the main-thread step that applies its result.

    work : (task) -> result, in the thread; it reports `task.progress(...)` and names
        the service's job with `task.following(client, job_id)`
    apply : (result) -> str, on the main thread; the message it returns is the report
    """

    def __init__(self, label: str, work: Callable[[Task], Any], apply: Callable[[Any], str]):
        self.label = label
        self.work = work
        self.apply = apply
        self.fraction = 0.0
        self.state = "starting"
        self.message = ""
        self.error: str | None = None
        self.exception: BaseException | None = None
        self.finished = False  # the main thread's view: applied, failed or cancelled
        self.cancelled = threading.Event()
        self._lock = threading.Lock()
        self._job: tuple[Any, str] | None = None
        self.job_id: str | None = None  # the service's job being followed, if any
        self._outcome: tuple[str, Any] | None = None
        self._later: list[Callable[[], Any]] = []
        self._thread = threading.Thread(target=self._run, name=f"gabortex {label}", daemon=True)

    # -- the thread's side ----------------------------------------------------------------

    def start(self) -> Task:
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            outcome = ("done", self.work(self))
        except BaseException as exc:  # everything goes back to the main thread
            outcome = ("failed", exc)
        with self._lock:
            self._outcome = outcome

    def progress(self, fraction: float | None, state: str) -> None:
        """Called by `work` (any thread) as the job moves."""
        if fraction is not None:
            self.fraction = min(max(float(fraction), 0.0), 1.0)
        self.state = state
        if self.cancelled.is_set():
            raise Cancelled(self.label)

    def following(self, client: Any, job_id: str) -> None:
        """`work` follows the service's job `job_id`: cancelling now cancels it there."""
        with self._lock:
            self._job, self.job_id = (client, job_id), job_id
        if self.cancelled.is_set():
            self._cancel_remote()

    def later(self, fn: Callable[[], Any]) -> None:
        """Have `fn` run on the main thread at the next `poll` (Blender data from `work`)."""
        with self._lock:
            self._later.append(fn)

    def _cancel_remote(self) -> None:
        with self._lock:
            job, self._job = self._job, None
        if job is not None:
            client, job_id = job
            try:
                client.cancel_job(job_id)
            except Exception:  # already finished or gone: nothing left to stop
                pass

    # -- the main thread's side -------------------------------------------------------------

    def cancel(self) -> None:
        """Esc: the result is discarded and the service's job cancelled (in a thread, so
        that the UI does not wait for the DELETE)."""
        self.cancelled.set()
        threading.Thread(target=self._cancel_remote, daemon=True).start()

    def poll(self) -> float | None:
        """One main-thread step: apply the result once the thread has it. Returns the
        delay to the next call, None when finished (bpy.app.timers' protocol)."""
        if self.finished:
            return None
        with self._lock:
            outcome, later, self._later = self._outcome, self._later, []
        for fn in later:
            fn()
        if outcome is None:
            return 0.1
        self.finished = True
        kind, value = outcome
        if self.cancelled.is_set():
            self.state, self.message = "cancelled", f"{self.label}: cancelled"
        elif kind == "failed":
            self.exception = value
            self.state = "failed"
            self.error = self.message = f"{self.label}: {core.problem_text(value)}"
        else:
            try:
                self.message = self.apply(value)
                self.state, self.fraction = "done", 1.0
            except Exception as exc:
                self.exception = exc
                self.state = "failed"
                self.error = self.message = f"{self.label}: {exc}"
        return None

    def drive(self, timeout: float = 600.0) -> Task:
        """Poll until finished, for callers without an event loop (background mode)."""
        deadline = time.monotonic() + timeout
        while (delay := self.poll()) is not None:
            if time.monotonic() > deadline:
                self.cancel()
                raise TimeoutError(f"{self.label}: not finished after {timeout} s")
            time.sleep(delay)
        return self


# the tasks started in this session, newest last (the panel shows the last one's state)
TASKS: list[Task] = []


def start(task: Task, timers: Any | None = None) -> Task:
    """Start `task` and, given `bpy.app.timers`, have its `poll` called on the main
    thread until it is finished."""
    TASKS.append(task)
    del TASKS[:-8]
    task.start()
    if timers is not None:
        timers.register(task.poll, first_interval=0.1)
    return task

"""`BaseClient`: everything `Client` and `AsyncClient` share, with no I/O in it.

A request's whole life is written here once, as a *flow*: a generator that yields the
I/O it needs (`Send` one request, `Sleep` a while, `Follow` a job's event stream) and is
sent back each step's answer, or has the step's error thrown into it. The flow decides
the rest: retries with exponential back-off on 429 and 503 (the service's "queue full"
and "not ready / timed out") and on refused connections, waiting what `Retry-After`
says when the service says it; a 202 answer as a job, followed through its events (or by
polling) to its result; problem details as typed exceptions. The twins in `_client.py`
only carry each step out, one blocking and one awaited, so the two cannot drift apart.
"""

from __future__ import annotations

import contextlib
import dataclasses
import email.utils
import os
import random
import time
import warnings
from collections.abc import Callable, Generator, Iterator, Mapping
from typing import Any, Generic, Literal, Protocol, TypeVar

import httpx
import numpy as np
from numpy.typing import ArrayLike

from . import _wire
from ._exceptions import (
    GabortexError,
    JobError,
    NotFoundError,
    ProblemError,
    TransportError,
    error_from_response,
    problem_fields,
)
from ._models import Job, JobEvent, Noise, SpectrumResult, StoredMesh, noise_dict, params_dict
from ._wire import GLB, JSON, NPY, PLY, USDA, USDZ, Call

DEFAULT_URL = "http://127.0.0.1:8000"
Progress = Callable[[Job], Any]
Transport = Literal["auto", "json", "npy"]
MeshAnswer = Literal["values", "ply", "glb", "usdz", "usda"]
Up = Literal["+x", "-x", "+y", "-y", "+z", "-z"]
NoiseArg = Noise | Mapping[str, Any] | None
# a path, bytes, a binary file object, a trimesh object (see `_wire.mesh_part`), or a
# mesh the service keeps (`StoredMesh`: only its id is sent)
MeshInput = str | os.PathLike[str] | bytes | bytearray | memoryview | StoredMesh | Any
Parse = Callable[[httpx.Response], Any]
T = TypeVar("T")

# -- the steps a flow asks its twin to carry out ----------------------------------------------


class StepIO(Protocol):
    """What a twin offers its steps: the three kinds of I/O, blocking or awaitable."""

    _sleep: Callable[[float], Any]

    def _request(self, call: Call) -> Any: ...

    def _follow(self, follow: Follow) -> Any: ...


@dataclasses.dataclass(frozen=True)
class Send:
    """Send one request; the answer is the `httpx.Response` (an httpx error is thrown)."""

    call: Call

    def on(self, io: StepIO) -> Any:
        return io._request(self.call)


@dataclasses.dataclass(frozen=True)
class Sleep:
    """Wait `seconds`; the answer is None."""

    seconds: float

    def on(self, io: StepIO) -> Any:
        return io._sleep(self.seconds)


@dataclasses.dataclass(frozen=True)
class Follow:
    """Read the job's event stream, handing each event to `feed` until it returns True
    or the stream ends; the answer is None (a failed stream's error is thrown)."""

    job: str
    feed: Callable[[JobEvent], bool]

    def on(self, io: StepIO) -> Any:
        return io._follow(self)


Step = Send | Sleep | Follow
Flow = Generator[Step, Any, T]


# -- decisions --------------------------------------------------------------------------------


@dataclasses.dataclass
class Retry:
    """Bounded retries: `attempts` tries in all, delays backoff * 2^k (jittered, at most
    max_delay), or the service's `Retry-After` (at most max_delay) when it gives one."""

    attempts: int = 4
    backoff: float = 0.25
    max_delay: float = 30.0
    statuses: tuple[int, ...] = (429, 503)

    def delay(self, attempt: int, response: httpx.Response | None) -> float:
        after = retry_after(response) if response is not None else None
        if after is not None:
            return min(after, self.max_delay)
        base = self.backoff * 2.0**attempt
        return min(base * (0.5 + random.random() / 2), self.max_delay)


def retry_after(response: httpx.Response) -> float | None:
    """Seconds from a Retry-After header (delta-seconds or an HTTP date), else None."""
    value = response.headers.get("retry-after")
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


def _passing(response: httpx.Response) -> bool:
    """Whether a 429 or 503 passes by itself: not a key's stored meshes at their share,
    which frees only when the key deletes one or one expires (its Retry-After may be an
    hour), so the caller hears of it at once."""
    if response.status_code != 429 or "json" not in response.headers.get("content-type", ""):
        return True
    try:
        kind = str(response.json().get("type", ""))
    except ValueError:
        return True
    return not kind.endswith("/meshes-full")


def job_id_of(job: Job | str) -> str:
    return job.id if isinstance(job, Job) else str(job)


def _job_from_accepted(response: httpx.Response) -> Job:
    """The job a 202 answer names: its JSON body, else the id at the end of Location."""
    body: dict[str, Any] = {}
    try:
        parsed = response.json()
        body = parsed if isinstance(parsed, dict) else {}
    except ValueError:
        pass
    location = response.headers.get("location", "")
    job_id = body.get("id") or body.get("job_id") or location.rstrip("/").rsplit("/", 1)[-1]
    if not job_id:
        raise GabortexError(
            "202 Accepted without a job id or Location", status=202, response=response
        )
    body.setdefault("state", "queued")
    return Job.from_json(body, str(job_id))


def _job_failure(job: Job) -> JobError:
    """The error for a job that ended without a result (its problem details if given)."""
    err = job.raw.get("error") or job.raw.get("problem")
    kwargs: dict[str, Any] = {}
    detail = f"job {job.id} {job.state}"
    if isinstance(err, Mapping):
        kwargs = problem_fields(dict(err))
        kwargs["status"] = err.get("status")
        detail += f": {err.get('detail') or err.get('title') or ''}".rstrip(": ")
    elif isinstance(err, str):
        detail += f": {err}"
    kwargs["title"] = kwargs.get("title") or f"Job {job.state}"
    return JobError(detail, job=job, **kwargs)


def _retry_job(exc: JobError, retry: Retry, attempt: int) -> bool:
    """Whether a failed job is worth submitting again: its work met a full queue (429;
    not a 503, which may be a job that ran out of time), and attempts are left."""
    return exc.status == 429 and 429 in retry.statuses and attempt < retry.attempts - 1


def _event_job(event: JobEvent, job_id: str) -> Job | None:
    """A Job from one event: its data's state and progress (the event name as a state
    when the data has none)."""
    data = event.data if isinstance(event.data, dict) else {}
    if not data and event.event in ("message", "ping", "keepalive"):
        return None
    body = dict(data)
    if "state" not in body and "status" not in body:
        body["state"] = event.event if event.event not in ("progress", "message") else "running"
    return Job.from_json(body, job_id)


class _EventFollower:
    """What `wait` makes of a job's events: each state to `progress`, stop at the end
    or at the deadline, and remember the last state seen."""

    def __init__(self, job_id: str, progress: Progress | None, deadline: float | None) -> None:
        self.job_id = job_id
        self.progress = progress
        self.deadline = deadline
        self.last: Job | None = None

    def feed(self, event: JobEvent) -> bool:
        """Take one event; True when following should stop."""
        state = _event_job(event, self.job_id)
        if state is None:
            return False
        self.last = state
        if self.progress is not None:
            self.progress(state)
        return state.finished or (self.deadline is not None and time.monotonic() > self.deadline)


def _no_event_stream(exc: Exception) -> bool:
    """Whether a failed event stream means "none here, poll instead" (a 404 or a stream
    the service does not offer, or no HTTP answer) rather than an error to raise."""
    if isinstance(exc, ProblemError):
        return isinstance(exc, NotFoundError) or exc.status in (405, 406, 501)
    return isinstance(exc, httpx.HTTPError)


# -- request builders -------------------------------------------------------------------------


def _mesh_answer(output: str | None, format: str | None) -> tuple[str | None, str]:
    """(the noise output, the answer's format) of a `vertices` call. `output` named the
    answer's format before noise outputs existed: values, ply and glb there still mean
    that (with a DeprecationWarning), and are never noise outputs."""
    if output in ("values", "ply", "glb"):
        warnings.warn(
            f"vertices(output={output!r}) is now format={output!r}; output names the noise "
            "output (value, phase, gradient, ...)",
            DeprecationWarning,
            stacklevel=5,
        )
        if format not in (None, output):
            raise ValueError(f"format: {format!r} and the older output={output!r} disagree")
        return None, output
    return output, format or "values"


def _array(value: ArrayLike, name: str, ndim: int) -> np.ndarray:
    """A float array of rank `ndim` (float32/float64 kept as given, others as float64)."""
    arr = np.asarray(value)
    if arr.dtype.kind != "f":
        arr = arr.astype(np.float64)
    if arr.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {arr.shape}")
    return arr


def _spectrum_of(response: httpx.Response) -> SpectrumResult:
    if response.headers.get("content-type", "").startswith("image/"):
        variance = float(response.headers.get("x-gabortex-variance", "nan"))
        return SpectrumResult(None, None, variance, None, _wire.content_of(response))
    body = response.json()
    return SpectrumResult(
        np.asarray(body["frequencies"], dtype=np.float64),
        np.asarray(body["power"], dtype=np.float64),
        float(body["variance"]),
        float(body["variance_truncated"]),
        gradient_variance=body.get("gradient_variance"),
    )


def mesh_body(mesh: MeshInput, mesh_format: str | None, params: dict[str, Any]) -> dict:
    """A mesh request's body: a stored mesh's id in the parameters, sent as JSON; else the
    file as the `mesh` part of a multipart form beside the `params` part."""
    if isinstance(mesh, StoredMesh):
        if mesh_format is not None:
            raise ValueError("mesh_format: a stored mesh keeps the format of its upload")
        return {"json": {**params, "mesh_id": mesh.id}}
    return {
        "data": {"params": _wire.params_part(params)},
        "files": {"mesh": _wire.mesh_part(mesh, mesh_format)},
    }


class BaseClient:
    """Configuration, request building and the flows of both clients (no I/O).

    base_url : the service (default: $GABORTEX_URL, else http://127.0.0.1:8000)
    timeout : seconds per request (httpx timeout; None waits forever)
    api_key : sent as `Authorization: Bearer <key>` (default: $GABORTEX_API_KEY)
    retries : attempts in all on 429/503/refused connections (or a `Retry`)
    npy_threshold : points from which arrays travel as .npy instead of JSON
    poll_interval : first delay between polls of a job without an event stream
    headers : sent with every request
    """

    def __init__(
        self,
        base_url: str | None = None,
        *,
        timeout: float | httpx.Timeout | None = 60.0,
        api_key: str | None = None,
        retries: int | Retry = 4,
        npy_threshold: int = 1024,
        poll_interval: float = 0.2,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        self.base_url = (base_url or os.environ.get("GABORTEX_URL") or DEFAULT_URL).rstrip("/")
        self.timeout = timeout
        self.retry = retries if isinstance(retries, Retry) else Retry(attempts=max(1, retries))
        self.npy_threshold = int(npy_threshold)
        self.poll_interval = float(poll_interval)
        self._headers = {"user-agent": "gabortex-client/0.1", **(headers or {})}
        api_key = api_key if api_key is not None else os.environ.get("GABORTEX_API_KEY")
        if api_key:
            self._headers["authorization"] = f"Bearer {api_key}"

    # -- request builders ---------------------------------------------------------------

    def _points_call(
        self,
        points: ArrayLike,
        noise: NoiseArg,
        mode: str,
        normals: ArrayLike | None,
        footprint: ArrayLike | None,
        transport: str,
        output: str | None = None,
    ) -> Call:
        arrays = {"points": _array(points, "points", 2)}
        if normals is not None:
            arrays["normals"] = _array(normals, "normals", 2)
        if footprint is not None:
            arrays["footprint"] = _array(footprint, "footprint", 3)
        params = params_dict(noise=noise_dict(noise), mode=mode, output=output)
        if transport not in ("auto", "json", "npy"):
            raise ValueError(f"transport: expected auto, json or npy, got {transport!r}")
        binary = transport == "npy" or (
            transport == "auto" and len(arrays["points"]) >= self.npy_threshold
        )
        one_length = len({len(v) for v in arrays.values()}) == 1
        if binary and one_length:  # the whole body one .npy: the points, or records of all
            body = arrays["points"] if len(arrays) == 1 else None
            return Call(
                "POST",
                "/v1/noise/points",
                _wire.values_of,
                content=_wire.to_npy(body) if body is not None else _wire.to_records_npy(arrays),
                params={"params": _wire.params_part(params)},
                headers={"accept": NPY, "content-type": NPY},
            )
        if binary:  # rows that disagree: as parts, so that the server names the field
            return Call(
                "POST",
                "/v1/noise/points",
                _wire.values_of,
                data={"params": _wire.params_part(params)},
                files={k: (f"{k}.npy", _wire.to_npy(v), NPY) for k, v in arrays.items()},
                headers={"accept": NPY},
            )
        body_json = {**params, **{k: v.tolist() for k, v in arrays.items()}}
        return Call(
            "POST", "/v1/noise/points", _wire.values_of, json=body_json, headers={"accept": JSON}
        )

    def _vertices_call(
        self,
        mesh: MeshInput,
        noise: NoiseArg,
        mode: str,
        footprint: float | str | None,
        output: str | None,
        format: str | None,
        mesh_format: str | None,
        up: str | None = None,
    ) -> Call:
        output, answer = _mesh_answer(output, format)
        accept = {"values": NPY, "ply": PLY, "glb": GLB, "usdz": USDZ, "usda": USDA}.get(answer)
        if accept is None:
            raise ValueError(f"format: expected values, ply, glb, usdz or usda, got {answer!r}")
        params = params_dict(
            noise=noise_dict(noise), mode=mode, footprint=footprint, up=up, output=output
        )
        parse = _wire.values_of if answer == "values" else _wire.content_of
        return Call(
            "POST",
            "/v1/noise/mesh",
            parse,
            **mesh_body(mesh, mesh_format, params),
            headers={"accept": accept},
        )

    def _texture_call(self, noise: NoiseArg, fields: Mapping[str, Any]) -> Call:
        body = params_dict(noise=noise_dict(noise), **fields)
        return Call("POST", "/v1/texture", _wire.content_of, json=body)

    def _spectrum_call(self, noise: NoiseArg, fields: Mapping[str, Any]) -> Call:
        body = params_dict(noise=noise_dict(noise), **fields)
        return Call("POST", "/v1/spectrum", _spectrum_of, json=body)

    def _mesh_job_call(
        self,
        path: str,
        mesh: MeshInput,
        noise: NoiseArg,
        mesh_format: str | None,
        accept: str | None,
        fields: Mapping[str, Any],
        extra: Mapping[str, Any],
    ) -> Call:
        # extra: params this client has no keyword for yet, sent as they are
        params = params_dict(noise=noise_dict(noise), **fields, **extra)
        headers = {"accept": accept} if accept else {}
        return Call(
            "POST",
            path,
            _wire.content_of,
            **mesh_body(mesh, mesh_format, params),
            headers=headers,
            jobs=True,
        )

    @staticmethod
    def _get(path: str, parse: Parse = _wire.json_of) -> Call:
        return Call("GET", path, parse)

    @staticmethod
    def _job_path(job: Job | str, tail: str = "") -> str:
        return f"/v1/jobs/{job_id_of(job)}{tail}"

    def _poll_delay(self, attempt: int, response: httpx.Response | None) -> float:
        after = retry_after(response) if response is not None else None
        if after is not None:
            return min(after, 5.0)
        return min(self.poll_interval * 1.5**attempt, 2.0)

    # -- flows ----------------------------------------------------------------------------

    def _send(self, call: Call, retry: bool = True) -> Flow[httpx.Response]:
        """The call's successful answer, through the retries (an error status raised)."""
        attempts = self.retry.attempts if retry else 1
        for attempt in range(attempts):
            last = attempt == attempts - 1
            try:
                response: httpx.Response = yield Send(call)
            except httpx.ConnectError as exc:
                if last:
                    raise TransportError(f"cannot connect to {self.base_url}: {exc}") from exc
                yield Sleep(self.retry.delay(attempt, None))
                continue
            except httpx.TimeoutException as exc:
                raise TransportError(f"{call.method} {call.path} timed out: {exc}") from exc
            except httpx.HTTPError as exc:
                raise TransportError(f"{call.method} {call.path} failed: {exc}") from exc
            if response.status_code in self.retry.statuses and not last and _passing(response):
                yield Sleep(self.retry.delay(attempt, response))
                continue
            if response.status_code >= 400:
                raise error_from_response(response)
            return response
        raise AssertionError("unreachable")

    def _run(
        self,
        call: Call,
        wait: bool = True,
        progress: Progress | None = None,
        timeout: float | None = None,
    ) -> Flow[Any]:
        """The call's parsed result; a 202 of a job call is the job, followed to its
        result unless `wait` is false (then the `Job` itself)."""
        for attempt in range(self.retry.attempts):
            response = yield from self._send(call)
            if response.status_code != 202 or not call.jobs:
                return call.parse(response)
            job = _job_from_accepted(response)
            if not wait:
                return job
            try:
                return (yield from self._wait(job, progress, timeout, True, call.parse))
            except JobError as exc:  # a job refused by a full queue: submit it again
                if not _retry_job(exc, self.retry, attempt):
                    raise
                yield Sleep(self.retry.delay(attempt, None))
        raise AssertionError("unreachable")

    def _wait(
        self,
        job: Job | str,
        progress: Progress | None,
        timeout: float | None,
        events: bool,
        parse: Parse,
    ) -> Flow[Any]:
        """A job followed to its end: its result, or JobError / TransportError (the
        public `wait`)."""
        job_id = job_id_of(job)
        deadline = None if timeout is None else time.monotonic() + timeout
        if isinstance(job, Job) and progress is not None:
            progress(job)
        state = (yield from self._follow_events(job_id, progress, deadline)) if events else None
        attempt = 0
        while state is None or not state.finished:
            if deadline is not None and time.monotonic() > deadline:
                raise TransportError(f"job {job_id}: not finished after {timeout} s")
            response = yield from self._send(self._get(self._job_path(job_id)))
            state = Job.from_json(response.json(), job_id)
            if progress is not None:
                progress(state)
            if not state.finished:
                yield Sleep(self._poll_delay(attempt, response))
                attempt += 1
        if not state.succeeded:
            if state.state == "failed":  # fetching a failed job's result frees it
                with contextlib.suppress(GabortexError):
                    yield from self._send(self._get(self._job_path(job_id, "/result")), retry=False)
            raise _job_failure(state)
        return (yield from self._run(self._get(self._job_path(job_id, "/result"), parse)))

    def _follow_events(
        self, job_id: str, progress: Progress | None, deadline: float | None
    ) -> Flow[Job | None]:
        """The last state the event stream gave (None when it gave none or is missing)."""
        follower = _EventFollower(job_id, progress, deadline)
        try:
            yield Follow(job_id, follower.feed)
        except (ProblemError, httpx.HTTPError) as exc:
            if not _no_event_stream(exc):
                raise
            return follower.last
        # a stream that ended before the job did leaves it to polling
        last = follower.last
        return None if last is None or not last.finished else last


class Stepper(Generic[T]):
    """Walks a flow step by step for a twin: iterate for the steps, `settle` each with
    its answer (or its error, which is thrown into the flow); then `value` holds the
    flow's result. Errors that are not `Exception`s (Ctrl-C) pass straight through."""

    def __init__(self, flow: Flow[T]) -> None:
        self._flow = flow
        self._answer: Any = None
        self._error: Exception | None = None

    def __iter__(self) -> Iterator[Step]:
        with contextlib.closing(self._flow):
            while True:
                try:
                    if self._error is None:
                        step = self._flow.send(self._answer)
                    else:
                        step = self._flow.throw(self._error)
                except StopIteration as stop:
                    self.value: T = stop.value
                    return
                self._answer, self._error = None, None
                yield step

    def settle(self, step: Step, io: StepIO) -> None:
        """Carry out a step with blocking I/O."""
        try:
            self._answer = step.on(io)
        except Exception as exc:  # the step's error belongs to the flow
            self._error = exc

    async def asettle(self, step: Step, io: StepIO) -> None:
        """Carry out a step by awaiting its I/O."""
        try:
            self._answer = await step.on(io)
        except Exception as exc:
            self._error = exc

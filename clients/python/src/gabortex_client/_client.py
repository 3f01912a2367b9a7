"""`Client` and `AsyncClient`: one method per endpoint of a gabortex service.

Both are a `BaseClient` (`_base`), whose flows decide everything about a request, and
take their methods from `_endpoints`, written once for both. Each twin only carries out
the flows' steps with its httpx client: `Client` blocking, `AsyncClient` awaited. A call
is retried on 429, 503 and refused connections; a 202 answer is a job, followed to its
result with progress reported to a callback (see `_base`).
"""

from __future__ import annotations

import asyncio
import functools
import inspect
import time
from collections.abc import AsyncIterator, Callable, Coroutine, Iterator
from typing import Any, Concatenate, ParamSpec, TypeVar

import httpx

from . import _endpoints, _wire
from ._base import DEFAULT_URL, BaseClient, Flow, Follow, Retry, Stepper
from ._exceptions import error_from_response
from ._models import Job, JobEvent
from ._wire import Call

__all__ = ["DEFAULT_URL", "AsyncClient", "Client", "Retry"]

P = ParamSpec("P")
T = TypeVar("T")
EVENT_STREAM = {"accept": "text/event-stream"}


def _method(method: Callable[..., Any], flow: Callable[..., Any]) -> None:
    """Give a twin's method its flow's name, docstring and signature, the latter with
    the value the flow ends in as its return annotation (what a caller gets back)."""
    functools.update_wrapper(method, flow)
    signature = inspect.signature(flow)
    returns = signature.return_annotation
    if isinstance(returns, str) and returns.startswith("Flow[") and returns.endswith("]"):
        returns = returns[len("Flow[") : -1]
    method.__signature__ = signature.replace(return_annotation=returns)  # type: ignore[attr-defined]


def _blocking(
    flow: Callable[Concatenate[BaseClient, P], Flow[T]],
) -> Callable[Concatenate[Client, P], T]:
    """An endpoint as a method of `Client`: its flow run to the end, blocking."""

    def method(self: Client, /, *args: P.args, **kwargs: P.kwargs) -> T:
        return self._drive(flow(self, *args, **kwargs))

    _method(method, flow)
    return method


def _awaitable(
    flow: Callable[Concatenate[BaseClient, P], Flow[T]],
) -> Callable[Concatenate[AsyncClient, P], Coroutine[Any, Any, T]]:
    """An endpoint as a method of `AsyncClient`: its flow run to the end, awaited."""

    async def method(self: AsyncClient, /, *args: P.args, **kwargs: P.kwargs) -> T:
        return await self._drive(flow(self, *args, **kwargs))

    _method(method, flow)
    return method


def _events(job: Job | str) -> tuple[str, str]:
    return "GET", BaseClient._job_path(job, "/events")


class Client(BaseClient):
    """A blocking client::

        with Client("http://127.0.0.1:8000") as gt:
            values = gt.points(pts, noise={"frequency": 3.0}, mode="solid")  # (N,) float32
            png = gt.render("bunny.obj", Noise(frequency=8), progress=print)

    base_url : the service (default: $GABORTEX_URL, else http://127.0.0.1:8000)
    timeout : seconds per request (httpx timeout; None waits forever)
    api_key : sent as `Authorization: Bearer <key>` (default: $GABORTEX_API_KEY)
    retries : attempts in all on 429/503/refused connections (or a `Retry`)
    npy_threshold : points from which arrays travel as .npy instead of JSON
    transport : an httpx transport (tests pass httpx.MockTransport)
    poll_interval, headers : see `BaseClient`
    """

    def __init__(
        self,
        base_url: str | None = None,
        *,
        transport: httpx.BaseTransport | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(base_url, **kwargs)
        self._http = httpx.Client(
            base_url=self.base_url,
            timeout=self.timeout,
            headers=self._headers,
            transport=transport,
        )
        self._sleep: Callable[[float], Any] = time.sleep

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    # -- the steps' I/O -------------------------------------------------------------------

    def _drive(self, flow: Flow[T]) -> T:
        stepper = Stepper(flow)
        for step in stepper:
            stepper.settle(step, self)
        return stepper.value

    def _request(self, call: Call) -> httpx.Response:
        return self._http.request(call.method, call.path, **call.request_kwargs(pieces=True))

    def _follow(self, follow: Follow) -> None:
        for event in self.job_events(follow.job):
            if follow.feed(event):
                break

    # -- endpoints ------------------------------------------------------------------------

    points = _blocking(_endpoints.points)
    vertices = _blocking(_endpoints.vertices)
    texture = _blocking(_endpoints.texture)
    spectrum = _blocking(_endpoints.spectrum)
    render = _blocking(_endpoints.render)
    bake = _blocking(_endpoints.bake)
    store_mesh = _blocking(_endpoints.store_mesh)
    stored_meshes = _blocking(_endpoints.stored_meshes)
    stored_mesh = _blocking(_endpoints.stored_mesh)
    delete_mesh = _blocking(_endpoints.delete_mesh)
    info = _blocking(_endpoints.info)
    health = _blocking(_endpoints.health)
    ready = _blocking(_endpoints.ready)
    job = _blocking(_endpoints.job)
    job_result = _blocking(_endpoints.job_result)
    cancel_job = _blocking(_endpoints.cancel_job)
    wait = _blocking(_endpoints.wait)

    def job_events(self, job: Job | str) -> Iterator[JobEvent]:
        """The job's server-sent events, as they come, until the service ends the stream."""
        with self._http.stream(*_events(job), headers=EVENT_STREAM) as response:
            if response.status_code >= 400:
                response.read()
                raise error_from_response(response)
            decoder = _wire.SSEDecoder()
            for line in response.iter_lines():
                yield from decoder.events(line)


class AsyncClient(BaseClient):
    """The asyncio twin of `Client`: the same methods, awaited::

    async with AsyncClient(url) as gt:
        values = await gt.points(pts, noise=Noise(frequency=3.0))
    """

    def __init__(
        self,
        base_url: str | None = None,
        *,
        transport: httpx.AsyncBaseTransport | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(base_url, **kwargs)
        self._http = httpx.AsyncClient(
            base_url=self.base_url,
            timeout=self.timeout,
            headers=self._headers,
            transport=transport,
        )
        self._sleep: Callable[[float], Any] = asyncio.sleep

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    # -- the steps' I/O -------------------------------------------------------------------

    async def _drive(self, flow: Flow[T]) -> T:
        stepper = Stepper(flow)
        for step in stepper:
            await stepper.asettle(step, self)
        return stepper.value

    async def _request(self, call: Call) -> httpx.Response:
        return await self._http.request(call.method, call.path, **call.request_kwargs())

    async def _follow(self, follow: Follow) -> None:
        async for event in self.job_events(follow.job):
            if follow.feed(event):
                break

    # -- endpoints ------------------------------------------------------------------------

    points = _awaitable(_endpoints.points)
    vertices = _awaitable(_endpoints.vertices)
    texture = _awaitable(_endpoints.texture)
    spectrum = _awaitable(_endpoints.spectrum)
    render = _awaitable(_endpoints.render)
    bake = _awaitable(_endpoints.bake)
    store_mesh = _awaitable(_endpoints.store_mesh)
    stored_meshes = _awaitable(_endpoints.stored_meshes)
    stored_mesh = _awaitable(_endpoints.stored_mesh)
    delete_mesh = _awaitable(_endpoints.delete_mesh)
    info = _awaitable(_endpoints.info)
    health = _awaitable(_endpoints.health)
    ready = _awaitable(_endpoints.ready)
    job = _awaitable(_endpoints.job)
    job_result = _awaitable(_endpoints.job_result)
    cancel_job = _awaitable(_endpoints.cancel_job)
    wait = _awaitable(_endpoints.wait)

    async def job_events(self, job: Job | str) -> AsyncIterator[JobEvent]:
        """As `Client.job_events`."""
        async with self._http.stream(*_events(job), headers=EVENT_STREAM) as response:
            if response.status_code >= 400:
                await response.aread()
                raise error_from_response(response)
            decoder = _wire.SSEDecoder()
            async for line in response.aiter_lines():
                for event in decoder.events(line):
                    yield event

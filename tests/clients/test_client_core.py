"""The client's core decides without I/O: its flows are driven here by hand, step by step,
answering each `Send`, `Sleep` and `Follow` as a transport would."""

from __future__ import annotations

import httpx
import pytest
from gabortex_client import Job, JobEvent, Retry, TransportError, _endpoints
from gabortex_client._base import BaseClient, Follow, Send, Sleep


def answer(status: int, request: httpx.Request, **kwargs) -> httpx.Response:
    return httpx.Response(status, request=request, **kwargs)


def request_of(step: Send) -> httpx.Request:
    return httpx.Request(step.call.method, "http://gt.test" + step.call.path)


def test_a_503_is_retried_after_what_retry_after_says_then_answered():
    core = BaseClient("http://gt.test", retries=Retry(attempts=3))
    flow = _endpoints.info(core)
    step = next(flow)
    assert isinstance(step, Send) and step.call.path == "/v1/info"
    step = flow.send(answer(503, request_of(step), headers={"retry-after": "2"}))
    assert step == Sleep(2.0)
    step = flow.send(None)
    assert isinstance(step, Send)
    with pytest.raises(StopIteration) as done:
        flow.send(answer(200, request_of(step), json={"version": "x"}))
    assert done.value.value == {"version": "x"}


def test_refused_connections_are_retried_then_a_transport_error():
    core = BaseClient("http://gt.test", retries=2)
    flow = _endpoints.health(core)
    step = next(flow)
    refused = httpx.ConnectError("refused", request=request_of(step))
    assert isinstance(flow.throw(refused), Sleep)
    assert isinstance(flow.send(None), Send)
    with pytest.raises(TransportError, match="cannot connect to http://gt.test"):
        flow.throw(refused)


def test_a_job_is_followed_through_its_events_to_its_result():
    core = BaseClient("http://gt.test")
    seen: list[Job] = []
    flow = _endpoints.wait(core, "j1", progress=seen.append)
    step = next(flow)
    assert isinstance(step, Follow) and step.job == "j1"
    assert step.feed(JobEvent("progress", {"state": "running", "progress": 0.5})) is False
    assert step.feed(JobEvent("done", {"state": "succeeded"})) is True
    step = flow.send(None)
    assert isinstance(step, Send) and step.call.path == "/v1/jobs/j1/result"
    png = answer(200, request_of(step), content=b"\x89PNG", headers={"content-type": "image/png"})
    with pytest.raises(StopIteration) as done:
        flow.send(png)
    assert done.value.value == b"\x89PNG" and done.value.value.media_type == "image/png"
    assert [job.state for job in seen] == ["running", "succeeded"]


def test_a_stream_that_ends_before_the_job_leaves_it_to_polling():
    core = BaseClient("http://gt.test", poll_interval=0.1)
    flow = _endpoints.wait(core, "j1")
    step = next(flow)
    assert isinstance(step, Follow) and step.feed(JobEvent("progress", {"progress": 0.2})) is False
    step = flow.send(None)
    assert isinstance(step, Send) and step.call.path == "/v1/jobs/j1"
    step = flow.send(answer(200, request_of(step), json={"id": "j1", "state": "running"}))
    assert step == Sleep(0.1)

"""`DrainRefusedBody`: which early answers first read the rest of the body, and how far.

An ASGI app that answers without reading its body, driven by a receive() that hands out
body parts and counts them: the count says how much of the body the middleware read
before the answer went out."""

from __future__ import annotations

import asyncio

import pytest

from service.connections import DrainRefusedBody


def refusing_app(status: int, read_parts: int = 0):
    async def app(scope, receive, send):
        for _ in range(read_parts):
            await receive()
        await send({"type": "http.response.start", "status": status, "headers": []})
        await send({"type": "http.response.body", "body": b"no"})

    return app


def run(app, headers: dict[str, str], parts: int = 8, part_bytes: int = 1000, stall_after=None):
    """(parts read by the time the response started, events sent) for a body of `parts`."""
    read = 0
    sent_at: list[int] = []

    async def receive():
        nonlocal read
        if stall_after is not None and read >= stall_after:
            await asyncio.sleep(3600)
        read += 1
        return {"type": "http.request", "body": b"x" * part_bytes, "more_body": read < parts}

    async def send(message):
        if message["type"] == "http.response.start":
            sent_at.append(read)

    scope = {
        "type": "http",
        "headers": [(k.encode(), v.encode()) for k, v in headers.items()],
    }
    asyncio.run(app(scope, receive, send))
    return sent_at[0]


LENGTH = {"content-length": "8000"}


@pytest.mark.parametrize("status", [401, 413, 415, 422, 503])
def test_an_answer_before_the_body_reads_all_of_it_first(status):
    assert run(DrainRefusedBody(refusing_app(status)), LENGTH) == 8
    assert run(DrainRefusedBody(refusing_app(status)), {"transfer-encoding": "chunked"}) == 8


def test_an_answer_after_part_of_the_body_reads_the_rest():
    assert run(DrainRefusedBody(refusing_app(413, read_parts=3)), LENGTH) == 8


def test_a_408_is_not_drained():
    assert run(DrainRefusedBody(refusing_app(408, read_parts=2)), LENGTH) == 2


def test_a_body_nobody_asked_for_under_100_continue_is_not_invited():
    headers = {**LENGTH, "expect": "100-continue"}
    assert run(DrainRefusedBody(refusing_app(401)), headers) == 0
    # once the app has asked for the body, the client is sending it: read the rest
    assert run(DrainRefusedBody(refusing_app(413, read_parts=1)), headers) == 8


def test_a_body_declared_longer_than_the_bound_is_not_read():
    app = DrainRefusedBody(refusing_app(413), max_bytes=4000)
    assert run(app, LENGTH) == 0


def test_draining_stops_at_the_byte_bound_of_a_chunked_body():
    app = DrainRefusedBody(refusing_app(413), max_bytes=2500)
    assert run(app, {"transfer-encoding": "chunked"}, parts=100) == 3  # 3000 > 2500 bytes


def test_draining_stops_at_its_time_bound():
    app = DrainRefusedBody(refusing_app(413), max_s=0.2)
    assert run(app, LENGTH, stall_after=4) == 4


def test_requests_without_a_body_pass_through():
    assert run(DrainRefusedBody(refusing_app(404)), {}) == 0
    assert run(DrainRefusedBody(refusing_app(404)), {"content-length": "0"}) == 0

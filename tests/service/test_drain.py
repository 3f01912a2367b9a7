"""`DrainRefusedBody`: which early answers first read the rest of the body, how far, and
which of them close their connection.

An ASGI app that answers after reading `read_parts` of its body, driven by a receive()
that hands out body parts, counts them, and then blocks as uvicorn's does once the body
has ended: the count says how much of the body was read by the time the answer went out.
"""

from __future__ import annotations

import asyncio

import pytest

from service.edge.connections import DrainRefusedBody


def refusing_app(status: int, read_parts: int = 0):
    async def app(scope, receive, send):
        for _ in range(read_parts):
            await receive()
        await send({"type": "http.response.start", "status": status, "headers": []})
        await send({"type": "http.response.body", "body": b"no"})

    return app


def run(app, headers: dict[str, str], parts: int = 8, part_bytes: int = 1000, stall_after=None):
    """(parts read when the response started, whether it closes its connection)."""
    read = 0
    started: list[tuple[int, bool]] = []

    async def receive():
        nonlocal read
        if read >= parts or (stall_after is not None and read >= stall_after):
            await asyncio.sleep(3600)  # the body has ended (or stalls): nothing comes
        read += 1
        return {"type": "http.request", "body": b"x" * part_bytes, "more_body": read < parts}

    async def send(message):
        if message["type"] == "http.response.start":
            closes = (b"connection", b"close") in message["headers"]
            started.append((read, closes))

    scope = {"type": "http", "headers": [(k.encode(), v.encode()) for k, v in headers.items()]}
    asyncio.run(asyncio.wait_for(app(scope, receive, send), 2.0))  # < the default max_s
    return started[0]


LENGTH = {"content-length": "8000"}
CHUNKED = {"transfer-encoding": "chunked"}


@pytest.mark.parametrize("status", [401, 413, 415, 422, 503])
def test_an_answer_before_the_body_reads_all_of_it_first(status):
    assert run(DrainRefusedBody(refusing_app(status)), LENGTH) == (8, False)
    assert run(DrainRefusedBody(refusing_app(status)), CHUNKED) == (8, False)


def test_an_answer_after_part_of_the_body_reads_the_rest():
    assert run(DrainRefusedBody(refusing_app(413, read_parts=3)), LENGTH) == (8, False)


def test_an_answer_after_the_whole_body_waits_for_nothing():
    assert run(DrainRefusedBody(refusing_app(200, read_parts=8)), LENGTH) == (8, False)


def test_a_408_is_not_drained_and_closes():
    assert run(DrainRefusedBody(refusing_app(408, read_parts=2)), LENGTH) == (2, True)


def test_a_body_nobody_asked_for_under_100_continue_is_not_invited():
    headers = {**LENGTH, "expect": "100-continue"}
    assert run(DrainRefusedBody(refusing_app(401)), headers) == (0, True)
    # once the app has asked for the body, the client is sending it: read the rest
    assert run(DrainRefusedBody(refusing_app(413, read_parts=1)), headers) == (8, False)


def test_a_body_declared_longer_than_the_bound_is_not_read_and_closes():
    app = DrainRefusedBody(refusing_app(413), max_bytes=4000)
    assert run(app, LENGTH) == (0, True)


def test_draining_stops_at_the_byte_bound_of_a_chunked_body_and_closes():
    app = DrainRefusedBody(refusing_app(413), max_bytes=2500)
    assert run(app, CHUNKED, parts=100) == (3, True)  # 3000 > 2500 bytes


def test_draining_stops_at_its_time_bound_and_closes():
    app = DrainRefusedBody(refusing_app(413), max_s=0.2)
    assert run(app, LENGTH, stall_after=4) == (4, True)


def test_requests_without_a_body_pass_through():
    assert run(DrainRefusedBody(refusing_app(404)), {}) == (0, False)
    assert run(DrainRefusedBody(refusing_app(404)), {"content-length": "0"}) == (0, False)


def test_a_body_the_app_is_reading_itself_is_left_to_it():
    """A response that starts while the app waits in receive() (a disconnect listener, a
    body streamed elsewhere): a drain would race the app's own read for the same parts."""

    async def app(scope, receive, send):
        reader = asyncio.ensure_future(receive())
        await asyncio.sleep(0)  # the reader is inside receive()
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"streamed"})
        reader.cancel()

    assert run(DrainRefusedBody(app, max_s=60.0), LENGTH, stall_after=0) == (0, False)

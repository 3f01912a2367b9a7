"""Body parts through gabortex's uvicorn protocols: the httptools protocol hands a part on
as the parser's own bytes (no copy into uvicorn's bytearray and back out), joins parts that
meet before a receive(), and a large body arrives whole and in order on either protocol
and loop."""

from __future__ import annotations

import asyncio
import hashlib
import socket
import threading
import time
from types import SimpleNamespace

import httpx
import pytest
import uvicorn

from service.edge.connections import protocol_class

httptools = pytest.importorskip("httptools")


def fake_protocol():
    """The httptools protocol's on_body with just what uvicorn's own on_body reads."""
    proto = object.__new__(protocol_class(10.0, "httptools"))
    proto.parser = SimpleNamespace(should_upgrade=lambda: False)
    proto.flow = SimpleNamespace(paused=0)
    proto.flow.pause_reading = lambda: setattr(proto.flow, "paused", proto.flow.paused + 1)
    proto.cycle = SimpleNamespace(
        body=bytearray(), response_complete=False, message_event=asyncio.Event()
    )
    return proto


def test_a_part_that_arrives_alone_is_handed_on_uncopied():
    proto = fake_protocol()
    part = bytes(range(256)) * 400
    proto.on_body(part)
    assert proto.cycle.body is part  # receive()'s bytes(part) is `part` too
    assert bytes(proto.cycle.body) is part
    assert proto.cycle.message_event.is_set() and proto.flow.paused == 1  # > 64 KiB


def test_parts_that_meet_before_a_receive_are_joined_in_order():
    proto = fake_protocol()
    proto.on_body(b"abc")
    proto.on_body(b"def")
    proto.on_body(b"g")
    assert proto.cycle.body == b"abcdefg" and proto.flow.paused == 0
    proto.cycle.body = bytearray()  # what uvicorn's receive() leaves
    proto.on_body(b"next")
    assert proto.cycle.body == b"next" and isinstance(proto.cycle.body, bytes)


def echo_digest_app(think_s: float):
    """An ASGI app answering the SHA-256 of its body and how many parts it came in,
    `think_s` between reads so that parts pile up between them."""

    async def app(scope, receive, send):
        if scope["type"] != "http":
            return
        digest, parts, kinds = hashlib.sha256(), 0, set()
        while True:
            message = await receive()
            kinds.add(type(message["body"]).__name__)
            digest.update(message["body"])
            parts += 1
            if not message.get("more_body"):
                break
            await asyncio.sleep(think_s)
        body = f"{digest.hexdigest()} {parts} {','.join(sorted(kinds))}".encode()
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": body})

    return app


@pytest.mark.parametrize("loop", ["asyncio", "uvloop"])
@pytest.mark.parametrize("protocol", ["httptools", "h11"])
def test_a_large_body_arrives_whole_and_in_order(protocol, loop):
    pytest.importorskip(loop)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    config = uvicorn.Config(
        echo_digest_app(0.002),
        host="127.0.0.1",
        port=port,
        http=protocol_class(10.0, protocol),
        loop=loop,
        log_level="warning",
        lifespan="off",
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 30
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.02)
        body = hashlib.shake_256(b"gabortex").digest(3 << 20)
        pieces = [body[k : k + 8192] for k in range(0, len(body), 8192)]
        with httpx.Client(timeout=60) as client:
            r = client.post(
                f"http://127.0.0.1:{port}/",
                content=pieces,
                headers={"content-length": str(len(body))},
            )
        digest, parts, kinds = r.text.split()
        assert r.status_code == 200
        assert digest == hashlib.sha256(body).hexdigest()
        assert kinds == "bytes" and int(parts) >= 2
    finally:
        server.should_exit = True
        thread.join(30)

"""Issue item 8: slow clients. An idle connection, headers sent a byte at a time and a
trickling body are answered 408 and closed within their deadlines; connections beyond
the cap are answered 503; /healthz keeps answering meanwhile."""

from __future__ import annotations

import json
import socket
import threading
import time

import httpx
import pytest
from hostile_helpers import KEY_A, Probe, record
from server_process import Server, post_while_sending

HEADER_S = 2.0
BODY_IDLE_S = 1.0


@pytest.fixture(scope="module", params=["httptools", "h11"])
def slow_server(request):
    """A server on each of uvicorn's protocols: the deadlines and the cap are theirs."""
    srv = Server(
        {
            "GABORTEX_HTTP_PROTOCOL": request.param,
            "GABORTEX_API_KEYS": KEY_A,
            "GABORTEX_HEADER_TIMEOUT_S": str(HEADER_S),
            "GABORTEX_BODY_IDLE_TIMEOUT_S": str(BODY_IDLE_S),
            "GABORTEX_MIN_BODY_RATE": "1024",
            "GABORTEX_MAX_CONNECTIONS": "24",
            "GABORTEX_KEY_QUEUE_SLOTS": "16",  # the one key may hold the whole queue here
        }
    )
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def connect(srv: Server) -> socket.socket:
    host, port = srv.url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)))
    sock.settimeout(30)
    return sock


def read_until_closed(sock: socket.socket) -> bytes:
    """What the server sent before closing. A client still sending when the server closes
    may get a reset instead of the buffered answer (TCP): then b""."""
    data = b""
    try:
        while chunk := sock.recv(65536):
            data += chunk
    except ConnectionResetError:
        return data
    return data


def drip(sock: socket.socket, data: bytes, every_s: float, stop: threading.Event) -> None:
    for k in range(len(data)):
        if stop.is_set():
            return
        try:
            sock.sendall(data[k : k + 1])
        except OSError:
            return  # the server closed the connection
        stop.wait(every_s)


def status_and_body(raw: bytes) -> tuple[int, dict]:
    head, _, body = raw.partition(b"\r\n\r\n")
    return int(head.split()[1]), json.loads(body)


def test_an_idle_connection_gets_408_and_is_closed(slow_server):
    with Probe(slow_server, "item 8: 10 idle connections") as probe:
        socks = [connect(slow_server) for _ in range(10)]
        t0 = time.perf_counter()
        answers = [read_until_closed(s) for s in socks]
        closed_after = time.perf_counter() - t0
        for s in socks:
            s.close()
    record("item 8: idle connections", "closed after", f"{closed_after:.2f} s")
    for raw in answers:
        status, body = status_and_body(raw)
        assert status == 408 and body["status"] == 408
    assert closed_after < HEADER_S + 2.0
    assert probe.health_failures == 0


def test_headers_a_byte_at_a_time_get_408(slow_server):
    request = b"GET /v1/info HTTP/1.1\r\nhost: localhost\r\nauthorization: Bearer " + KEY_A.encode()
    request += b"\r\n\r\n"
    stop = threading.Event()
    with Probe(slow_server, "item 8: 10 slow-header connections") as probe:
        socks = [connect(slow_server) for _ in range(10)]
        threads = [
            threading.Thread(target=drip, args=(s, request, 0.2, stop), daemon=True) for s in socks
        ]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        answers = [read_until_closed(s) for s in socks]
        closed_after = time.perf_counter() - t0
        stop.set()
        for s in socks:
            s.close()
    record("item 8: slow headers", "closed after", f"{closed_after:.2f} s")
    assert any(answers)
    for raw in filter(None, answers):  # a reset (b"") is a close too
        assert status_and_body(raw)[0] == 408
    assert closed_after < HEADER_S + 2.0
    assert probe.health_failures == 0


def test_a_trickling_body_gets_408_naming_the_body(slow_server):
    body = json.dumps({"points": [[0.1, 0.2, 0.3]] * 200}).encode()
    head = (
        "POST /v1/noise/points HTTP/1.1\r\nhost: localhost\r\n"
        "content-type: application/json\r\n"
        f"authorization: Bearer {KEY_A}\r\ncontent-length: {len(body)}\r\n\r\n"
    ).encode()
    stop = threading.Event()
    with Probe(slow_server, "item 8: slow bodies (1 byte / 0.2 s) and stalled ones") as probe:
        trickling = [connect(slow_server) for _ in range(4)]
        stalled = [connect(slow_server) for _ in range(4)]  # 8 POSTs: the per-key limit
        for s in trickling + stalled:
            s.sendall(head + body[:10])
        threads = [
            threading.Thread(target=drip, args=(s, body[10:], 0.2, stop), daemon=True)
            for s in trickling
        ]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        answers = [read_until_closed(s) for s in trickling + stalled]
        closed_after = time.perf_counter() - t0
        stop.set()
        for s in trickling + stalled:
            s.close()
    record("item 8: slow bodies", "closed after", f"{closed_after:.2f} s")
    assert any(answers)
    for raw in filter(None, answers):
        status, problem = status_and_body(raw)
        assert status == 408 and problem["errors"][0]["field"] == "body"
    assert closed_after < 3 * BODY_IDLE_S + 2.0
    assert probe.health_failures == 0


def test_connections_beyond_the_cap_are_refused(slow_server):
    socks = [connect(slow_server) for _ in range(24)]
    try:
        time.sleep(0.2)  # the server has accepted them
        with httpx.Client(base_url=slow_server.url, timeout=30) as c:
            t0 = time.perf_counter()
            r = c.get("/healthz")
            record("item 8: 24 connections held", "503 after", f"{time.perf_counter() - t0:.3f} s")
            v1 = c.get("/v1/info", headers={"authorization": f"Bearer {KEY_A}"})
        for answer in (r, v1):
            assert answer.status_code == 503
            assert answer.headers["content-type"].startswith("application/problem+json")
            assert answer.headers["retry-after"] == "1"
            body = answer.json()
            assert body["status"] == 503 and "24" in body["detail"]
            assert body["errors"][0]["field"] == "connections"
    finally:
        for s in socks:
            s.close()
    deadline = time.monotonic() + 10
    with httpx.Client(base_url=slow_server.url, timeout=30) as c:
        while (r := c.get("/healthz")).status_code != 200 and time.monotonic() < deadline:
            time.sleep(0.05)  # the server sees the closed sockets
        assert r.status_code == 200


def test_a_body_refused_for_its_key_is_answered_401_while_still_being_sent(slow_server):
    """A 4 MB upload without a key: the 401 comes from the headers, long before the body
    has been sent; the client still writing (its connection to close after the answer) gets
    the 401, not a reset. The key check answers outside the body middlewares, so this holds
    only if the refused body is drained outside it too."""
    body = bytes(4 * 1024 * 1024)
    headers = {
        "content-type": "application/octet-stream",
        "content-length": str(len(body)),
        "connection": "close",
    }
    status, fields, problem = post_while_sending(slow_server.url, "/v1/render", headers, body)
    assert status == 401
    assert fields["content-type"].startswith("application/problem+json")
    assert problem["status"] == 401

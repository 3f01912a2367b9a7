"""A real `gabortex-server` process on a free port, spoken to over a socket."""

from __future__ import annotations

import contextlib
import io
import json
import os
import pathlib
import socket
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest
from server_process import chunked, post_while_sending
from svc_helpers import from_npy, npy, rng_points

from warp_kernels import GaborNoise

ROOT = pathlib.Path(__file__).resolve().parents[2]
NOISE = {"frequency": 5.0, "impulses": 8.0, "seed": 11}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serving(protocol: str):
    """The console script under uvicorn; its log is drained by a thread (no polling)."""
    port = free_port()
    env = {
        **os.environ,
        "GABORTEX_HTTP_PROTOCOL": protocol,
        "GABORTEX_DEVICE": "cpu",
        "GABORTEX_QUEUE_DEPTH": "2",
        "GABORTEX_MAX_BODY_BYTES": str(2 * 1024 * 1024),
        "WARP_CACHE_PATH": os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warp_cache")),
    }
    script = pathlib.Path(sys.executable).with_name("gabortex-server")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "service"]
    proc = subprocess.Popen(
        [*cmd, "--host", "127.0.0.1", "--port", str(port)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    started = threading.Event()
    log: list[str] = []

    def drain():
        for line in proc.stdout:
            log.append(line)
            if "Uvicorn running on" in line:
                started.set()
        started.set()  # the process ended

    threading.Thread(target=drain, daemon=True).start()
    assert started.wait(120), "".join(log)
    assert proc.poll() is None, "".join(log)
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=120) as client:
        yield client, proc, log
    proc.terminate()
    # uvicorn shuts down gracefully, then re-raises SIGTERM for its exit status
    assert proc.wait(30) in (0, -15), "".join(log[-20:])
    assert any("Application shutdown complete" in line for line in log), "".join(log[-20:])


@pytest.fixture(scope="module")
def server():
    """The server as it starts by default (httptools)."""
    with serving("httptools") as s:
        yield s


@pytest.fixture(scope="module")
def h11_server():
    with serving("h11") as s:
        yield s


@pytest.fixture(params=["server", "h11_server"], ids=["httptools", "h11"])
def each_protocol(request):
    """For the tests of connection behaviour, which the protocol classes carry."""
    return request.getfixturevalue(request.param)


def test_values_over_the_socket(server):
    client, _, _ = server
    p = rng_points(500, seed=3)
    r = client.post("/v1/noise/points", json={"noise": NOISE, "points": p.tolist()})
    assert r.status_code == 200, r.text
    want = GaborNoise(**NOISE).evaluate(p, device="cpu")
    np.testing.assert_array_equal(np.float32(r.json()["values"]), want)
    assert client.get("/readyz").json()["status"] == "ready"
    r = client.post(
        "/v1/noise/points",
        data={"params": json.dumps({"noise": NOISE})},
        files={"points": ("p.npy", npy(p))},
        headers={"accept": "application/x-npy"},
    )
    np.testing.assert_array_equal(from_npy(r.content), want)
    assert "swagger" in client.get("/docs").text.lower()


def test_burst_is_correct_or_429_and_the_server_stays_healthy(server):
    client, proc, _ = server
    p = rng_points(3000, seed=4)
    j = np.tile(0.02 * np.eye(3)[:, :2], (len(p), 1, 1))
    want = GaborNoise(**NOISE).evaluate(p, footprint=j, device="cpu")
    body = {"params": json.dumps({"noise": NOISE})}
    files = {"points": npy(p), "footprint": npy(j)}

    def one(_):
        r = client.post(
            "/v1/noise/points",
            data=body,
            files={k: (k + ".npy", v) for k, v in files.items()},
            headers={"accept": "application/x-npy"},
        )
        return r.status_code, r.headers, r.content

    with ThreadPoolExecutor(12) as pool:
        results = list(pool.map(one, range(12)))
    codes = [c for c, _, _ in results]
    assert set(codes) <= {200, 429}, codes
    assert codes.count(200) >= 1
    for code, headers, content in results:
        if code == 200:
            np.testing.assert_array_equal(np.load(io.BytesIO(content)), want)
        else:
            assert headers["content-type"].startswith("application/problem+json")
            assert int(headers["retry-after"]) >= 1
            assert json.loads(content)["status"] == 429
    assert client.get("/healthz").json() == {"status": "ok"}
    metrics = client.get("/metrics").text
    assert 'gabortex_requests_total{method="POST",route="/v1/noise/points",status="200"}' in (
        metrics
    )
    assert "gabortex_queue_depth 0.0" in metrics
    assert proc.poll() is None


def test_oversized_body_is_413_and_serving_continues(server):
    client, _, _ = server
    big = npy(np.zeros((100_000, 3)))  # 2.4 MB > 2 MiB
    r = client.post("/v1/noise/points", files={"points": ("p.npy", big)})
    assert r.status_code == 413
    assert r.json()["errors"][0]["field"] == "body"
    r = client.post("/v1/noise/points", json={"points": [[0.1, 0.2, 0.3]]})
    assert r.status_code == 200
    want = GaborNoise().evaluate(np.array([[0.1, 0.2, 0.3]]), device="cpu")
    assert np.float32(r.json()["values"][0]) == want[0]


@pytest.mark.parametrize("framing", ["content-length", "chunked"])
def test_a_refused_body_still_being_sent_gets_its_413_not_a_reset(each_protocol, framing):
    """The 413 comes from the headers (Content-Length) or from the first MiB past the
    limit (chunked), while the client has megabytes left to send and its connection is to
    close after the answer (a replica shutting down closes them too): the server reads and
    drops the rest before answering and closing. Answering at once made the kernel reset
    the connection under the client's writes, and nginx in front turned that into a 502."""
    client, _, _ = each_protocol
    text = json.dumps({"points": [[0.5, 0.5, 0.5]] * 300_000}).encode()  # 4.5 MB > 2 MiB
    headers = {"content-type": "application/json", "connection": "close"}
    if framing == "content-length":
        body, headers["content-length"] = text, str(len(text))
    else:
        body, headers["transfer-encoding"] = chunked(text), "chunked"
    status, _, problem = post_while_sending(str(client.base_url), "/v1/noise/points", headers, body)
    assert status == 413
    assert problem["errors"][0]["field"] == "body"
    assert client.get("/readyz").status_code == 200


def exchange(client: httpx.Client, data: bytes, then: bytes = b"") -> bytes:
    """Send `data` on a raw connection (then `then` after the first answer) and read what
    the server sends until it closes."""
    with socket.create_connection((client.base_url.host, client.base_url.port), 30) as sock:
        sock.sendall(data)
        if then:
            first = sock.recv(65536)
            sock.sendall(then)
        else:
            first = b""
        raw = first
        while chunk := sock.recv(65536):
            raw += chunk
    return raw


@pytest.mark.parametrize(
    "request_bytes",
    [b"GARBAGE\r\n\r\n", b"GET /healthz HTTP/1.1\r\nhost: localhost\r\nno colon here\r\n\r\n"],
    ids=["request-line", "header-line"],
)
def test_a_malformed_request_is_400_and_closed_not_500(each_protocol, request_bytes):
    client, proc, _ = each_protocol
    raw = exchange(client, request_bytes)
    assert raw.startswith(b"HTTP/1.1 400 ")
    assert client.get("/healthz").status_code == 200
    assert proc.poll() is None


def test_pipelined_requests_are_answered_in_order(each_protocol):
    client, _, _ = each_protocol
    raw = exchange(
        client,
        b"GET /healthz HTTP/1.1\r\nhost: localhost\r\n\r\n"
        b"GET /nowhere HTTP/1.1\r\nhost: localhost\r\nconnection: close\r\n\r\n",
    )
    assert raw.count(b"HTTP/1.1 ") == 2
    assert raw.index(b"HTTP/1.1 200 ") < raw.index(b"HTTP/1.1 404 ")


def test_expect_100_continue_gets_its_continue_then_the_answer(each_protocol):
    client, _, _ = each_protocol
    body = json.dumps({"points": [[0.1, 0.2, 0.3]]}).encode()
    head = (
        "POST /v1/noise/points HTTP/1.1\r\nhost: localhost\r\n"
        "content-type: application/json\r\n"
        f"content-length: {len(body)}\r\nexpect: 100-continue\r\nconnection: close\r\n\r\n"
    ).encode()
    raw = exchange(client, head, then=body)
    assert raw.startswith(b"HTTP/1.1 100 Continue\r\n\r\n")
    answer = raw.removeprefix(b"HTTP/1.1 100 Continue\r\n\r\n")
    assert answer.startswith(b"HTTP/1.1 200 ")
    want = GaborNoise().evaluate(np.array([[0.1, 0.2, 0.3]]), device="cpu")
    assert np.float32(json.loads(answer.split(b"\r\n\r\n", 1)[1])["values"][0]) == want[0]


def test_the_protocol_setting_picks_the_class():
    from uvicorn.protocols.http.h11_impl import H11Protocol
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

    from service.edge.connections import protocol_class

    assert issubclass(protocol_class(1.5, "h11"), H11Protocol)
    chosen = protocol_class(1.5)  # httptools is a dependency: 'auto' picks it
    assert issubclass(chosen, HttpToolsProtocol) and chosen.header_timeout_s == 1.5
    assert issubclass(protocol_class(1.5, "httptools"), HttpToolsProtocol)
    with pytest.raises(ValueError, match="h2"):
        protocol_class(1.5, "h2")

"""Issue 24 item 5: an open server (no keys, as `make serve` runs) and the web pages its
user's browser opens. A cross-site POST (a multipart form from any page) is a 403 naming
`origin`; a browser request without Origin marked cross-site a 403 naming
`sec-fetch-site`; a Host this server does not answer to (DNS rebinding) a 400 naming
`host`; the trailing-slash redirect's Location never echoes the client's Host. The
server's own designer page (same origin) keeps working, and an allowed origin gets CORS."""

from __future__ import annotations

import json
import socket

import httpx
import pytest
from server_process import Server

PROBLEM = "application/problem+json"
POINTS = {"points": [[0.1, 0.2, 0.3]]}


@pytest.fixture(scope="module")
def open_server():
    srv = Server({"GABORTEX_ALLOWED_ORIGINS": "https://app.example.com"})
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def assert_problem(r: httpx.Response, status: int, field: str) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert [e["field"] for e in body["errors"]] == [field], body
    return body


def form_post(c: httpx.Client, headers: dict) -> httpx.Response:
    """What a form with enctype multipart/form-data on another page sends."""
    files = {"points": ("p.npy", b"\x93NUMPY")}
    return c.post("/v1/noise/points", files=files, headers=headers)


def test_a_cross_site_form_post_is_refused_naming_origin(open_server):
    with httpx.Client(base_url=open_server.url, timeout=60) as c:
        headers = {"origin": "https://evil.example", "sec-fetch-site": "cross-site"}
        body = assert_problem(form_post(c, headers), 403, "origin")
        assert "evil.example" in body["detail"]
        # a page on another port of the same machine is another origin too
        local = {"origin": "http://127.0.0.1:1", "sec-fetch-site": "same-site"}
        assert_problem(c.post("/v1/noise/points", json=POINTS, headers=local), 403, "origin")
        assert_problem(
            c.post("/v1/noise/points", json=POINTS, headers={"origin": "null"}), 403, "origin"
        )


def test_a_cross_site_request_without_origin_is_refused_naming_sec_fetch_site(open_server):
    with httpx.Client(base_url=open_server.url, timeout=60) as c:
        img = {"sec-fetch-site": "cross-site", "sec-fetch-mode": "no-cors"}
        assert_problem(c.get("/v1/info", headers=img), 403, "sec-fetch-site")
        # a link from another site to the documentation is a navigation: served
        link = {"sec-fetch-site": "cross-site", "sec-fetch-mode": "navigate"}
        assert c.get("/docs", headers=link).status_code == 200


def test_the_designer_page_and_clients_without_browsers_are_served(open_server):
    own = open_server.url  # http://127.0.0.1:<port>
    with httpx.Client(base_url=own, timeout=60) as c:
        page = {"origin": own, "sec-fetch-site": "same-origin", "sec-fetch-mode": "cors"}
        assert c.get("/ui/", headers={"sec-fetch-site": "none"}).status_code == 200
        r = c.post("/v1/noise/points", json=POINTS, headers=page)
        assert r.status_code == 200, r.text
        assert len(r.json()["values"]) == 1
        assert c.post("/v1/noise/points", json=POINTS).status_code == 200  # curl, the client


def test_an_allowed_origin_gets_cors(open_server):
    app = "https://app.example.com"
    with httpx.Client(base_url=open_server.url, timeout=60) as c:
        pre = c.options(
            "/v1/noise/points",
            headers={
                "origin": app,
                "access-control-request-method": "POST",
                "access-control-request-headers": "content-type",
            },
        )
        assert pre.status_code == 200, pre.text
        assert pre.headers["access-control-allow-origin"] == app
        r = c.post("/v1/noise/points", json=POINTS, headers={"origin": app})
        assert r.status_code == 200
        assert r.headers["access-control-allow-origin"] == app
        assert "server-timing" in r.headers["access-control-expose-headers"].lower()


def raw_get(url: str, path: str, host: str) -> tuple[int, dict[str, str], bytes]:
    where = httpx.URL(url)
    with socket.create_connection((where.host, where.port), timeout=30) as sock:
        sock.sendall(f"GET {path} HTTP/1.1\r\nhost: {host}\r\nconnection: close\r\n\r\n".encode())
        raw = b""
        while chunk := sock.recv(65536):
            raw += chunk
    head, _, body = raw.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    fields = {k.lower(): v for k, v in (line.split(": ", 1) for line in lines[1:])}
    return int(lines[0].split()[1]), fields, body


def test_a_host_this_server_does_not_answer_to_is_refused_naming_host(open_server):
    status, headers, body = raw_get(open_server.url, "/v1/info", "rebound.evil.example:8000")
    assert status == 400
    assert headers["content-type"].startswith(PROBLEM)
    assert [e["field"] for e in json.loads(body)["errors"]] == ["host"]
    for host in ("localhost:1", "127.0.0.1", "[::1]:8000", "app.localhost"):
        assert raw_get(open_server.url, "/v1/info", host)[0] == 200, host


def test_the_trailing_slash_redirect_never_echoes_the_host(open_server):
    status, headers, _ = raw_get(open_server.url, "/v1/info/", "localhost:9")
    assert status == 307
    assert headers["location"] == "/v1/info"
    status, headers, _ = raw_get(open_server.url, "/v1/info/?a=1", "evil.example")
    assert status == 400 and "location" not in headers

"""Issue item 1: API keys. Every /v1 route needs a key, jobs belong to their key, health
stays open, /metrics needs its own key, and one key cannot hold more than its share."""

from __future__ import annotations

import json
import time

import httpx
import pytest
import trimesh
from gabortex_client import AuthenticationError, Client, _cli
from hostile_helpers import KEY_A, KEY_B, METRICS_KEY, Probe, auth, record, slow_body
from server_process import Server

PROBLEM = "application/problem+json"
ROUTES = [
    ("GET", "/v1/info"),
    ("POST", "/v1/noise/points"),
    ("POST", "/v1/noise/mesh"),
    ("POST", "/v1/texture"),
    ("POST", "/v1/spectrum"),
    ("POST", "/v1/render"),
    ("POST", "/v1/bake"),
    ("GET", "/v1/jobs/abc"),
    ("GET", "/v1/jobs/abc/result"),
    ("GET", "/v1/jobs/abc/events"),
    ("DELETE", "/v1/jobs/abc"),
]
BAD = [
    {},
    {"authorization": "Bearer"},
    {"authorization": "Bearer not-a-key"},
    {"authorization": f"Basic {KEY_A}"},
    {"authorization": f"Bearer {KEY_A}x"},
    {"authorization": f"Bearer {KEY_A[:-1]}"},
]


def assert_401(r: httpx.Response) -> None:
    assert r.status_code == 401, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    assert r.headers["www-authenticate"].startswith("Bearer")
    body = r.json()
    assert body["status"] == 401 and body["title"] == "Unauthorized"
    assert [e["field"] for e in body["errors"]] == ["authorization"]


@pytest.mark.parametrize("method,path", ROUTES)
def test_every_v1_route_refuses_a_missing_or_wrong_key(server, method, path):
    with httpx.Client(base_url=server.url, timeout=30) as c:
        for headers in BAD:
            assert_401(c.request(method, path, headers=headers, content=b"{}"))


def test_health_ready_and_docs_are_open_metrics_needs_its_key(server, a):
    with httpx.Client(base_url=server.url, timeout=30) as c:
        assert c.get("/healthz").json() == {"status": "ok"}
        assert c.get("/readyz").json()["status"] == "ready"
        assert c.get("/openapi.json").status_code == 200
        assert_401(c.get("/metrics"))
        assert_401(c.get("/metrics", headers=a))  # an API key is not the metrics key
        r = c.get("/metrics", headers=auth(METRICS_KEY))
        assert r.status_code == 200 and "gabortex_requests" in r.text
        # 401s are counted, under their route
        assert 'status="401"' in r.text
        info = c.get("/v1/info", headers=a).json()
        assert info["auth"] == "keys" and info["limits"]["key_concurrency"] == 2


def test_jobs_belong_to_the_key_that_made_them(server, a, b):
    mesh = trimesh.creation.icosphere(1).export(file_type="ply")
    params = {"camera": {"width": 32, "height": 32}, "async": True}
    with httpx.Client(base_url=server.url, timeout=60) as c:
        r = c.post(
            "/v1/render",
            headers=a,
            files={"mesh": ("ball.ply", mesh)},
            data={"params": json.dumps(params)},
        )
        assert r.status_code == 202, r.text
        job = r.json()["id"]
        for method, path in (
            ("GET", f"/v1/jobs/{job}"),
            ("GET", f"/v1/jobs/{job}/result"),
            ("GET", f"/v1/jobs/{job}/events"),
            ("DELETE", f"/v1/jobs/{job}"),
        ):
            r = c.request(method, path, headers=b)
            assert r.status_code == 404, (path, r.text)
            assert r.json()["errors"][0]["field"] == "id"
        # still there for its owner, and its result is theirs
        assert c.get(f"/v1/jobs/{job}", headers=a).json()["id"] == job
        with c.stream("GET", f"/v1/jobs/{job}/events", headers=a) as events:
            assert any(line.startswith("event: done") for line in events.iter_lines())
        r = c.get(f"/v1/jobs/{job}/result", headers=a)
        assert r.status_code == 200 and r.content.startswith(b"\x89PNG")


def test_one_key_holds_at_most_its_share_of_requests(server, a, b):
    """With 2 requests of key A in flight (bodies still arriving), a third of A's is a 429
    with Retry-After; key B is served; once A's requests end, A is served again."""
    body = json.dumps({"points": [[0.0, 0.0, 0.0]]}).encode()
    headers = {**a, "content-type": "application/json"}
    with httpx.Client(base_url=server.url, timeout=30) as c:
        with slow_body(server.url, "/v1/noise/points", headers, body[:5], len(body)):
            with slow_body(server.url, "/v1/noise/points", headers, body[:5], len(body)):
                deadline = time.monotonic() + 10
                while True:  # the two held requests reach the app asynchronously
                    r = c.post("/v1/noise/points", headers=a, json={"points": [[0, 0, 0]]})
                    if r.status_code == 429 or time.monotonic() > deadline:
                        break
                    time.sleep(0.05)
                assert r.status_code == 429, r.text
                assert int(r.headers["retry-after"]) >= 1
                assert r.headers["content-type"].startswith(PROBLEM)
                ok = c.post("/v1/noise/points", headers=b, json={"points": [[0, 0, 0]]})
                assert ok.status_code == 200, ok.text
        deadline = time.monotonic() + 10
        while True:  # the server notices the closed connections
            r = c.post("/v1/noise/points", headers=a, json={"points": [[0, 0, 0]]})
            if r.status_code == 200 or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert r.status_code == 200, r.text


def test_a_burst_of_wrong_keys_is_refused_and_health_keeps_answering(server):
    """300 requests with wrong keys: every one a 401; figures: RSS, /healthz latency."""
    with Probe(server, "item 1: 300 wrong-key requests") as probe:
        with httpx.Client(base_url=server.url, timeout=30) as c:
            for k in range(300):
                r = c.post(
                    "/v1/noise/points",
                    headers={"authorization": f"Bearer wrong-{k:04d}"},
                    json={"points": [[0, 0, 0]]},
                )
                assert r.status_code == 401
    assert probe.health_failures == 0


def test_client_and_cli_take_the_key_from_the_environment_or_the_option(
    server, monkeypatch, capsys
):
    monkeypatch.delenv("GABORTEX_API_KEY", raising=False)
    with Client(server.url, retries=1) as gt, pytest.raises(AuthenticationError) as err:
        gt.info()
    assert err.value.status == 401 and err.value.field == "authorization"
    with Client(server.url, api_key=KEY_A) as gt:
        assert gt.info()["auth"] == "keys"
    monkeypatch.setenv("GABORTEX_API_KEY", KEY_A)
    with Client(server.url) as gt:
        assert gt.info()["auth"] == "keys"
    assert _cli.main(["--url", server.url, "info"]) == 0
    monkeypatch.delenv("GABORTEX_API_KEY")
    assert _cli.main(["--url", server.url, "info"]) == 3  # a client error
    capsys.readouterr()
    assert _cli.main(["--url", server.url, "--api-key", KEY_A, "info"]) == 0
    assert '"auth"' in capsys.readouterr().out


@pytest.fixture(scope="module")
def rate_server():
    srv = Server({"GABORTEX_API_KEYS": f"{KEY_A},{KEY_B}", "GABORTEX_KEY_RATE": "30/minute"})
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def test_one_key_sends_at_most_its_rate(rate_server, a, b):
    """30/minute per key: a burst of 30 is served, then 429 with Retry-After from the
    bucket (a token every 2 s), while key B is served; after Retry-After, A is served once
    and refused again with Retry-After 2 (its bucket empty again)."""
    with Probe(rate_server, "item 1: key rate 30/minute, a burst of key A") as probe:
        with httpx.Client(base_url=rate_server.url, timeout=30) as c:
            served = 0
            while (r := c.get("/v1/info", headers=a)).status_code == 200 and served < 60:
                served += 1
            assert r.status_code == 429, r.text
            assert 30 <= served <= 40  # the burst, plus what refilled meanwhile (1 per 2 s)
            assert r.headers["content-type"].startswith(PROBLEM)
            body = r.json()
            assert body["status"] == 429 and "30 requests per 60 s" in body["detail"]
            wait = int(r.headers["retry-after"])
            assert 1 <= wait <= 2
            assert c.get("/v1/info", headers=b).status_code == 200  # a bucket per key
            time.sleep(wait)
            assert c.get("/v1/info", headers=a).status_code == 200
            r = c.get("/v1/info", headers=a)
            assert r.status_code == 429 and r.headers["retry-after"] == "2"
            # POSTs count too, and are refused before their body is read
            r = c.post("/v1/noise/points", headers=a, json={"points": [[0, 0, 0]]})
            assert r.status_code == 429
            info = c.get("/v1/info", headers=b).json()
            assert info["limits"]["key_rate"] == "30/minute"
    record("item 1: key rate 30/minute", "requests served before the first 429", str(served))
    assert probe.health_failures == 0

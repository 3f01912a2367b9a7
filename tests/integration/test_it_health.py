"""Health, readiness, information, metrics, the OpenAPI document and unknown routes."""

from __future__ import annotations

import os
import re

import httpx
import pytest
from it_helpers import NOISE, assert_problem, rng_points

BEHIND_LB = os.environ.get("GABORTEX_BEHIND_LB") == "1"


def test_health_and_ready(client):
    r = client.get("/healthz")
    assert r.status_code == 200 and r.json() == {"status": "ok"}
    r = client.get("/readyz")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "ready"
    assert body["device"] == "cpu" or body["device"].startswith("cuda")


def test_info(info):
    assert re.fullmatch(r"\d+\.\d+\.\d+.*", info["version"])
    assert info["ready"] is True
    assert "gabor" in info["noise_types"]
    assert set(info["modes"]) == {"planar", "solid", "surface"}
    assert {"obj", "ply", "stl", "glb"} <= set(info["mesh_formats"])
    assert {"png", "exr", "tiff"} <= set(info["image_formats"])
    for key in ("max_body_bytes", "max_json_bytes", "max_points", "max_vertices"):
        assert isinstance(info["limits"][key], int) and info["limits"][key] > 0


def test_openapi_operation_ids_are_stable_names(openapi):
    """Operation ids name the methods of generated clients: present and unique."""
    ids = [op["operationId"] for item in openapi["paths"].values() for op in item.values()]
    assert len(ids) == len(set(ids)) and all(ids)


def test_every_documented_operation_is_requested(client, openapi, requested, server):
    """Every operation in the server's OpenAPI document was requested by this suite's tests
    and answered with a success at least once (the `client` fixture records each
    response; this test runs after all the others). A partial run cannot tell."""
    if requested.partial:
        pytest.skip("a partial run of the integration suite: " + "; ".join(requested.partial))
    prefix = httpx.URL(server.url).path.rstrip("/")
    documented = [
        (method, path)
        for path, item in openapi["paths"].items()
        for method in item
        if method in ("get", "post", "put", "patch", "delete", "head")
    ]
    assert len(documented) >= 10, documented
    missing = []
    for method, path in documented:
        segments = [
            "[^/]+" if seg.startswith("{") and seg.endswith("}") else re.escape(seg)
            for seg in path.split("/")
        ]
        pattern = re.compile(re.escape(prefix) + "/".join(segments))
        statuses = set().union(
            *(
                seen
                for (m, p), seen in requested.statuses.items()
                if m == method and pattern.fullmatch(p)
            )
        )
        if not any(200 <= s < 300 for s in statuses):
            missing.append(f"{method.upper()} {path} (answers seen: {sorted(statuses)})")
    assert not missing, f"operations no test requested successfully: {missing}"


@pytest.mark.skipif(BEHIND_LB, reason="behind a load balancer each replica counts its own requests")
def test_metrics_count_requests(client):
    def samples(text: str) -> float:
        total = 0.0
        for line in text.splitlines():
            if line.startswith("gabortex_samples_total{") and 'endpoint="points"' in line:
                total += float(line.rsplit(" ", 1)[1])
        return total

    r = client.get("/metrics")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/plain")
    assert "gabortex_ready 1.0" in r.text
    before = samples(r.text)
    n = 123
    body = {"noise": NOISE, "mode": "solid", "points": rng_points(n).tolist()}
    assert client.post("/v1/noise/points", json=body).status_code == 200
    after = samples(client.get("/metrics").text)
    assert after - before == n


def test_metrics_format(client):
    r = client.get("/metrics")
    assert r.status_code == 200
    names = {line.split()[2] for line in r.text.splitlines() if line.startswith("# TYPE")}
    assert {"gabortex_requests_total", "gabortex_request_seconds", "gabortex_ready"} <= names


def test_unknown_route_and_method_are_problems(client):
    assert_problem(client.get("/v1/nothing-here"), 404)
    assert_problem(client.get("/v1/noise/points"), 405)

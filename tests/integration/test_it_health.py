"""Health, readiness, information, metrics, the OpenAPI document and unknown routes."""

from __future__ import annotations

import os
import re

import pytest
from it_helpers import COVERED, NOISE, assert_problem, rng_points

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


def test_openapi_operations_are_all_covered(openapi):
    """Every operation the server documents has integration tests (it_helpers.COVERED)."""
    documented = {
        (method, path)
        for path, item in openapi["paths"].items()
        for method in item
        if method in ("get", "post", "put", "patch", "delete")
    }
    untested = sorted(documented - COVERED)
    assert not untested, f"endpoints without integration tests: {untested}"
    assert COVERED <= documented, sorted(COVERED - documented)
    # operation ids are stable names for generated clients
    ids = [op["operationId"] for item in openapi["paths"].values() for op in item.values()]
    assert len(ids) == len(set(ids)) and all(ids)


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

"""Health, readiness, metrics, info, OpenAPI; start-up that blocks or fails."""

from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families
from svc_helpers import app_client, assert_problem, rng_points

import service.main
import warp_kernels
from service.config import Settings
from service.problems import Problem
from warp_kernels import GaborNoise


def samples(text: str) -> dict:
    out = {}
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_readyz_is_503_until_kernels_are_warm(monkeypatch):
    release = threading.Event()
    real = service.main.warm_up

    def slow_warm_up(device):
        assert release.wait(60)
        real(device)

    monkeypatch.setattr(service.main, "warm_up", slow_warm_up)
    with app_client() as c:
        r = c.get("/readyz")
        assert_problem(r, 503)
        assert int(r.headers["retry-after"]) >= 1
        assert c.get("/healthz").json() == {"status": "ok"}  # the loop is not blocked
        assert c.get("/v1/info").json()["ready"] is False
        release.set()
        p = rng_points(10)
        r = c.post("/v1/noise/points", json={"points": p.tolist()})  # waits for readiness
        assert r.status_code == 200
        np.testing.assert_array_equal(
            np.float32(r.json()["values"]), GaborNoise().evaluate(p, device="cpu")
        )
        assert c.get("/readyz").json() == {"status": "ready", "device": "cpu"}


def test_failed_start_up_is_reported(monkeypatch):
    release = threading.Event()

    def broken(device):
        assert release.wait(60)
        raise RuntimeError("no compiler")

    monkeypatch.setattr(service.main, "warm_up", broken)
    with app_client() as c:
        # a request already waiting for start-up is answered when it fails, not left hanging
        sched = c.app.state.scheduler
        waiting = c.portal.start_task_soon(sched.submit, lambda cancel: pytest.fail("must not run"))

        async def admitted():  # yields to the loop until the request is in (no timed waits)
            while sched.admitted < 1:
                await asyncio.sleep(0)

        c.portal.call(admitted)
        assert not sched.settled.is_set()
        release.set()
        with pytest.raises(Problem) as err:
            waiting.result(timeout=60)
        assert err.value.status == 503 and "no compiler" in err.value.detail
        r = c.post("/v1/noise/points", json={"points": [[0, 0, 0]]})
        body = assert_problem(r, 503)
        assert "no compiler" in body["detail"]
        assert "no compiler" in assert_problem(c.get("/readyz"), 503)["detail"]
        assert c.get("/healthz").status_code == 200


def test_metrics_count_requests_samples_and_device():
    with app_client() as c:
        for n in (7, 13):
            r = c.post("/v1/noise/points", json={"points": rng_points(n).tolist()})
            assert r.status_code == 200
        r = c.post("/v1/noise/points", json={"points": [[0, 0]]})
        assert r.status_code == 422
        c.post("/v1/texture", json={"width": 4, "height": 3, "noise": {"octaves": 2}})
        text = c.get("/metrics").text
    m = samples(text)
    route = ("route", "/v1/noise/points")
    ok = (("method", "POST"), route, ("status", "200"))
    bad = (("method", "POST"), route, ("status", "422"))
    assert m[("gabortex_requests_total", ok)] == 2
    assert m[("gabortex_requests_total", bad)] == 1
    assert m[("gabortex_samples_total", (("endpoint", "points"),))] == 20
    assert m[("gabortex_samples_total", (("endpoint", "texture"),))] == 24
    assert m[("gabortex_request_seconds_count", (route,))] == 3
    assert m[("gabortex_queue_depth", ())] == 0
    assert m[("gabortex_queue_limit", ())] == 16
    assert m[("gabortex_device_info", (("device", "cpu"),))] == 1
    assert m[("gabortex_ready", ())] == 1


def test_an_answer_the_server_could_not_send_is_not_counted_as_sent():
    """A response start the server refuses (a header value it cannot write): the client
    got nothing, so the request is no 200 in the metrics."""
    import asyncio

    from service.edge.metrics import Metrics, RequestMetrics

    async def app(scope, receive, send):
        await send({"type": "http.response.start", "status": 200, "headers": []})

    async def refusing_send(message):
        raise RuntimeError("Invalid HTTP header value.")  # what uvicorn raises

    metrics = Metrics()
    scope = {"type": "http", "method": "GET", "path": "/x"}
    with pytest.raises(RuntimeError):
        asyncio.run(RequestMetrics(app, metrics)(scope, None, refusing_send))
    counted = {
        s.labels["status"]: s.value
        for s in metrics.requests.collect()[0].samples
        if s.name.endswith("_total")
    }
    assert counted == {"500": 1.0}


def test_info_shows_limits_from_settings_and_environment(monkeypatch):
    monkeypatch.setenv("GABORTEX_MAX_POINTS", "4321")
    monkeypatch.setenv("GABORTEX_QUEUE_DEPTH", "3")
    env = Settings(device="cpu")
    assert env.max_points == 4321 and env.queue_depth == 3
    with app_client(max_points=1234, max_octaves=4) as c:
        info = c.get("/v1/info").json()
        assert info["limits"]["max_points"] == 1234
        assert info["limits"]["max_octaves"] == 4
        assert info["limits"]["chunk_points"] == 262_144  # the CPU's default
        assert info["devices"] == ["cpu"]
        assert info["version"] == "0.1.0"
        assert "gabor" in info["noise_types"]
        assert ("perlin" in info["noise_types"]) == hasattr(warp_kernels, "PerlinNoise")
        r = c.post("/v1/noise/points", json={"noise": {"octaves": 5}, "points": [[0, 0, 0]]})
        assert_problem(r, 422, "noise.octaves")


def test_openapi_docs_and_unknown_routes(client):
    assert "swagger" in client.get("/docs").text.lower()
    spec = client.get("/openapi.json").json()
    ops = {op["operationId"] for path in spec["paths"].values() for op in path.values()}
    assert {
        "evaluate_points",
        "evaluate_mesh",
        "render_texture",
        "analyse_spectrum",
        "get_health",
        "get_ready",
        "get_metrics",
        "get_info",
    } <= ops
    points = spec["paths"]["/v1/noise/points"]["post"]["requestBody"]["content"]
    assert {"application/json", "multipart/form-data"} <= set(points)
    assert "6 sigma" in spec["paths"]["/v1/texture"]["post"]["description"]
    refs = set()

    def walk(node):
        if isinstance(node, dict):
            for k, v in node.items():
                if k == "$ref":
                    refs.add(v)
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(spec)
    names = set(spec["components"]["schemas"])
    assert {"PointsRequest", "NoiseParams", "Transform", "TextureRequest"} <= names
    for ref in refs:  # every reference resolves inside the document
        assert ref.startswith("#/components/schemas/") and ref.rsplit("/", 1)[1] in names, ref
    noise = spec["components"]["schemas"]["NoiseParams"]
    assert noise["additionalProperties"] is False
    assert noise["properties"]["frequency"]["exclusiveMinimum"] == 0
    assert_problem(client.get("/v1/nothing"), 404)
    assert_problem(client.get("/v1/noise/points"), 405)


@pytest.mark.parametrize("bad", ["gpu:7", "cuda:9"])
def test_unknown_device_is_refused(bad):
    with pytest.raises(ValueError, match="device"):
        service.main.choose_device(bad)

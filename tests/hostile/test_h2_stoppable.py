"""Issue item 2: work that cannot be stopped. Requests whose estimated cost exceeds the
budget are refused up front (413 naming the field); timed-out and cancelled requests,
renders and bakes included, free the worker within one second."""

from __future__ import annotations

import io
import json
import time

import httpx
import numpy as np
import pytest
import trimesh
from hostile_helpers import KEY_A, Probe, auth, record, worker_free_after
from server_process import Server

# the cases: a footprint column (54, 0, 0), a period of 0.0027
N_COSTLY = 200_000
FREE_WITHIN_S = 1.0


def npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(arr, dtype=np.float32))
    return buf.getvalue()


def costly_points():
    rng = np.random.default_rng(1)
    points = rng.uniform(-1, 1, (N_COSTLY, 3))
    footprint = np.zeros((N_COSTLY, 3, 2))
    footprint[:, 0, 0] = 54.0
    return {"points": ("p.npy", npy(points)), "footprint": ("f.npy", npy(footprint))}


@pytest.fixture(scope="module")
def tight():
    """A server whose requests time out after 1 s and whose budget never refuses."""
    srv = Server(
        {
            "GABORTEX_API_KEYS": KEY_A,
            "GABORTEX_WORKERS": "1",
            "GABORTEX_REQUEST_TIMEOUT_S": "1",
            "GABORTEX_WORK_BUDGET_S": "1000000",
            "GABORTEX_RENDER_TILE_PIXELS": "1024",
        }
    )
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def test_costly_points_and_textures_are_refused_before_they_start(server, a):
    """Budget 3 s: 200 000 points with a (54, 0, 0) footprint, a 256^2 texture with period
    0.0027: 413 naming the field, answered after a probe, the worker free at once."""
    with Probe(server, "item 2: over-budget points and texture (413)") as probe:
        with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
            t0 = time.perf_counter()
            r = c.post("/v1/noise/points", files=costly_points(), data={"params": "{}"})
            assert r.status_code == 413, r.text
            assert r.json()["errors"][0]["field"] == "points"
            assert "budget" in r.json()["detail"]
            record(
                "item 2: over-budget points", "time to the 413", f"{time.perf_counter() - t0:.2f} s"
            )
            body = {"noise": {"period": 0.0027}, "width": 256, "height": 256, "format": "exr"}
            t0 = time.perf_counter()
            r = c.post("/v1/texture", json=body)
            assert r.status_code == 413, r.text
            assert r.json()["errors"][0]["field"] == "width" and "budget" in r.json()["detail"]
            free = worker_free_after(server.url, a, t0)
            record("item 2: over-budget texture", "time until the worker is free", f"{free:.2f} s")
            # the same parameters at a size within the budget are served
            small = {**body, "width": 16, "height": 16}
            assert c.post("/v1/texture", json=small).status_code == 200
    assert probe.health_failures == 0


def test_a_timed_out_request_frees_the_worker_within_a_second(tight):
    headers = auth(KEY_A)
    with Probe(tight, "item 2: points past the 1 s time limit") as probe:
        with httpx.Client(base_url=tight.url, timeout=120, headers=headers) as c:
            r = c.post("/v1/noise/points", files=costly_points(), data={"params": "{}"})
            assert r.status_code == 503, r.text
            assert "time limit" in r.json()["detail"]
            t0 = time.perf_counter()
            free = worker_free_after(tight.url, headers, t0)
    record(
        "item 2: points past the 1 s time limit", "time until the worker is free", f"{free:.2f} s"
    )
    assert free < FREE_WITHIN_S
    assert probe.health_failures == 0


def _job(c: httpx.Client, route: str, params: dict) -> str:
    mesh = trimesh.creation.icosphere(3).export(file_type="ply")
    r = c.post(
        route,
        files={"mesh": ("ball.ply", mesh)},
        data={"params": json.dumps({**params, "async": True})},
    )
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _wait_running(c: httpx.Client, job: str, settle_s: float = 0.5) -> None:
    deadline = time.monotonic() + 60
    while c.get(f"/v1/jobs/{job}").json()["state"] != "running":
        assert time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(settle_s)  # well into its noise evaluation


@pytest.mark.parametrize(
    "route,params",
    [
        ("/v1/bake", {"resolution": 2048, "noise": {"octaves": 4}}),
        ("/v1/render", {"camera": {"width": 512, "height": 512}, "spp": 16}),
    ],
    ids=["bake", "render"],
)
def test_a_cancelled_job_frees_the_worker_within_a_second(tight, route, params):
    headers = auth(KEY_A)
    case = f"item 2: cancelled {route.rsplit('/', 1)[1]} job"
    with Probe(tight, case) as probe:
        with httpx.Client(base_url=tight.url, timeout=120, headers=headers) as c:
            job = _job(c, route, params)
            # wherever the cancel lands (a bake's xatlas child, its stages or its noise
            # chunks, a render's tile passes), the worker must be free within the second
            _wait_running(c, job, 0.5)
            t0 = time.perf_counter()
            r = c.delete(f"/v1/jobs/{job}")
            assert r.status_code == 200 and r.json()["state"] == "cancelled"
            free = worker_free_after(tight.url, headers, t0)
            assert c.get(f"/v1/jobs/{job}").status_code == 404
    record(case, "time until the worker is free", f"{free:.2f} s")
    assert free < FREE_WITHIN_S
    assert probe.health_failures == 0

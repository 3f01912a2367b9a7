"""Issue item 2, renders, bakes and spectra: a request whose estimated cost (pixels x spp,
texels, grid points, each times the measured cost of its noise) exceeds the budget is
refused up front, 413 naming the field; it starts no job and leaves the worker free."""

from __future__ import annotations

import json
import time

import httpx
import pytest
import trimesh
from hostile_helpers import KEY_A, Probe, auth, record, worker_free_after
from server_process import Server

BUDGET_S = 2.0
JOB_TIMEOUT_S = 4.0
# many octaves of many impulses: microseconds per filtered evaluation on the CPU
COSTLY = {"type": "gabor", "octaves": 8, "impulses": 64, "frequency": 4.0}


@pytest.fixture(scope="module")
def budgeted():
    srv = Server(
        {
            "GABORTEX_API_KEYS": KEY_A,
            "GABORTEX_WORK_BUDGET_S": str(BUDGET_S),
            "GABORTEX_JOB_TIMEOUT_S": str(JOB_TIMEOUT_S),
        }
    )
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def mesh_post(c: httpx.Client, route: str, params: dict) -> httpx.Response:
    mesh = trimesh.creation.icosphere(3).export(file_type="ply")
    return c.post(route, files={"mesh": ("ball.ply", mesh)}, data={"params": json.dumps(params)})


CASES = [
    # (case, route, params, the field named)
    (
        "render 512 x 512 x 64 spp",
        "/v1/render",
        {"camera": {"width": 512, "height": 512}, "spp": 64, "noise": COSTLY},
        "spp",
    ),
    (
        "render 2048 x 2048 x 1 spp",
        "/v1/render",
        {"camera": {"width": 2048, "height": 2048}, "noise": COSTLY},
        "camera.width",
    ),
    ("bake 4096^2 texels", "/v1/bake", {"resolution": 4096, "noise": COSTLY}, "resolution"),
]


@pytest.mark.parametrize("case,route,params,field", CASES, ids=[c[0] for c in CASES])
def test_a_costly_render_or_bake_is_refused_before_it_starts(budgeted, case, route, params, field):
    a = auth(KEY_A)
    with Probe(budgeted, f"item 2: {case}") as probe:
        with httpx.Client(base_url=budgeted.url, timeout=120, headers=a) as c:
            t0 = time.perf_counter()
            r = mesh_post(c, route, params)
            answered = time.perf_counter() - t0
            assert r.status_code == 413, r.text  # not 202: no job was started
            body = r.json()
            assert body["errors"][0]["field"] == field
            assert "budget" in body["detail"] and body["type"].endswith("too-costly")
            free = worker_free_after(budgeted.url, a, t0 + answered)
    record(f"item 2: {case}", "refused after", f"{answered:.2f} s")
    record(f"item 2: {case}", "worker free after the 413", f"{free:.2f} s")
    assert answered < BUDGET_S + 10  # the probe, not the work
    assert probe.health_failures == 0


def test_cheap_renders_and_bakes_of_the_same_noise_are_served(budgeted):
    with httpx.Client(base_url=budgeted.url, timeout=120, headers=auth(KEY_A)) as c:
        r = mesh_post(c, "/v1/render", {"camera": {"width": 32, "height": 32}, "noise": COSTLY})
        assert r.status_code == 200 and r.content.startswith(b"\x89PNG")
        r = mesh_post(c, "/v1/bake", {"resolution": 32, "noise": COSTLY})
        assert r.status_code == 200 and r.content.startswith(b"\x89PNG")


def test_a_costly_spectrum_is_refused_before_it_is_computed(budgeted):
    """A 256 x 256 solid grid of 8 octaves (about 10 ms per grid point on the CPU): 413
    naming size, after a probe of a few points; a 5 x 5 grid of the same noise is served."""
    noise = {"frequency": 4.0, "octaves": 8}
    with httpx.Client(base_url=budgeted.url, timeout=120, headers=auth(KEY_A)) as c:
        t0 = time.perf_counter()
        r = c.post("/v1/spectrum", json={"noise": noise, "size": 256, "mode": "solid"})
        answered = time.perf_counter() - t0
        assert r.status_code == 413, r.text
        body = r.json()
        assert body["errors"][0]["field"] == "size" and "budget" in body["detail"]
        r = c.post("/v1/spectrum", json={"noise": noise, "size": 5, "mode": "solid"})
        assert r.status_code == 200 and len(r.json()["power"]) == 5
    record("item 2: spectrum 256 x 256, 8 octaves", "refused after", f"{answered:.2f} s")
    assert answered < BUDGET_S + 10

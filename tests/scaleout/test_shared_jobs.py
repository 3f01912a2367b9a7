"""Two service processes sharing one redis-server (GABORTEX_JOB_STORE): a job started
through one is visible, followable (events), fetchable and cancellable through the other,
belongs to its API key in both, and a job whose process was killed is reported failed."""

from __future__ import annotations

import time

import httpx
import pytest
from scale_helpers import KEY_A, KEY_B, auth, parse_sse, render_form, servers
from server_process import Server


def env(redis_server, prefix: str) -> dict[str, str]:
    return {
        "GABORTEX_JOB_STORE": redis_server.url,
        "GABORTEX_JOB_STORE_PREFIX": prefix,
        "GABORTEX_API_KEYS": f"{KEY_A},{KEY_B}",
        "GABORTEX_RENDER_TILE_PIXELS": "1024",
        "GABORTEX_WORKERS": "1",
        "GABORTEX_JOB_LEASE_S": "2",
        "GABORTEX_MAX_JOBS": "3",
        "GABORTEX_KEY_JOBS": "3",  # one key may take the whole store: its limit is shared
    }


@pytest.fixture(scope="module")
def pair(redis_server):
    with servers(env(redis_server, "pair"), env(redis_server, "pair")) as both:
        yield both


def clients(pair, key=KEY_A):
    return [httpx.Client(base_url=s.url, timeout=120, headers=auth(key)) for s in pair]


def test_a_job_is_followed_and_fetched_through_the_other_process(pair):
    a, b = clients(pair)
    with a, b:
        r = a.post("/v1/render", **render_form(64, 48, 2, as_job=True))
        assert r.status_code == 202, r.text
        job = r.json()
        seen = b.get(f"/v1/jobs/{job['id']}")
        assert seen.status_code == 200 and seen.json()["id"] == job["id"]
        assert seen.json()["kind"] == "render"
        with b.stream("GET", f"/v1/jobs/{job['id']}/events") as stream:
            assert stream.status_code == 200
            events = list(parse_sse(stream.iter_lines()))
        assert events[-1][0] == "done" and events[-1][1]["state"] == "done"
        assert events[-1][1]["progress"] == {"done": 6, "total": 6}
        assert all(name == "progress" for name, _ in events[:-1])
        result = b.get(f"/v1/jobs/{job['id']}/result")
        assert result.status_code == 200 and result.headers["content-type"] == "image/png"
        # the same request answered at once by the process that ran the job
        now = a.post("/v1/render", **render_form(64, 48, 2, as_job=False))
        assert now.status_code == 200 and now.content == result.content
        assert a.get(f"/v1/jobs/{job['id']}").status_code == 404  # fetched: gone for both
        assert b.delete(f"/v1/jobs/{job['id']}").status_code == 404
        assert a.get(f"/v1/jobs/{job['id']}/result").status_code == 404  # sent: removed


def test_jobs_belong_to_their_key_in_every_process(pair):
    (a,) = clients(pair[:1], KEY_A)
    (b_other,) = clients(pair[1:], KEY_B)
    with a, b_other:
        job = a.post("/v1/render", **render_form(32, 24, 1, as_job=True)).json()
        for path in ("", "/result", "/events"):
            assert b_other.get(f"/v1/jobs/{job['id']}{path}").status_code == 404
        assert b_other.delete(f"/v1/jobs/{job['id']}").status_code == 404
        assert a.delete(f"/v1/jobs/{job['id']}").status_code == 200


def test_a_job_cancelled_through_the_other_process_stops(pair):
    a, b = clients(pair)
    with a, b:
        # 512 x 512 x 16 spp in tiles of 1024 pixels: thousands of tiles, minutes of work
        job = a.post("/v1/render", **render_form(512, 512, 16, as_job=True)).json()
        for _ in range(600):
            status = b.get(f"/v1/jobs/{job['id']}").json()
            if status["state"] == "running" and status["progress"]["done"] > 0:
                break
            time.sleep(0.05)
        assert status["state"] == "running"
        r = b.delete(f"/v1/jobs/{job['id']}")
        assert r.status_code == 200 and r.json()["state"] == "cancelled"
        assert a.get(f"/v1/jobs/{job['id']}").status_code == 404
        # the owner's only worker is free again: a small render through it answers, and
        # the cancelled job never comes back as done
        t0 = time.monotonic()
        small = a.post("/v1/render", **render_form(32, 24, 1, as_job=False))
        assert small.status_code == 200
        assert time.monotonic() - t0 < 30.0, "the cancelled job still holds the worker"
        assert a.get(f"/v1/jobs/{job['id']}").status_code == 404


def test_the_job_limit_is_shared(pair):
    a, b = clients(pair)
    with a, b:
        ids = []
        for c in (a, b, a):
            r = c.post("/v1/render", **render_form(512, 512, 16, as_job=True))
            assert r.status_code == 202
            ids.append(r.json()["id"])
        full = b.post("/v1/render", **render_form(32, 24, 1, as_job=True))
        assert full.status_code == 429 and "too many jobs held (3)" in full.json()["detail"]
        assert int(full.headers["retry-after"]) >= 1
        for i, job_id in enumerate(ids):
            assert (a, b)[i % 2].delete(f"/v1/jobs/{job_id}").status_code == 200
        assert b.post("/v1/render", **render_form(32, 24, 1, as_job=True)).status_code == 202


def test_a_job_whose_process_was_killed_is_reported_failed(redis_server, pair):
    doomed = Server(env(redis_server, "pair"))
    try:
        doomed.wait_ready()
        (d,) = clients([doomed])
        (b,) = clients(pair[1:])
        with d, b:
            job = d.post("/v1/render", **render_form(512, 512, 16, as_job=True)).json()
            doomed.kill()
            with b.stream("GET", f"/v1/jobs/{job['id']}/events") as stream:
                events = list(parse_sse(stream.iter_lines()))
            final = events[-1][1]
            assert events[-1][0] == "done" and final["state"] == "failed"
            assert final["error"]["status"] == 503
            assert final["error"]["type"].endswith("/replica-lost")
            r = b.get(f"/v1/jobs/{job['id']}/result")
            assert r.status_code == 503 and "start the job again" in r.json()["detail"]
    finally:
        doomed.stop()

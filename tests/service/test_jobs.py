"""Renders and bakes as jobs: 202 + Location, progress over server-sent events, result once,
cancellation that stops the work, expiry, failures, thresholds and the job limit."""

from __future__ import annotations

import json
import threading

import pytest
import trimesh
from svc_helpers import app_client, assert_problem, decode_image

from service.edge.auth import OPEN
from warp_kernels import render

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
# 64 x 48 pixels in tiles of 1024: three tiles per sample pass
PARAMS = {"noise": NOISE, "camera": {"width": 64, "height": 48}, "spp": 2}
TILES = 3 * 2


@pytest.fixture(scope="module")
def client():
    with app_client(render_tile_pixels=1024, workers=1, job_ttl_s=60.0) as c:
        yield c


def mesh() -> bytes:
    return trimesh.creation.icosphere(2).export(file_type="ply")


def post(client, route="/v1/render", params=None, data=None, name="ball.ply"):
    form = {"params": json.dumps(params if params is not None else PARAMS)}
    return client.post(route, files={"mesh": (name, data or mesh())}, data=form)


def start(client, params=None, route="/v1/render", **kw):
    r = post(client, route, {**(params or PARAMS), "async": True}, **kw)
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/v1/jobs/{job['id']}"
    return job


def parse_sse(lines):
    """(event, data) pairs from an event stream's lines; comments skipped."""
    event = None
    for line in lines:
        if line.startswith("event: "):
            event = line[len("event: ") :]
        elif line.startswith("data: "):
            yield event, json.loads(line[len("data: ") :])


class Held:
    """The job lane's one thread (`lane`) or the request queue's one worker held busy by
    a task in the app's scheduler until `release()`."""

    def __init__(self, client, lane: bool = True):
        self.gate, self.started = threading.Event(), threading.Event()
        scheduler = client.app.state.scheduler

        def hold(cancel):
            self.started.set()
            self.gate.wait(30)

        if lane:
            args = (scheduler.submit_job, hold, OPEN, 60.0, threading.Event())
        else:
            args = (scheduler.submit, hold)
        self.future = client.portal.start_task_soon(*args)
        assert self.started.wait(30)

    def release(self):
        self.gate.set()
        self.future.result(30)


def test_job_lifecycle_progress_result_once(client):
    held = Held(client)
    job = start(client)
    assert job["state"] == "queued" and job["kind"] == "render" and job["result"] is None
    assert job["progress"] == {"done": 0, "total": TILES}
    assert client.get(f"/v1/jobs/{job['id']}").json()["state"] == "queued"
    assert_problem(client.get(f"/v1/jobs/{job['id']}/result"), 409, "id")

    with client.stream("GET", f"/v1/jobs/{job['id']}/events") as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        events = []
        for event, data in parse_sse(stream.iter_lines()):
            events.append((event, data))
            if len(events) == 1:
                held.release()  # the job may run once its first event is seen
    names = [e for e, _ in events]
    assert names[0] == "progress" and events[0][1]["state"] == "queued"
    assert names[-1] == "done" and names.count("done") == 1
    progress = [d["progress"] for e, d in events if e == "progress"]
    done = [p["done"] for p in progress]
    assert done == sorted(done) and done[-1] >= 1
    assert any(d["state"] == "running" for _, d in events)
    assert all(p["total"] == TILES for p in progress)
    final = events[-1][1]
    assert final["state"] == "done" and final["progress"] == {"done": TILES, "total": TILES}
    assert final["result"] == f"/v1/jobs/{job['id']}/result"
    assert final["media_type"] == "image/png"
    assert {"bvh_build", "ray_cast", "noise", "shade", "encode"} <= set(final["timings"])

    status = client.get(f"/v1/jobs/{job['id']}").json()
    assert status["state"] == "done" and status["expires"] == pytest.approx(
        status["created"] + 60.0, abs=5.0
    )
    r = client.get(final["result"])
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    sync = post(client)  # the same render, answered at once
    assert sync.status_code == 200 and r.content == sync.content
    assert decode_image(r.content, "png")[0].shape == (48, 64, 3)
    # fetched once: the job is gone
    for path in ("", "/result", "/events"):
        assert_problem(client.get(f"/v1/jobs/{job['id']}{path}"), 404, "id")


def test_cancel_a_running_job_stops_its_work(client, monkeypatch):
    gate, passes = threading.Event(), []
    render_mesh = render.render_mesh

    def gated(*args, progress, **kw):
        def step(done, total):
            passes.append(done)
            gate.wait(30)  # hold after the first pass until the test cancels
            progress(done, total)

        return render_mesh(*args, progress=step, **kw)

    monkeypatch.setattr(render, "render_mesh", gated)
    job = start(client)
    with client.stream("GET", f"/v1/jobs/{job['id']}/events") as stream:
        events = []
        for event, data in parse_sse(stream.iter_lines()):
            events.append((event, data))
            if event == "progress" and data["state"] == "running" and not gate.is_set():
                r = client.delete(f"/v1/jobs/{job['id']}")
                assert r.status_code == 200 and r.json()["state"] == "cancelled"
                gate.set()
    assert events[-1][0] == "done" and events[-1][1]["state"] == "cancelled"
    assert_problem(client.get(f"/v1/jobs/{job['id']}"), 404, "id")
    monkeypatch.setattr(render, "render_mesh", render_mesh)
    assert post(client).status_code == 200  # runs after the cancelled work let go
    # the render stopped at its first progress call, or sooner: between noise chunks
    assert passes in ([], [1])


def test_cancel_a_queued_job(client):
    held = Held(client)
    job = start(client)
    r = client.delete(f"/v1/jobs/{job['id']}")
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    assert_problem(client.get(f"/v1/jobs/{job['id']}"), 404, "id")
    assert_problem(client.delete(f"/v1/jobs/{job['id']}"), 404, "id")
    held.release()
    assert post(client).status_code == 200


def wait_done(client, job_id) -> dict:
    with client.stream("GET", f"/v1/jobs/{job_id}/events") as stream:
        events = list(parse_sse(stream.iter_lines()))
    assert events[-1][0] == "done"
    return events[-1][1]


def test_results_expire_after_the_ttl(client):
    store = client.app.state.jobs
    clock, now = store.clock, [store.clock()]
    store.clock = lambda: now[0]
    try:
        job = start(client)
        final = wait_done(client, job["id"])
        assert final["state"] == "done" and final["expires"] == pytest.approx(now[0] + 60.0)
        now[0] += 59.0
        assert client.get(f"/v1/jobs/{job['id']}").json()["state"] == "done"
        now[0] += 2.0
        status = client.get(f"/v1/jobs/{job['id']}").json()
        assert status["state"] == "expired" and status["result"] is None
        assert_problem(client.get(f"/v1/jobs/{job['id']}/result"), 410, "id")
        now[0] += 61.0
        assert_problem(client.get(f"/v1/jobs/{job['id']}"), 404, "id")
    finally:
        store.clock = clock


def test_a_job_past_its_time_limit_fails_with_503(client):
    store = client.app.state.jobs
    store.timeout_s = 0.05
    try:  # a render of many tiles: its time runs out between two of them
        job = start(client, {**PARAMS, "camera": {"width": 512, "height": 512}, "spp": 2})
        final = wait_done(client, job["id"])
    finally:
        store.timeout_s = client.app.state.settings.job_timeout_s
    assert final["state"] == "failed" and final["error"]["status"] == 503
    assert final["result"] is None
    body = assert_problem(client.get(f"/v1/jobs/{job['id']}/result"), 503)
    assert "time limit" in body["detail"]
    assert_problem(client.get(f"/v1/jobs/{job['id']}"), 404, "id")


def test_size_thresholds_make_jobs_and_the_job_limit_is_429():
    with app_client(async_samples=1000, async_texels=100, max_jobs=1) as c:
        r = post(c, params={**PARAMS, "spp": 1})  # 3072 samples > 1000: a job
        assert r.status_code == 202, r.text
        job = r.json()
        quad = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"
        bake = {"noise": NOISE, "resolution": 16}
        full = post(c, "/v1/bake", bake, data=quad, name="t.obj")
        assert_problem(full, 429)
        assert full.headers["retry-after"].isdigit()
        assert wait_done(c, job["id"])["state"] == "done"
        assert c.get(f"/v1/jobs/{job['id']}/result").status_code == 200
        r = post(c, "/v1/bake", bake, data=quad, name="t.obj")  # 256 texels > 100
        assert r.status_code == 202 and r.json()["kind"] == "bake"
        final = wait_done(c, r.json()["id"])
        assert final["state"] == "done" and final["progress"] == {"done": 1, "total": 1}
        png = c.get(final["result"])
        assert png.headers["content-type"] == "image/png"
        assert decode_image(png.content, "png")[0].shape == (16, 16, 1)
        # small requests are still answered at once
        small = post(c, params={**PARAMS, "camera": {"width": 16, "height": 16}, "spp": 1})
        assert small.status_code == 200


def test_a_full_queue_refuses_new_jobs_with_429():
    with app_client(queue_depth=1) as c:
        held = Held(c, lane=False)  # takes the one place in the queue
        try:
            r = post(c, params={**PARAMS, "async": True})
            assert_problem(r, 429)
            assert r.headers["retry-after"].isdigit()
        finally:
            held.release()
        job = start(c)
        assert wait_done(c, job["id"])["state"] == "done"


def test_a_job_cancelled_while_it_waits_for_its_turn_leaves_the_lane(client, caplog):
    """DELETE of a job waiting behind another: it leaves the lane at once (the next job
    runs as soon as the lane frees), and nothing is logged as an error."""
    held = Held(client)
    try:
        waiting = start(client)
        assert client.delete(f"/v1/jobs/{waiting['id']}").json()["state"] == "cancelled"
        lane = client.app.state.scheduler.lane
        for _ in range(100):  # the waiter notices its cancel within a quarter second
            if not lane.waiting:
                break
            threading.Event().wait(0.02)
        assert not lane.waiting and lane.busy == 1
    finally:
        held.release()
    assert wait_done(client, start(client)["id"])["state"] == "done"
    assert not [r for r in caplog.records if r.levelname == "ERROR"]

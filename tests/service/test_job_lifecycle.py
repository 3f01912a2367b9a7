"""Jobs: every state ends, and a job answers what the request answered at once would.

Each final state frees the job's slot: a cancelled job at once, a done or a failed one
when its TTL passes (until then it holds the store's one slot: a new job is 429), and the
id's `expired` record is forgotten a TTL later. The store's clock is stepped, not waited
for. A job's result carries every header of the same request answered at once (the same
values; the timings header the same stages), for each route that can become a job.
"""

from __future__ import annotations

import json
import threading

import pytest
from svc_helpers import app_client, assert_problem

from service.edge.auth import OPEN

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
RENDER = {"noise": NOISE, "camera": {"width": 16, "height": 16}}
TTL = 60.0
# two objects, one a quad: the answers say what reading changed and how the atlas is laid
MESH = b"""o first
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
f 1/1 2/2 3/3 4/4
o second
v 0 0 1
v 1 0 1
v 0 1 1
vt 0 0
vt 1 0
vt 0 1
f 5/4 6/5 7/6
"""


@pytest.fixture(scope="module")
def client():
    with app_client(workers=1, max_jobs=1, job_ttl_s=TTL) as c:
        yield c


@pytest.fixture()
def now(client):
    """The store's clock, stepped by hand: now[0] += seconds."""
    store = client.app.state.jobs
    clock, t = store.clock, [store.clock()]
    store.clock = lambda: t[0]
    yield t
    store.clock = clock


def post(client, route="/v1/render", params=None, accept=None):
    form = {"params": json.dumps(params if params is not None else RENDER)}
    headers = {"accept": accept} if accept else {}
    return client.post(route, files={"mesh": ("m.obj", MESH)}, data=form, headers=headers)


def start(client, route="/v1/render", params=None, accept=None):
    r = post(client, route, {**(params or RENDER), "async": True}, accept)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def final(client, job_id) -> dict:
    with client.stream("GET", f"/v1/jobs/{job_id}/events") as stream:
        lines = [x for x in stream.iter_lines() if x.startswith("data: ")]
    status = json.loads(lines[-1][len("data: ") :])
    assert status["state"] in ("done", "failed", "cancelled")
    return status


class Held:
    """The job lane's one thread kept busy until `release()`."""

    def __init__(self, client):
        self.gate, started = threading.Event(), threading.Event()

        def hold(cancel):
            started.set()
            self.gate.wait(30)

        scheduler = client.app.state.scheduler
        args = (scheduler.submit_job, hold, OPEN, 60.0, threading.Event())
        self.future = client.portal.start_task_soon(*args)
        assert started.wait(30)

    def release(self):
        self.gate.set()
        self.future.result(30)


def assert_slot_taken_until_the_ttl(client, now, job_id, state):
    """The finished job holds the slot for its TTL, then frees it; the id reads expired
    for another TTL, then is forgotten."""
    full = post(client, params={**RENDER, "async": True})
    assert_problem(full, 429)
    assert 1 <= int(full.headers["retry-after"]) <= TTL
    now[0] += TTL - 1.0
    assert client.get(f"/v1/jobs/{job_id}").json()["state"] == state
    assert_problem(post(client, params={**RENDER, "async": True}), 429)
    now[0] += 2.0
    assert client.get(f"/v1/jobs/{job_id}").json()["state"] == "expired"
    assert_problem(client.get(f"/v1/jobs/{job_id}/result"), 410, "id")
    other = start(client)  # the slot is free
    assert final(client, other)["state"] == "done"
    assert client.get(f"/v1/jobs/{other}/result").status_code == 200
    now[0] += TTL + 1.0
    assert_problem(client.get(f"/v1/jobs/{job_id}"), 404, "id")


def test_a_done_job_expires_at_its_ttl_and_frees_its_slot(client, now):
    job_id = start(client)
    status = final(client, job_id)
    assert status["state"] == "done" and status["expires"] == pytest.approx(now[0] + TTL)
    assert_slot_taken_until_the_ttl(client, now, job_id, "done")


def test_a_failed_job_expires_at_its_ttl_and_frees_its_slot(client, now):
    store = client.app.state.jobs
    store.timeout_s = 0.05
    try:  # a render of many tiles: its time runs out between two of them
        job_id = start(client, params={**RENDER, "camera": {"width": 512, "height": 512}})
        status = final(client, job_id)
    finally:
        store.timeout_s = client.app.state.settings.job_timeout_s
    assert status["state"] == "failed" and status["expires"] == pytest.approx(now[0] + TTL)
    assert_slot_taken_until_the_ttl(client, now, job_id, "failed")


@pytest.mark.parametrize("running", [False, True], ids=["queued", "running"])
def test_a_cancelled_job_frees_its_slot_at_once(client, now, running):
    held = None if running else Held(client)
    try:
        # long enough (running) to be cancelled before it is done
        big = {**RENDER, "camera": {"width": 512, "height": 512}, "spp": 2}
        job_id = start(client, params=big)
        r = client.delete(f"/v1/jobs/{job_id}")
        assert r.status_code == 200 and r.json()["state"] == "cancelled"
    finally:
        if held is not None:
            held.release()
    assert_problem(client.get(f"/v1/jobs/{job_id}"), 404, "id")
    other = start(client)  # no TTL to wait for
    assert final(client, other)["state"] == "done"
    assert client.get(f"/v1/jobs/{other}/result").status_code == 200


# headers that describe one HTTP exchange, not the answer
PER_EXCHANGE = {"content-length", "date", "server-timing"}
ACCEPT_RANGES = "accept-ranges"  # a job's result may be read in ranges; a POST's answer not
TIMINGS = "x-gabortex-timings"


@pytest.mark.parametrize(
    "route, params, accept",
    [
        ("/v1/render", RENDER, None),
        ("/v1/render", {**RENDER, "format": "jpeg"}, None),
        ("/v1/bake", {"noise": NOISE, "resolution": 16}, None),
        ("/v1/bake", {"noise": NOISE, "resolution": 16}, "model/gltf-binary"),
    ],
    ids=["render-png", "render-jpeg", "bake-png", "bake-glb"],
)
def test_a_jobs_answer_carries_the_headers_of_the_answer_at_once(client, route, params, accept):
    now_r = post(client, route, params, accept)
    assert now_r.status_code == 200, now_r.text
    job_id = start(client, route, params, accept)
    assert final(client, job_id)["state"] == "done"
    job_r = client.get(f"/v1/jobs/{job_id}/result")
    assert job_r.status_code == 200
    at_once = {k: v for k, v in now_r.headers.items() if k not in PER_EXCHANGE}
    as_job = {k: v for k, v in job_r.headers.items() if k not in PER_EXCHANGE}
    assert as_job.pop(ACCEPT_RANGES) == "bytes"
    assert set(as_job) == set(at_once)
    assert set(json.loads(as_job.pop(TIMINGS))) == set(json.loads(at_once.pop(TIMINGS)))
    assert as_job == at_once
    # not vacuous: the mesh's changes (and the bake's atlas) are among them
    assert "x-gabortex-mesh-changes" in at_once
    assert route != "/v1/bake" or "x-gabortex-atlas" in at_once
    assert job_r.content == now_r.content

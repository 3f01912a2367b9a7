"""Issue 24 item 2: one key cannot starve another. Key A floods the server (async renders
far beyond its share, long jobs on the one worker, every event stream it can open, slow
uploads holding queue places); key B is still answered at once, and B's one job runs
before A's backlog. Figures: B's latency, the statuses A got, the order jobs ran in."""

from __future__ import annotations

import collections
import contextlib
import json
import time

import httpx
import pytest
import trimesh
from hostile_helpers import KEY_A, KEY_B, Probe, auth, record, slow_body
from server_process import Server

MESH = trimesh.creation.icosphere(3).export(file_type="ply")
ACTIVE = 3  # jobs a key may have queued or running
STREAMS = 2  # event streams a key may hold open
QUEUE = 8  # places in the request queue; a key's share is a quarter: 2


@pytest.fixture(scope="module")
def fair_server():
    srv = Server(
        {
            "GABORTEX_API_KEYS": f"{KEY_A},{KEY_B}",
            "GABORTEX_WORKERS": "1",
            "GABORTEX_JOB_WORKERS": "1",
            "GABORTEX_QUEUE_DEPTH": str(QUEUE),
            "GABORTEX_KEY_CONCURRENCY": "16",  # the queue share is what bounds a key here
            "GABORTEX_KEY_ACTIVE_JOBS": str(ACTIVE),
            "GABORTEX_KEY_EVENT_STREAMS": str(STREAMS),
            "GABORTEX_MAX_JOBS": "32",
            "GABORTEX_RENDER_TILE_PIXELS": "4096",
            "GABORTEX_BODY_IDLE_TIMEOUT_S": "30",
            "GABORTEX_MIN_BODY_RATE": "1",
        }
    )
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def render(c: httpx.Client, width: int, spp: int = 1) -> httpx.Response:
    params = {"camera": {"width": width, "height": width}, "spp": spp, "async": True}
    return c.post(
        "/v1/render", files={"mesh": ("b.ply", MESH)}, data={"params": json.dumps(params)}
    )


def one_point(c: httpx.Client) -> tuple[httpx.Response, float]:
    t0 = time.perf_counter()
    r = c.post("/v1/noise/points", json={"points": [[0.1, 0.2, 0.3]]})
    return r, time.perf_counter() - t0


def state(c: httpx.Client, job: str) -> str:
    return c.get(f"/v1/jobs/{job}").json()["state"]


def wait_running(c: httpx.Client, job: str) -> None:
    deadline = time.monotonic() + 60
    while state(c, job) != "running":
        assert time.monotonic() < deadline, "A's first job did not start"
        time.sleep(0.05)


def test_one_keys_jobs_leave_room_and_turns_for_another(fair_server):
    case = "item 2: 16 async renders of key A, then key B"
    with (
        Probe(fair_server, case),
        httpx.Client(base_url=fair_server.url, timeout=120, headers=auth(KEY_A)) as a,
        httpx.Client(base_url=fair_server.url, timeout=120, headers=auth(KEY_B)) as b,
    ):
        answers = [render(a, 384, spp=2) for _ in range(16)]
        statuses = collections.Counter(r.status_code for r in answers)
        record(case, "A's statuses", dict(sorted(statuses.items())))
        assert statuses == {202: ACTIVE, 429: 16 - ACTIVE}, statuses
        refused = next(r for r in answers if r.status_code == 429)
        assert "queued or running" in refused.json()["detail"]
        record(case, "A's Retry-After", f"{refused.headers['retry-after']} s")
        assert int(refused.headers["retry-after"]) >= 1
        mine = [r.json()["id"] for r in answers if r.status_code == 202]
        wait_running(a, mine[0])

        # B's one point while A's job holds the job lane: answered, not queued behind it
        r, latency = one_point(b)
        record(case, "B's one-point latency while A's job runs", f"{latency:.2f} s")
        assert r.status_code == 200, r.text
        assert state(a, mine[0]) == "running"

        # B's one job is next, ahead of A's queued ones
        r = render(b, 32)
        assert r.status_code == 202, r.text
        theirs = r.json()["id"]
        with b.stream("GET", f"/v1/jobs/{theirs}/events") as events:
            for line in events.iter_lines():
                if line.startswith("event: done"):
                    break
        assert state(b, theirs) == "done"
        a_states = [state(a, j) for j in mine]
        record(case, "A's jobs when B's was done", a_states)
        assert a_states.count("queued") >= ACTIVE - 2, a_states  # B did not wait for them
        for job in mine:
            a.delete(f"/v1/jobs/{job}")
        b.delete(f"/v1/jobs/{theirs}")


def test_one_key_cannot_hold_every_event_stream(fair_server):
    case = "item 2: event streams of key A"
    with (
        httpx.Client(base_url=fair_server.url, timeout=120, headers=auth(KEY_A)) as a,
        httpx.Client(base_url=fair_server.url, timeout=120, headers=auth(KEY_B)) as b,
    ):
        job = render(a, 384, spp=4).json()["id"]
        theirs = render(b, 32).json()["id"]
        streams = [a.stream("GET", f"/v1/jobs/{job}/events") for _ in range(STREAMS + 3)]
        opened = [s.__enter__() for s in streams]
        try:
            statuses = [r.status_code for r in opened]
            record(case, "A's statuses", statuses)
            assert statuses == [200] * STREAMS + [429] * 3, statuses
            refused = opened[STREAMS]
            refused.read()
            assert "event streams" in refused.json()["detail"]
            with b.stream("GET", f"/v1/jobs/{theirs}/events") as own:
                record(case, "B's stream", own.status_code)
                assert own.status_code == 200
        finally:
            for s in streams:
                s.__exit__(None, None, None)
        # closed streams give their places back
        deadline = time.monotonic() + 30
        while True:
            with a.stream("GET", f"/v1/jobs/{job}/events") as again:
                if again.status_code == 200:
                    break
            assert time.monotonic() < deadline, "closed streams kept their places"
            time.sleep(0.1)
        a.delete(f"/v1/jobs/{job}")
        b.delete(f"/v1/jobs/{theirs}")


def test_slow_uploads_of_one_key_hold_only_its_share(fair_server):
    case = "item 2: 8 trickled uploads of key A"
    first = b'{"points": [[0.1, 0.2, 0.3]'
    with contextlib.ExitStack() as stack:
        headers = {**auth(KEY_A), "content-type": "application/json"}
        socks = [
            stack.enter_context(
                slow_body(fair_server.url, "/v1/noise/points", headers, first, 1 << 20)
            )
            for _ in range(QUEUE)
        ]
        time.sleep(6.0)  # a refused body is drained for 5 s at most before its answer
        answered = []
        for sock in socks:
            sock.settimeout(0.2)
            try:
                answered.append(sock.recv(4096).split(b" ", 2)[1].decode())
            except TimeoutError:
                answered.append("held")
        record(case, "A's uploads", answered)
        share = QUEUE // 4
        assert answered.count("held") == share and answered.count("429") == QUEUE - share
        with httpx.Client(base_url=fair_server.url, timeout=120, headers=auth(KEY_B)) as b:
            r, latency = one_point(b)
        record(case, "B's one-point latency", f"{latency:.2f} s")
        assert r.status_code == 200, r.text

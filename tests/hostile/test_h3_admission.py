"""Issue item 3, admission: an evaluation request takes its queue slot before its body
is read, and gives it back on every path (an answer, an error, a client gone mid-body),
so that concurrent requests beyond the queue are refused before they are decoded."""

from __future__ import annotations

import json
import re
import threading
import time

import httpx
import pytest
import trimesh
from hostile_helpers import KEY_A, METRICS_KEY, Probe, auth, record, slow_body
from server_process import Server

PROBLEM = "application/problem+json"
DEPTH = 2


@pytest.fixture(scope="module")
def two_slots():
    srv = Server(
        {
            "GABORTEX_API_KEYS": KEY_A,
            "GABORTEX_METRICS_KEY": METRICS_KEY,
            "GABORTEX_QUEUE_DEPTH": str(DEPTH),
            "GABORTEX_KEY_CONCURRENCY": "64",
            "GABORTEX_KEY_QUEUE_SLOTS": str(DEPTH),  # one key may hold the whole queue here
            "GABORTEX_WORKERS": "1",
        }
    )
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def queue_depth(srv: Server) -> float:
    """The server's gauge of slots held (`gabortex_queue_depth`)."""
    text = httpx.get(srv.url + "/metrics", headers=auth(METRICS_KEY), timeout=30).text
    return float(re.search(r"^gabortex_queue_depth (\S+)$", text, re.M).group(1))


def wait_depth(srv: Server, want: float, timeout: float = 10.0) -> float:
    deadline = time.monotonic() + timeout
    while (depth := queue_depth(srv)) != want and time.monotonic() < deadline:
        time.sleep(0.05)  # the server notices closed sockets and finished work
    return depth


def test_requests_still_sending_their_body_hold_their_slots(two_slots):
    """Two requests whose bodies are still arriving hold both slots: a third, complete
    request is refused 429 at once (it used to be admitted: slots were taken only once a
    body was decoded); when the two clients go away mid-body, their slots come back."""
    a = auth(KEY_A)
    body = json.dumps({"points": [[0.0, 0.0, 0.0]]}).encode()
    headers = {**a, "content-type": "application/json"}
    with httpx.Client(base_url=two_slots.url, timeout=30, headers=a) as c:
        with slow_body(two_slots.url, "/v1/noise/points", headers, body[:5], len(body)):
            with slow_body(two_slots.url, "/v1/noise/points", headers, body[:5], len(body)):
                assert wait_depth(two_slots, DEPTH) == DEPTH
                r = c.post("/v1/noise/points", json={"points": [[0.1, 0.2, 0.3]]})
                assert r.status_code == 429, r.text
                assert r.headers["content-type"].startswith(PROBLEM)
                assert int(r.headers["retry-after"]) >= 1
                assert r.json()["status"] == 429
        assert wait_depth(two_slots, 0) == 0  # the disconnects released them
        r = c.post("/v1/noise/points", json={"points": [[0.1, 0.2, 0.3]]})
        assert r.status_code == 200, r.text


def test_concurrent_requests_are_admitted_or_refused_and_every_slot_comes_back(two_slots):
    """24 requests at once, 2 slots: renders, bad params (422 after admission), bodies cut
    off mid-way. Each answer is 200 or 429 (422 for the bad ones); every 429 is problem+json
    with Retry-After; afterwards no slot is held."""
    a = auth(KEY_A)
    mesh = trimesh.creation.icosphere(5).export(file_type="ply")  # 20 k faces, ~0.5 MB
    params = json.dumps({"camera": {"width": 64, "height": 64}})
    answers: list[tuple[str, int, httpx.Response | None]] = []
    lock = threading.Lock()
    start = threading.Barrier(24)

    def render(kind: str) -> None:
        with httpx.Client(base_url=two_slots.url, timeout=120, headers=a) as c:
            start.wait()
            if kind == "bad":
                time.sleep(0.02)  # among the renders, not ahead of them all
            p = params if kind == "render" else '{"spp": "many"}'
            r = c.post("/v1/render", files={"mesh": ("b.ply", mesh)}, data={"params": p})
        with lock:
            answers.append((kind, r.status_code, r))

    def cut_off() -> None:
        head = {**a, "content-type": "application/json"}
        body = json.dumps({"points": [[0.0, 0.0, 0.0]] * 100}).encode()
        start.wait()
        while len(answers) < 4:  # once the slots are taken (the first 429s are back)
            time.sleep(0.005)
        with slow_body(two_slots.url, "/v1/noise/points", head, body[:100], len(body)):
            time.sleep(0.1)  # then gone mid-body
        with lock:
            answers.append(("cut", 0, None))

    kinds = ["render"] * 16 + ["bad"] * 4 + ["cut"] * 4
    threads = [
        threading.Thread(target=cut_off if k == "cut" else render, args=() if k == "cut" else (k,))
        for k in kinds
    ]
    with Probe(two_slots, "item 3: 24 concurrent requests, 2 slots") as probe:
        for t in threads:
            t.start()
        for t in threads:
            t.join(300)
    assert len(answers) == 24
    statuses = [s for k, s, _ in answers if k == "render"]
    everything = [(k, s) for k, s, _ in answers]
    assert set(statuses) <= {200, 429} and 429 in statuses, everything
    bad = [s for k, s, _ in answers if k == "bad"]
    assert set(bad) <= {422, 429}, everything
    assert 200 in statuses or 422 in bad, everything  # the first to come were admitted
    for _, status, r in answers:
        if status == 429:
            assert r.headers["content-type"].startswith(PROBLEM)
            assert int(r.headers["retry-after"]) >= 1
        if status == 200:
            assert r.content.startswith(b"\x89PNG")
    assert wait_depth(two_slots, 0) == 0
    record(
        "item 3: 24 concurrent requests, 2 slots",
        "renders served / refused 429",
        f"{statuses.count(200)} / {statuses.count(429)}",
    )
    assert probe.health_failures == 0

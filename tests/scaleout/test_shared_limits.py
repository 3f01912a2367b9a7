"""Issue 24 item 3: per-key limits that hold across processes sharing one Redis. A key's
rate, its requests in flight and its event streams are one budget for both processes; a
key written plain on one and hashed on the other is one owner; event streams on Redis
cost Redis little (a subscription, not a poll per stream). Figures: what each process
served, the commands Redis ran per second."""

from __future__ import annotations

import collections
import contextlib
import time

import httpx
import pytest
from scale_helpers import KEY_A, KEY_B, auth, record, render_form, servers
from server_process import slow_body

from service.edge.auth import hash_key

RATE = 30  # per minute


def base_env(redis_server, prefix: str) -> dict[str, str]:
    return {
        "GABORTEX_JOB_STORE": redis_server.url,
        "GABORTEX_JOB_STORE_PREFIX": prefix,
        "GABORTEX_RENDER_TILE_PIXELS": "1024",
        "GABORTEX_WORKERS": "1",
        "GABORTEX_BODY_IDLE_TIMEOUT_S": "30",
        "GABORTEX_MIN_BODY_RATE": "1",
    }


@pytest.fixture(scope="module")
def limited(redis_server):
    """Two processes, 30 requests a minute and one POST in flight per key; the first has
    the keys written plain, the second their salted hashes."""
    env = {
        **base_env(redis_server, "limits"),
        "GABORTEX_KEY_RATE": f"{RATE}/minute",
        "GABORTEX_KEY_CONCURRENCY": "1",
    }
    plain = {**env, "GABORTEX_API_KEYS": f"{KEY_A},{KEY_B}"}
    hashed = {**env, "GABORTEX_API_KEYS": f"{hash_key(KEY_A)},{hash_key(KEY_B)}"}
    with servers(plain, hashed) as pair:
        yield pair


def test_a_keys_rate_is_one_budget_for_every_process(limited):
    case = "item 3: 60 requests of one key at 30/minute, alternating between 2 processes"
    served = collections.Counter()
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        cs = [
            stack.enter_context(httpx.Client(base_url=s.url, timeout=60, headers=auth(KEY_A)))
            for s in limited
        ]
        for i in range(2 * RATE):
            r = cs[i % 2].get("/v1/info")
            if r.status_code != 429:
                assert r.status_code == 200, r.text
                served[i % 2] += 1
            else:
                last = r
    elapsed = time.monotonic() - t0
    total = sum(served.values())
    record(case, "served (process 1, process 2)", f"{served[0]}, {served[1]} of {2 * RATE}")
    # the bucket refills one token every 2 s while the test runs
    assert RATE <= total <= RATE + 1 + elapsed * RATE / 60, (served, elapsed)
    assert served[0] > 0 and served[1] > 0
    assert int(last.headers["retry-after"]) >= 1


def test_plain_and_hashed_forms_of_a_key_are_one_owner(limited):
    p1, p2 = limited
    with (
        httpx.Client(base_url=p1.url, timeout=60, headers=auth(KEY_B)) as c1,
        httpx.Client(base_url=p2.url, timeout=60, headers=auth(KEY_B)) as c2,
    ):
        r = c1.post("/v1/render", **render_form(16, 16, 1, as_job=True))
        assert r.status_code == 202, r.text
        job = r.json()["id"]
        seen = c2.get(f"/v1/jobs/{job}")  # the hashed entry's process: the same owner
        record("item 3: a job of a plain key, read through its hashed form", "status", seen)
        assert seen.status_code == 200 and seen.json()["id"] == job
        assert c2.delete(f"/v1/jobs/{job}").status_code == 200


def test_a_keys_requests_in_flight_are_counted_across_processes(limited):
    p1, p2 = limited
    headers = {**auth(KEY_B), "content-type": "application/json"}
    with slow_body(p1.url, "/v1/noise/points", headers, b'{"points": [', 1 << 16):
        time.sleep(0.5)  # the held request is in flight in process 1
        with httpx.Client(base_url=p2.url, timeout=60, headers=auth(KEY_B)) as c2:
            r = c2.post("/v1/noise/points", json={"points": [[0.1, 0.2, 0.3]]})
    record("item 3: key concurrency 1, one POST held in process 1", "process 2 answered", r)
    assert r.status_code == 429, r.text
    assert "in flight" in r.json()["detail"]


STREAMS = 12


@pytest.fixture(scope="module")
def streaming(redis_server):
    env = {
        **base_env(redis_server, "streams"),
        "GABORTEX_API_KEYS": KEY_A,
        "GABORTEX_KEY_EVENT_STREAMS": str(2 * STREAMS),
    }
    with servers(env, env) as pair:
        yield pair


def commands(redis_server) -> int:
    return int(redis_server.client.info("stats")["total_commands_processed"])


def test_event_streams_cost_redis_little_and_are_capped_per_key(redis_server, streaming):
    case = f"item 3: {2 * STREAMS} event streams on one running job, 2 processes"
    p1, p2 = streaming
    with contextlib.ExitStack() as stack:
        c1, c2 = (
            stack.enter_context(httpx.Client(base_url=s.url, timeout=120, headers=auth(KEY_A)))
            for s in streaming
        )
        # long enough to be running through the measurement on any CPU (cancelled below)
        r = c1.post("/v1/render", **render_form(1024, 1024, 16, as_job=True))
        assert r.status_code == 202, r.text
        job = r.json()["id"]
        opened = [
            stack.enter_context(c.stream("GET", f"/v1/jobs/{job}/events"))
            for c in (c1, c2)
            for _ in range(STREAMS)
        ]
        assert [s.status_code for s in opened] == [200] * (2 * STREAMS)
        time.sleep(1.0)
        before, t0 = commands(redis_server), time.monotonic()
        time.sleep(3.0)
        per_s = (commands(redis_server) - before) / (time.monotonic() - t0)
        running = c2.get(f"/v1/jobs/{job}").json()["state"]
        record(case, "Redis commands per second", f"{per_s:.0f} (job {running})")
        assert running == "running"  # measured while progress was being written
        # a poll every 0.1 s per stream ran >= 3 commands each: 30 a second per stream
        assert per_s < 5 * 2 * STREAMS, per_s
        extra = c2.get(f"/v1/jobs/{job}/events")  # one more than the key's share, anywhere
        record(case, "one stream more", extra.status_code)
        assert extra.status_code == 429 and "event streams" in extra.json()["detail"]
        assert c1.delete(f"/v1/jobs/{job}").status_code == 200

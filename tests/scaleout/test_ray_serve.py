"""The Ray Serve application (service/serve_app.py) on a local Ray cluster of two CPU
replicas with jobs in a local redis-server: the same bytes as the single process for the
same requests, jobs answered by any replica, and a replica's process killed under a
bounded request loop (every answer 200/202 or a retryable 429/503, no job lost or left
running, two healthy replicas again afterwards). Skipped, saying so, without ray[serve]
(`pip install .[ray]`; `make test-ray` installs it)."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import httpx
import numpy as np
import pytest
from scale_helpers import ROOT, render_form
from server_process import Server, free_port

ray = pytest.importorskip("ray", reason="ray[serve] is not installed (pip install .[ray])")
serve = pytest.importorskip("ray.serve", reason="ray[serve] is not installed")

POINTS = {
    "noise": {"frequency": 3.0, "seed": 5},
    "points": np.linspace(-1, 1, 300).reshape(100, 3).tolist(),
}
TEXTURE = {"noise": {"frequency": 4.0, "seed": 2}, "width": 48, "height": 32}
RETRYABLE = (429, 503)
ODD: list[str] = []  # answers other than 200/202, for the failure message


def app_env(redis_server) -> dict[str, str]:
    return {
        "GABORTEX_DEVICE": "cpu",
        "GABORTEX_JOB_STORE": redis_server.url,
        "GABORTEX_JOB_STORE_PREFIX": "ray",
        "GABORTEX_JOB_LEASE_S": "2",
        "GABORTEX_RENDER_TILE_PIXELS": "1024",
        "GABORTEX_WORKERS": "2",  # the long job of the fault test holds one
        "WARP_CACHE_PATH": os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warp_cache")),
    }


@pytest.fixture(scope="module")
def cluster(redis_server):
    """A local Ray cluster (2 CPUs) serving the application on a free port; yields its URL."""
    from service import serve_app

    env = {
        **app_env(redis_server),
        "RAY_SERVE_HTTP_PROXY_CALLBACK_IMPORT_PATH": serve_app.PROXY_CALLBACK,
        "GABORTEX_RAY_NUM_CPUS": "0.5",
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the cluster's processes inherit them
    port = free_port()
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        serve.start(http_options={"host": "127.0.0.1", "port": port})
        serve.run(serve_app.build({"num_replicas": 2}), name="gabortex", route_prefix="/")
        yield f"http://127.0.0.1:{port}"
    finally:
        try:
            serve.shutdown()
        finally:
            ray.shutdown()
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


@pytest.fixture(scope="module")
def single(redis_server):
    """The single-process service with the same settings (jobs in memory)."""
    srv = Server({**app_env(redis_server), "GABORTEX_JOB_STORE": "memory"})
    try:
        srv.wait_ready()
        yield srv.url
    finally:
        srv.stop()


def send(client: httpx.Client, method: str, path: str, statuses: list, **kw) -> httpx.Response:
    """One request, retried on 429/503 as the client library does; every status seen is
    appended to `statuses`."""
    for _ in range(60):
        r = client.request(method, path, **kw)
        statuses.append(r.status_code)
        if r.status_code not in (200, 202):
            ODD.append(f"{method} {path} {r.status_code} {r.text[:160]}")
        if r.status_code not in RETRYABLE:
            return r
        time.sleep(min(2.0, float(r.headers.get("retry-after", "0.5"))))
    raise AssertionError(f"{method} {path}: still {r.status_code} after 60 attempts")


def replicas_running() -> int:
    status = serve.status().applications["gabortex"].deployments["gabortex"]
    return status.replica_states.get("RUNNING", 0)


def test_the_same_bytes_as_the_single_process(cluster, single):
    with (
        httpx.Client(base_url=cluster, timeout=120) as r,
        httpx.Client(base_url=single, timeout=120) as s,
    ):
        seen: list[int] = []
        cases = [
            ("POST", "/v1/noise/points", {"json": POINTS}),
            ("POST", "/v1/texture", {"json": TEXTURE}),
            ("POST", "/v1/render", render_form(48, 32, 1, as_job=False)),
            ("GET", "/v1/info", {}),
        ]
        for method, path, kw in cases:
            want = send(s, method, path, seen, **kw)
            for _ in range(4):  # round robin: both replicas answer
                got = send(r, method, path, seen, **kw)
                assert got.status_code == want.status_code == 200, got.text
                assert got.headers["content-type"] == want.headers["content-type"]
                assert got.content == want.content, path
        bad = {"noise": {"frequency": -1.0}, "points": [[0, 0, 0]]}
        got, want = r.post("/v1/noise/points", json=bad), s.post("/v1/noise/points", json=bad)
        assert got.status_code == want.status_code == 422
        assert got.json() == want.json()


def test_a_job_is_answered_by_every_replica(cluster):
    seen: list[int] = []
    with httpx.Client(base_url=cluster, timeout=120) as c:
        job = send(c, "POST", "/v1/render", seen, **render_form(48, 32, 2, as_job=True)).json()
        with c.stream("GET", f"/v1/jobs/{job['id']}/events") as stream:
            lines = [line for line in stream.iter_lines() if line.startswith("data: ")]
        final = json.loads(lines[-1][len("data: ") :])
        assert final["state"] == "done", final
        # status read many times: each replica reads the same job from Redis
        states = {c.get(f"/v1/jobs/{job['id']}").json()["state"] for _ in range(6)}
        assert states == {"done"}
        result = c.get(f"/v1/jobs/{job['id']}/result")
        now = send(c, "POST", "/v1/render", seen, **render_form(48, 32, 2, as_job=False))
        assert result.status_code == 200 and result.content == now.content
        assert c.get(f"/v1/jobs/{job['id']}").status_code == 404


def replica_pids() -> list[int]:
    """The process ids of the deployment's replicas."""
    names = [
        n["name"]
        for n in ray.util.list_named_actors(all_namespaces=True)
        if n["name"].startswith("SERVE_REPLICA::gabortex")
    ]
    handles = [ray.get_actor(name, namespace="serve") for name in names]
    return ray.get([h.__ray_call__.remote(lambda self: os.getpid()) for h in handles], timeout=30)


def test_a_replica_killed_under_load(cluster, redis_server):
    """Bounded: 2 client threads, at most 40 s and 200 requests, loopback only; the replica
    killed is the one running a long job, which must be reported failed (replica-lost)."""
    with httpx.Client(base_url=cluster, timeout=120) as c:
        seen: list[int] = []
        long_job = send(c, "POST", "/v1/render", seen, **render_form(1024, 1024, 64, True))
        long_id = long_job.json()["id"]
        ref_points = send(c, "POST", "/v1/noise/points", seen, json=POINTS).content
        ref_render = send(c, "POST", "/v1/render", seen, **render_form(48, 32, 1, False)).content
    deadline, budget = time.monotonic() + 40.0, [200]
    statuses: list[int] = []
    problems: list[str] = []
    jobs = {"done": 0, "rerun": 0}
    lock = threading.Lock()

    def take() -> bool:
        with lock:
            budget[0] -= 1
            return budget[0] >= 0 and time.monotonic() < deadline

    def job_once(c: httpx.Client) -> str:
        job = send(c, "POST", "/v1/render", statuses, **render_form(48, 32, 4, True)).json()
        until = time.monotonic() + 60.0
        while time.monotonic() < until:
            st = send(c, "GET", f"/v1/jobs/{job['id']}", statuses).json()
            if st["state"] == "done":
                r = send(c, "GET", f"/v1/jobs/{job['id']}/result", statuses)
                if r.status_code != 200:
                    problems.append(f"job result {r.status_code}")
                return "done"
            if st["state"] == "failed":
                if not st["error"]["type"].endswith("/replica-lost"):
                    problems.append(f"job failed: {st['error']}")
                r = c.get(f"/v1/jobs/{job['id']}/result")  # frees it: its own 503, not retried
                if r.status_code != 503:
                    problems.append(f"failed job's result {r.status_code}")
                return "rerun"
            time.sleep(0.1)
        problems.append(f"job {job['id']} still {st['state']} after 60 s")
        return "lost"

    def loop(kind: int) -> None:
        with httpx.Client(base_url=cluster, timeout=120) as c:
            i = 0
            while take():
                i += 1
                step = (i + kind) % 3
                try:
                    if step == 0:
                        r = send(c, "POST", "/v1/noise/points", statuses, json=POINTS)
                        if r.status_code != 200 or r.content != ref_points:
                            problems.append(f"points {r.status_code}")
                    elif step == 1:
                        r = send(c, "POST", "/v1/render", statuses, **render_form(48, 32, 1, False))
                        if r.status_code != 200 or r.content != ref_render:
                            problems.append(f"render {r.status_code}")
                    else:
                        outcome = job_once(c)
                        while outcome == "rerun":  # a lost job is submitted again
                            jobs["rerun"] += 1
                            outcome = job_once(c)
                        jobs["done"] += outcome == "done"
                except httpx.TransportError as exc:
                    problems.append(f"transport error {exc!r}")

    threads = [threading.Thread(target=loop, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    time.sleep(6.0)
    pids = replica_pids()
    assert len(pids) == 2, pids
    worker = redis_server.client.hget(f"ray:job:{long_id}", "worker").decode()
    owner = int(worker.rsplit(":", 1)[1])
    assert owner in pids
    os.kill(owner, signal.SIGKILL)  # the replica running the long job, mid-loop
    t_kill = time.monotonic()
    for t in threads:
        t.join(150)
    assert not any(t.is_alive() for t in threads)
    assert not problems, problems
    assert set(statuses) <= {200, 202, *RETRYABLE}, ODD
    assert jobs["done"] >= 1
    # the long job of the killed replica: reported failed, with the reason, not running
    with httpx.Client(base_url=cluster, timeout=120) as c:
        while True:
            st = send(c, "GET", f"/v1/jobs/{long_id}", []).json()
            if st["state"] != "running" or time.monotonic() - t_kill > 60:
                break
            time.sleep(0.2)
        assert st["state"] == "failed" and st["error"]["status"] == 503, st
        assert st["error"]["type"].endswith("/replica-lost")
        r = c.get(f"/v1/jobs/{long_id}/result")  # the job's own 503, once
        assert r.status_code == 503 and "start the job again" in r.json()["detail"]
    # the deployment comes back to two healthy replicas, and both answer
    until = time.monotonic() + 120.0
    while replicas_running() < 2 and time.monotonic() < until:
        time.sleep(1.0)
    assert replicas_running() == 2
    with httpx.Client(base_url=cluster, timeout=120) as c:
        for _ in range(4):
            r = send(c, "POST", "/v1/noise/points", [], json=POINTS)
            assert r.status_code == 200 and r.content == ref_points
    print(f"ray fault loop: {len(statuses)} answers {sorted(set(statuses))}, jobs {jobs}")

"""Load-balancer check: the integration suite and a request loop through the balancer
while one replica is stopped and started again by someone else (test-in-containers.sh).

GABORTEX_URL is the balancer, GABORTEX_REPLICAS the replicas' own URLs (the first is the
one that gets restarted). The check:

1. every replica answers each reference request with the same bytes;
2. a loop of requests through the balancer (two at a time) runs until the first replica
   has been seen down and ready again and the loop has gone on for a while after, bounded
   by --timeout; meanwhile the pytest suite runs against the balancer again and again
   until the replica is back (so that runs overlap its stop and its start), then once more;
3. every answer in the loop is 200 with the reference bytes, or a retryable 503 with a
   problem+json body; any other status or a failed connection fails the check; the loop
   also runs renders as jobs (GABORTEX_SHARED_JOBS=1: the replicas share a Redis job
   store), followed through the balancer to their result: each ends done with the
   reference bytes, or failed with `replica-lost` (its replica stopped) and is then
   submitted again; a job still unfinished after 120 s fails the check;
4. the restarted replica answers with the reference bytes again (values after a restart
   equal values before).

Prints one line `lb_check: PASS ...` or `lb_check: FAIL ...`; exit status 0 on a pass.
"""

from __future__ import annotations

import argparse
import collections
import io
import json
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import trimesh

NOISE = {"frequency": 6.0, "impulses": 8.0, "seed": 21}


def _npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(arr))
    return buf.getvalue()


POINTS = _npy(np.random.default_rng(1).uniform(-2.0, 2.0, (2000, 3)))
REQUESTS = {
    "points": lambda c: c.post(
        "/v1/noise/points",
        files={
            "params": (None, json.dumps({"noise": NOISE}), "application/json"),
            "points": ("p.npy", POINTS, "application/x-npy"),
        },
        headers={"accept": "application/x-npy"},
    ),
    "texture": lambda c: c.post(
        "/v1/texture", json={"noise": NOISE, "width": 64, "height": 64, "format": "png"}
    ),
}


BALL = trimesh.creation.icosphere(2).export(file_type="ply")
RENDER = {"noise": NOISE, "camera": {"width": 48, "height": 32}, "spp": 1}
SHARED_JOBS = os.environ.get("GABORTEX_SHARED_JOBS") == "1"
REQUESTS["render"] = lambda c: c.post(
    "/v1/render", files={"mesh": ("ball.ply", BALL)}, data={"params": json.dumps(RENDER)}
)


def run_job(c: httpx.Client, ref: bytes) -> str:
    """One render as a job through the balancer: "done" (the reference bytes), "rerun"
    (its replica stopped: reported failed, replica-lost), or what went wrong."""
    params = json.dumps({**RENDER, "async": True})
    for _ in range(60):
        r = c.post("/v1/render", files={"mesh": ("ball.ply", BALL)}, data={"params": params})
        if r.status_code != 503:
            break
        time.sleep(0.5)
    if r.status_code != 202:
        return f"job POST {r.status_code} {r.content[:200]!r}"
    path = f"/v1/jobs/{r.json()['id']}"
    until = time.monotonic() + 120.0
    while time.monotonic() < until:
        r = c.get(path)
        if r.status_code == 503:  # a replica stopping or starting: retried
            time.sleep(0.5)
            continue
        if r.status_code != 200:
            return f"job GET {r.status_code} {r.content[:200]!r}"
        st = r.json()
        if st["state"] == "done":
            for _ in range(60):
                res = c.get(path + "/result")
                if res.status_code != 503:
                    break
                time.sleep(0.5)
            ok = res.status_code == 200 and res.content == ref
            return "done" if ok else f"job result {res.status_code}"
        if st["state"] == "failed":
            c.get(path + "/result")  # frees it
            lost = (st.get("error") or {}).get("type", "").endswith("/replica-lost")
            return "rerun" if lost else f"job failed {st.get('error')}"
        time.sleep(0.2)
    return f"job {path} unfinished after 120 s"


def reference(url: str) -> dict[str, bytes]:
    with httpx.Client(base_url=url, timeout=60.0) as c:
        out = {}
        for name, request in REQUESTS.items():
            r = request(c)
            r.raise_for_status()
            out[name] = r.content
        return out


def replica_state(url: str) -> str:
    try:
        r = httpx.get(url + "/readyz", timeout=2.0)
    except httpx.TransportError:
        return "down"
    return "ready" if r.status_code == 200 else "loading"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timeout", type=float, default=240.0)
    parser.add_argument("--after", type=float, default=5.0, help="loop seconds after return")
    args = parser.parse_args(argv)
    lb = os.environ["GABORTEX_URL"]
    replicas = os.environ["GABORTEX_REPLICAS"].split()
    ref = reference(replicas[0])
    for url in replicas[1:]:
        if reference(url) != ref:
            print(f"lb_check: FAIL replicas {replicas[0]} and {url} disagree", flush=True)
            return 1

    counts: collections.Counter = collections.Counter()
    failures: list[str] = []
    stop = threading.Event()
    lock = threading.Lock()

    def loop(worker: int) -> None:
        names = list(REQUESTS) + (["job"] if SHARED_JOBS else [])
        k = worker
        with httpx.Client(base_url=lb, timeout=120.0) as c:
            while not stop.is_set():
                name = names[k % len(names)]
                k += 1
                if name == "job":
                    try:
                        outcome = run_job(c, ref["render"])
                        while outcome == "rerun":  # its replica stopped: submitted again
                            with lock:
                                counts["job-rerun"] += 1
                            outcome = run_job(c, ref["render"])
                    except httpx.TransportError as exc:
                        outcome = f"job: {exc!r}"
                    with lock:
                        if outcome == "done":
                            counts["job"] += 1
                        else:
                            failures.append(outcome)
                    continue
                try:
                    r = REQUESTS[name](c)
                except httpx.TransportError as exc:
                    with lock:
                        failures.append(f"{name}: {exc!r}")
                    continue
                with lock:
                    if r.status_code == 200 and r.content == ref[name]:
                        counts["200"] += 1
                    elif r.status_code == 503 and r.headers.get("content-type", "").startswith(
                        "application/problem+json"
                    ):
                        counts["503"] += 1
                    else:
                        failures.append(f"{name}: {r.status_code} {r.content[:200]!r}")

    def suite(tag: str) -> int:
        cmd = [sys.executable, "-m", "pytest", "-q", "-ra", "-p", "no:cacheprovider"]
        proc = subprocess.run([*cmd, "tests/integration"], capture_output=True, text=True)
        tail = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
        print(f"lb_check: suite ({tag}): exit {proc.returncode}: {tail}", flush=True)
        if proc.returncode:
            print(proc.stdout[-4000:], proc.stderr[-2000:], flush=True)
        return proc.returncode

    back = threading.Event()

    def suites_during() -> int:
        worst, k = 0, 0
        while not back.is_set() and not stop.is_set():
            k += 1
            worst = max(worst, suite(f"run {k}, during the restart"))
        return worst

    t0 = time.monotonic()
    pool = ThreadPoolExecutor(2)
    loops = [pool.submit(loop, w) for w in range(2)]
    print("lb_check: loop running", flush=True)  # the driver's cue to stop a replica
    suite_during = ThreadPoolExecutor(1).submit(suites_during)
    seen = []
    returned_at = None
    while time.monotonic() - t0 < args.timeout:
        state = replica_state(replicas[0])
        if not seen or seen[-1] != state:
            seen.append(state)
            print(f"lb_check: {replicas[0]} {state} at {time.monotonic() - t0:.1f} s", flush=True)
        if returned_at is None and "down" in seen and seen[-1] == "ready":
            returned_at = time.monotonic()
            back.set()
        if returned_at is not None and time.monotonic() - returned_at > args.after:
            if suite_during.done():
                break
        time.sleep(0.25)
    stop.set()
    for f in loops:
        f.result()
    during = suite_during.result()
    after = suite("after the restart")
    restarted_same = returned_at is not None and reference(replicas[0]) == ref
    ok = (
        returned_at is not None
        and not failures
        and counts["200"] > 0
        and (counts["job"] > 0 or not SHARED_JOBS)
        and during == 0
        and after == 0
        and restarted_same
    )
    print(
        f"lb_check: {'PASS' if ok else 'FAIL'} requests 200={counts['200']} "
        f"retryable-503={counts['503']} jobs={counts['job']} "
        f"jobs-rerun={counts['job-rerun']} failed={len(failures)}; replica states {seen}; "
        f"suite during={during} after={after}; restarted replica same bytes={restarted_same}",
        flush=True,
    )
    for line in failures[:20]:
        print("lb_check: failure", line, flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

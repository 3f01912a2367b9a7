"""Requests/s of a small render through Ray Serve with 1 and 2 replicas, and the latency
the Ray proxy adds against the single process (`gabortex-server`).

Starts a local Ray cluster (2 CPUs), deploys `service.serve_app` with a fixed replica
count, and for each count posts the same small render (64 x 48, 1 spp, PNG, icosphere 2)
from `--clients` threads for `--seconds`; then sequential requests, one at a time, against
the Ray proxy (1 replica) and against `gabortex-server` on the same machine, for the
median latency of each. Every answer must be 200 with the reference bytes. On a shared
machine the figures move with the load: run it on a quiet one, and quote medians.

Usage: python benchmarks/bench_ray_serve.py [--seconds 15] [--clients 4] [--sequential 40]
       [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import threading
import time

import httpx
import trimesh

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "scaleout"))
from scale_helpers import Server, free_port  # noqa: E402

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
PARAMS = {"noise": NOISE, "camera": {"width": 64, "height": 48}, "spp": 1}


def render(client: httpx.Client, mesh: bytes) -> httpx.Response:
    files = {"mesh": ("ball.ply", mesh)}
    return client.post("/v1/render", files=files, data={"params": json.dumps(PARAMS)})


def throughput(url: str, mesh: bytes, ref: bytes, clients: int, seconds: float) -> float:
    """Renders/s answered 200 with the reference bytes by `clients` threads."""
    done, bad, stop = [0], [], time.monotonic() + seconds

    def loop():
        with httpx.Client(base_url=url, timeout=120) as c:
            while time.monotonic() < stop:
                r = render(c, mesh)
                if r.status_code == 200 and r.content == ref:
                    done[0] += 1
                else:
                    bad.append(r.status_code)

    t0 = time.monotonic()
    threads = [threading.Thread(target=loop) for _ in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not bad, bad
    return done[0] / (time.monotonic() - t0)


def latencies(url: str, mesh: bytes, n: int) -> list[float]:
    out = []
    with httpx.Client(base_url=url, timeout=120) as c:
        render(c, mesh)
        for _ in range(n):
            t0 = time.perf_counter()
            r = render(c, mesh)
            out.append(time.perf_counter() - t0)
            assert r.status_code == 200
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--sequential", type=int, default=40)
    ap.add_argument("--out")
    args = ap.parse_args()

    import ray
    from ray import serve

    from service import serve_app

    env = {
        "GABORTEX_DEVICE": "cpu",
        "GABORTEX_WORKERS": "1",
        "GABORTEX_RAY_NUM_CPUS": "1",
        "WARP_CACHE_PATH": os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warp_cache")),
        "RAY_SERVE_HTTP_PROXY_CALLBACK_IMPORT_PATH": serve_app.PROXY_CALLBACK,
    }
    os.environ.update(env)
    mesh = trimesh.creation.icosphere(2).export(file_type="ply")
    results: dict = {"clients": args.clients, "seconds": args.seconds, "cpus": os.cpu_count()}

    single = Server({k: v for k, v in env.items() if k.startswith("GABORTEX")})
    single.wait_ready()
    with httpx.Client(base_url=single.url, timeout=120) as c:
        ref = render(c, mesh).content
    results["single_rps"] = throughput(single.url, mesh, ref, args.clients, args.seconds)
    single_lat = latencies(single.url, mesh, args.sequential)

    port = free_port()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    serve.start(http_options={"host": "127.0.0.1", "port": port})
    url = f"http://127.0.0.1:{port}"
    try:
        for replicas in (1, 2):
            serve.run(serve_app.build({"num_replicas": replicas}), name="gabortex")
            rps = throughput(url, mesh, ref, args.clients, args.seconds)
            results[f"ray_{replicas}_rps"] = rps
            if replicas == 1:
                ray_lat = latencies(url, mesh, args.sequential)
    finally:
        serve.shutdown()
        ray.shutdown()
        single.stop()
    med_s, med_r = statistics.median(single_lat), statistics.median(ray_lat)
    results.update(
        single_median_ms=1000 * med_s,
        ray_median_ms=1000 * med_r,
        proxy_added_ms=1000 * (med_r - med_s),
        load_avg_at_end=os.getloadavg(),
    )
    for k, v in results.items():
        print(f"{k}: {v:.2f}" if isinstance(v, float) else f"{k}: {v}")
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()

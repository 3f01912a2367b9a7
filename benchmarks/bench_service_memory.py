"""Peak RSS and throughput of the service for one large .npy request (default 4 M points).

Starts `gabortex-server` (a real uvicorn process) on a free port, waits for readiness,
resets the server's peak-RSS counter (Linux `clear_refs`), posts the points as a multipart
.npy upload (`--body multipart`) or as one raw .npy body (`--body npy`: the points, or with
--filtered one structured array of points and footprints), asking for an .npy answer, and
reports:

- the server's RSS before the request and its peak during it (VmHWM), and the growth
  relative to request + response bytes (the issue's aim: a few times);
- the request's wall time and points/s (best of --repeat), next to the core's own
  `GaborNoise.evaluate` throughput in this process on the same device (service overhead).

Usage: python benchmarks/bench_service_memory.py [--points 4000000] [--filtered]
       [--dtype float32|float64] [--device cpu] [--repeat 2] [--body multipart|npy]
       [--tree PATH: time that checkout's server with this client]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import pathlib
import socket
import subprocess
import sys
import threading
import time

import httpx
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
MiB = 1024 * 1024


def status_kib(pid: int, key: str) -> int:
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(device: str, tree: pathlib.Path = ROOT) -> tuple[subprocess.Popen, str]:
    """A `gabortex-server` on a free port, serving `tree`'s service (this checkout unless
    told: another tree's server can be timed with this benchmark's client)."""
    port = free_port()
    env = {
        **os.environ,
        "GABORTEX_DEVICE": device,
        "WARP_CACHE_PATH": os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warp_cache")),
    }
    if tree != ROOT:  # that tree's packages first; run from it
        env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")])
    script = pathlib.Path(sys.executable).with_name("gabortex-server")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "service"]
    proc = subprocess.Popen(
        [*cmd, "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"],
        cwd=tree,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return proc, f"http://127.0.0.1:{port}"


def as_pieces(request: httpx.Request) -> dict:
    """httpx keyword arguments sending `request`'s built body in 1 MiB views with its
    Content-Length: httpcore's sync socket writes copy the rest of a whole-bytes body after
    every send, which made a 144 MB body take ~1.5 s of the client's time on loopback (the
    figures before 2026-12-16 include it)."""
    body = request.read()
    view = memoryview(body)
    headers = {
        k: v for k, v in request.headers.items() if k.lower() not in ("host", "content-length")
    }
    headers["content-length"] = str(len(body))
    pieces = [view[k : k + MiB] for k in range(0, len(view), MiB)]
    return {"content": pieces, "headers": headers, "params": request.url.params}


def wait_ready(client: httpx.Client, proc: subprocess.Popen, limit_s: float = 600) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        if proc.poll() is not None:
            raise RuntimeError("server exited")
        try:
            if client.get("/readyz").status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise TimeoutError("server not ready")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=4_000_000)
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    parser.add_argument("--filtered", action="store_true", help="send a footprint too")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeat", type=int, default=2, help="best of this many timings")
    parser.add_argument("--body", default="multipart", choices=["multipart", "npy"])
    parser.add_argument(
        "--tree", type=pathlib.Path, default=ROOT, help="the checkout whose server is timed"
    )
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    points = rng.uniform(-4.0, 4.0, (args.points, 3)).astype(args.dtype)
    parts = {}
    arrays = [("points", points)] + (
        [("footprint", np.tile(0.01 * np.eye(3, 2, dtype=args.dtype), (args.points, 1, 1)))]
        if args.filtered
        else []
    )
    for name, arr in arrays:
        buf = io.BytesIO()
        np.save(buf, arr)
        parts[name] = (name + ".npy", buf.getvalue(), "application/x-npy")
    params = json.dumps({"noise": {}, "mode": "solid"})
    if args.body == "npy":  # one .npy: the points, or records of points and footprints
        records = points
        if args.filtered:
            records = np.empty(args.points, [(k, a.dtype, a.shape[1:]) for k, a in arrays])
            for k, a in arrays:
                records[k] = a
        buf = io.BytesIO()
        np.save(buf, records)
        raw = buf.getvalue()
        del records
        request = {
            "content": raw,
            "params": {"params": params},
            "headers": {"accept": "application/x-npy", "content-type": "application/x-npy"},
        }
        request_bytes = len(raw)
    else:
        request = {
            "data": {"params": params},
            "files": parts,
            "headers": {"accept": "application/x-npy"},
        }
        request_bytes = sum(len(p[1]) for p in parts.values())
    response_bytes = 4 * args.points + 128
    request = as_pieces(httpx.Request("POST", "http://x/v1/noise/points", **request))

    proc, url = start_server(args.device, args.tree.resolve())
    try:
        with httpx.Client(base_url=url, timeout=600) as client:
            wait_ready(client, proc)
            pid = proc.pid
            # a small request first, so that lazily imported code is resident
            client.post("/v1/noise/points", json={"points": [[0.0, 0.0, 0.0]]})
            base_kib = status_kib(pid, "VmRSS")
            pathlib.Path(f"/proc/{pid}/clear_refs").write_text("5")  # reset VmHWM
            peak = {"kib": base_kib}
            done = threading.Event()

            def sample():  # VmHWM is exact; sampling only guards kernels without clear_refs
                while not done.wait(0.05):
                    peak["kib"] = max(peak["kib"], status_kib(pid, "VmRSS"))

            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            t0 = time.perf_counter()
            r = client.post("/v1/noise/points", **request)
            wall = time.perf_counter() - t0
            done.set()
            sampler.join()
            hwm_kib = max(status_kib(pid, "VmHWM"), peak["kib"])
            r.raise_for_status()
            values = np.load(io.BytesIO(r.content))
            assert values.shape == (args.points,) and values.dtype == np.float32
            stages = r.headers.get("x-gabortex-timings")  # the server's split, where it has one
            for _ in range(args.repeat - 1):  # best of several: this box may be shared
                t0 = time.perf_counter()
                again = client.post("/v1/noise/points", **request)
                seconds = time.perf_counter() - t0
                again.raise_for_status()
                if seconds < wall:
                    wall, stages = seconds, again.headers.get("x-gabortex-timings")
    finally:
        proc.terminate()
        proc.wait(30)

    # the core alone, same device, same points: the service's overhead is the difference
    from warp_kernels import GaborNoise, gabor

    gabor.load(args.device)
    fp = None
    if args.filtered:
        fp = np.tile(0.01 * np.eye(3, 2), (args.points, 1, 1))
    core_s = float("inf")
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        direct = GaborNoise().evaluate(points, footprint=fp, device=args.device)
        core_s = min(core_s, time.perf_counter() - t0)
    same = bool(np.array_equal(direct, values))

    growth = (hwm_kib - base_kib) * 1024
    print(
        f"device: {args.device}, cores: {os.cpu_count()}, points: {args.points:,} "
        f"({args.dtype}{', filtered' if args.filtered else ''})"
    )
    print(f"request body ({args.body}):  {request_bytes / MiB:8.1f} MiB")
    print(f"response (.npy float32):  {response_bytes / MiB:8.1f} MiB")
    print(f"server RSS before:        {base_kib / 1024:8.1f} MiB")
    print(f"server peak RSS:          {hwm_kib / 1024:8.1f} MiB")
    print(
        f"peak growth:              {growth / MiB:8.1f} MiB = "
        f"{growth / (request_bytes + response_bytes):.2f} x (request + response)"
    )
    print(f"request wall time:        {wall:8.2f} s  -> {args.points / wall / 1e6:.3f} M points/s")
    if stages:  # X-Gabortex-Timings of that request: upload, parse, check, evaluate, encode
        split = ", ".join(f"{k} {v * 1e3:.1f}" for k, v in json.loads(stages).items())
        print(f"server stages (ms):       {split}")
    print(
        f"core evaluate alone:      {core_s:8.2f} s  -> {args.points / core_s / 1e6:.3f} M points/s"
    )
    print(f"values equal to the core: {same}")


if __name__ == "__main__":
    main()

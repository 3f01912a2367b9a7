"""Server CPU and wall time to receive large bodies, uvicorn's h11 protocol against its
httptools one, side by side in one run; then where a points request's server time goes.

For each protocol (`GABORTEX_HTTP_PROTOCOL`) a `gabortex-server` is started and sent:

- the raw `.npy` body of `POST /v1/noise/points` for `--points` float32 points (4 M:
  ~46 MiB; `--filtered` adds the footprints as records: ~137 MiB), and
- a multipart PLY upload of `--ply-mb` MB as `POST /v1/render` sends it,

each to a path that answers 404 before reading the body, so the server reads and drops
the whole body (`DrainRefusedBody`) through the protocol and the ASGI middlewares: the cost
of receiving alone, with no parse or evaluation. The server's own CPU seconds (its
threads' run times, from /proc/<pid>/task/*/schedstat) are read around each request, so
the client's work does not count; best of `--repeat`.

Then one full `POST /v1/noise/points` (`--full-points` points, .npy in and out) on each
protocol: wall, server CPU, the app's time from `Server-Timing`, and in this process the
parse (`np.load`), the core evaluation (`GaborNoise.evaluate`) and the encode (`np.save`)
of the same points, so that what the server spends beyond the receive is split.

Usage: python benchmarks/bench_http_protocol.py [--points 4000000] [--filtered]
       [--ply-mb 25] [--full-points 1000000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import pathlib
import time

import httpx
import numpy as np
from bench_service_memory import MiB, as_pieces, start_server, wait_ready


def server_cpu_s(pid: int) -> float:
    """CPU seconds run by process `pid`'s threads: the sum of their schedstat run times (in
    ns; /proc/<pid>/stat counts in clock ticks of 10 ms, too coarse for a 25 MB body).
    A thread that has exited drops out of the sum; the server's threads live as long as it."""
    total_ns = 0
    for task in pathlib.Path(f"/proc/{pid}/task").iterdir():
        try:
            total_ns += int((task / "schedstat").read_text().split()[0])
        except (FileNotFoundError, ProcessLookupError):
            continue  # the thread ended between the listing and the read
    return total_ns / 1e9


def npy_body(n: int, filtered: bool) -> bytes:
    rng = np.random.default_rng(0)
    points = rng.uniform(-4.0, 4.0, (n, 3)).astype(np.float32)
    records = points
    if filtered:
        records = np.empty(n, [("points", np.float32, (3,)), ("footprint", np.float32, (3, 2))])
        records["points"] = points
        records["footprint"] = 0.01 * np.eye(3, 2, dtype=np.float32)
    buf = io.BytesIO()
    np.save(buf, records)
    return buf.getvalue()


def ply_upload(mb: float) -> httpx.Request:
    """A binary PLY of ~`mb` MB (vertices only: the receive does not look inside)."""
    n = int(mb * 1e6 / 12)
    head = f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n"
    head += "property float x\nproperty float y\nproperty float z\nend_header\n"
    data = head.encode() + np.random.default_rng(1).random((n, 3), np.float32).tobytes()
    files = {"mesh": ("mesh.ply", data, "application/octet-stream")}
    return httpx.Request("POST", "http://x/v1/none", files=files, data={"params": "{}"})


def timed(client: httpx.Client, pid: int, path: str, request: dict, repeat: int):
    """(best wall s, best server CPU s, last response) of `repeat` posts."""
    wall = cpu = float("inf")
    for _ in range(repeat):
        c0, t0 = server_cpu_s(pid), time.perf_counter()
        r = client.post(path, **request)
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, server_cpu_s(pid) - c0)
    return wall, cpu, r


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=4_000_000)
    parser.add_argument("--filtered", action="store_true", help="records with footprints")
    parser.add_argument("--ply-mb", type=float, default=25.0)
    parser.add_argument("--full-points", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--protocols", default="h11,httptools")
    args = parser.parse_args()

    raw = npy_body(args.points, args.filtered)
    npy_req = as_pieces(
        httpx.Request(
            "POST", "http://x/v1/none", content=raw, headers={"content-type": "application/x-npy"}
        )
    )
    ply_req = as_pieces(ply_upload(args.ply_mb))
    ply_bytes = int(ply_req["headers"]["content-length"])
    full_raw = npy_body(args.full_points, False)
    full_req = as_pieces(
        httpx.Request(
            "POST",
            "http://x/v1/noise/points",
            content=full_raw,
            params={"params": json.dumps({"noise": {}, "mode": "solid"})},
            headers={"accept": "application/x-npy", "content-type": "application/x-npy"},
        )
    )
    results = {}
    for protocol in args.protocols.split(","):
        os.environ["GABORTEX_HTTP_PROTOCOL"] = protocol
        os.environ["GABORTEX_MAX_BODY_BYTES"] = str(max(len(raw), ply_bytes) + MiB)
        proc, url = start_server("cpu")
        try:
            with httpx.Client(base_url=url, timeout=600) as client:
                wait_ready(client, proc)
                client.post("/v1/noise/points", json={"points": [[0.0, 0.0, 0.0]]})
                row = {}
                for name, req, size in (("npy", npy_req, len(raw)), ("ply", ply_req, ply_bytes)):
                    wall, cpu, r = timed(client, proc.pid, "/v1/none", req, args.repeat)
                    assert r.status_code == 404, r.status_code
                    row[name] = {"bytes": size, "wall_s": wall, "server_cpu_s": cpu}
                wall, cpu, r = timed(client, proc.pid, "/v1/noise/points", full_req, 1)
                r.raise_for_status()
                app_ms = float(r.headers["server-timing"].split("dur=")[1])
                row["full"] = {"wall_s": wall, "server_cpu_s": cpu, "app_s": app_ms / 1e3}
                results[protocol] = row
        finally:
            proc.terminate()
            proc.wait(30)

    from warp_kernels import GaborNoise, gabor

    gabor.load("cpu")
    t0 = time.perf_counter()
    pts = np.load(io.BytesIO(full_raw))
    parse_s = time.perf_counter() - t0
    noise = GaborNoise()
    noise.evaluate(pts[:1000], device="cpu")
    t0 = time.perf_counter()
    values = noise.evaluate(pts, device="cpu")
    evaluate_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    np.save(io.BytesIO(), values.astype(np.float32))
    encode_s = time.perf_counter() - t0

    print(
        f"bodies: npy {len(raw) / MiB:.1f} MiB ({args.points} points), ply {ply_bytes / 1e6:.1f} MB"
    )
    print(
        f"{'protocol':10} {'body':5} {'wall s':>8} {'cpu s':>8} "
        f"{'MiB/s cpu':>10} {'MiB/s wall':>10}"
    )
    for protocol, row in results.items():
        for name in ("npy", "ply"):
            m = row[name]
            print(
                f"{protocol:10} {name:5} {m['wall_s']:8.3f} {m['server_cpu_s']:8.3f} "
                f"{m['bytes'] / MiB / max(m['server_cpu_s'], 1e-9):10.0f} "
                f"{m['bytes'] / MiB / m['wall_s']:10.0f}"
            )
    if {"h11", "httptools"} <= results.keys():
        for name in ("npy", "ply"):
            a, b = results["h11"][name], results["httptools"][name]
            print(
                f"{name}: h11/httptools server CPU {a['server_cpu_s'] / b['server_cpu_s']:.2f}x, "
                f"wall {a['wall_s'] / b['wall_s']:.2f}x"
            )
    print(f"full POST /v1/noise/points, {args.full_points} points (.npy in and out):")
    for protocol, row in results.items():
        f = row["full"]
        print(
            f"  {protocol:10} wall {f['wall_s']:.3f} s, server CPU {f['server_cpu_s']:.3f} s, "
            f"Server-Timing app {f['app_s']:.3f} s"
        )
    print(
        f"  in-process, same points: parse {parse_s:.4f} s, evaluate {evaluate_s:.3f} s, "
        f"encode {encode_s:.4f} s"
    )
    print(
        json.dumps(
            {
                "protocols": results,
                "parse_s": parse_s,
                "evaluate_s": evaluate_s,
                "encode_s": encode_s,
            }
        )
    )


if __name__ == "__main__":
    main()

"""Server CPU and wall time to receive large bodies, uvicorn's h11 protocol against its
httptools one, side by side in one run (and one checkout's server against another's:
`--tree`); then where a points request's server time goes.

For each protocol (`GABORTEX_HTTP_PROTOCOL`) a `gabortex-server` is started and sent:

- `npy`: the raw `.npy` body of `POST /v1/noise/points` for `--points` float32 points
  (4 M: ~46 MiB; `--filtered` adds the footprints as records: ~137 MiB), and
- `ply`: a multipart PLY upload of `--ply-mb` MB as `POST /v1/render` sends it,

each to a path that answers 404 before reading the body, so the server reads and drops
the whole body (`DrainRefusedBody`) through the protocol and the ASGI middlewares: the cost
of receiving alone, with no parse or evaluation; and

- `route`: the same `.npy` body to `POST /v1/noise/points` itself, on a server whose
  `GABORTEX_MAX_POINTS` is below its count: the route reads it whole through the body
  middlewares (deadline, size limit) into its buffer, reads the `.npy` header and answers
  413 at the count check. The route's receive, without the evaluation.

The server's own CPU seconds (its threads' run times, from /proc/<pid>/task/*/schedstat)
are read around each request, so the client's work does not count; best of `--repeat`.

Then one full `POST /v1/noise/points` (`--full-points` points, `.npy` in and out, with
footprints under `--filtered`) on each protocol: wall, server CPU, the app's time from
`Server-Timing` and its stages from `X-Gabortex-Timings` (where the server sends them), and
in this process the parse (`np.load`), the core evaluation (`GaborNoise.evaluate`) and the
encode (`np.save`) of the same points, so that what the server spends beyond the receive
is split.

`--tree A --tree B --rounds 2` times the servers of two checkouts (an old one and this one)
in turn, A B A B, with the same client and bodies: before and after, alternated so that a
shared machine's load falls on both.

Usage: python benchmarks/bench_http_protocol.py [--points 4000000] [--filtered]
       [--ply-mb 25] [--full-points 1000000] [--repeat 3] [--protocols h11,httptools]
       [--tree PATH ...] [--rounds 1]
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
from bench_service_memory import ROOT, MiB, as_pieces, start_server, wait_ready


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


def stage_split(response: httpx.Response) -> dict:
    """The answer's `X-Gabortex-Timings` stages (none from a server that sends none)."""
    return json.loads(response.headers.get("x-gabortex-timings", "{}"))


def serve_and_time(tree, protocol, bodies, full_req, args) -> dict:
    """One server of `tree` on `protocol`: each body's best of `--repeat`, then the full
    points request."""
    os.environ["GABORTEX_HTTP_PROTOCOL"] = protocol
    os.environ["GABORTEX_MAX_BODY_BYTES"] = str(max(size for _, _, _, size in bodies) + MiB)
    os.environ["GABORTEX_MAX_POINTS"] = str(max(args.full_points, 1))
    proc, url = start_server("cpu", tree)
    try:
        with httpx.Client(base_url=url, timeout=600) as client:
            wait_ready(client, proc)
            client.post("/v1/noise/points", json={"points": [[0.0, 0.0, 0.0]]})
            row = {}
            for name, path, req, size in bodies:
                wall, cpu, r = timed(client, proc.pid, path, req, args.repeat)
                assert r.status_code == (413 if path == "/v1/noise/points" else 404), r.text
                row[name] = {"bytes": size, "wall_s": wall, "server_cpu_s": cpu}
            wall, cpu, r = timed(client, proc.pid, "/v1/noise/points", full_req, 1)
            r.raise_for_status()
            app_ms = float(r.headers["server-timing"].split("dur=")[1])
            row["full"] = {
                "wall_s": wall,
                "server_cpu_s": cpu,
                "app_s": app_ms / 1e3,
                "stages": stage_split(r),
            }
            return row
    finally:
        proc.terminate()
        proc.wait(30)


def in_process(full_raw: bytes) -> dict:
    """Parse, evaluate and encode of the full request's points in this process."""
    from warp_kernels import GaborNoise, gabor

    gabor.load("cpu")
    t0 = time.perf_counter()
    arr = np.load(io.BytesIO(full_raw))
    parse_s = time.perf_counter() - t0
    points, footprint = (
        (arr, None) if arr.dtype.names is None else (arr["points"], arr["footprint"])
    )
    noise = GaborNoise()
    noise.evaluate(points[:1000], device="cpu")
    t0 = time.perf_counter()
    values = noise.evaluate(points, footprint=footprint, device="cpu")
    evaluate_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    np.save(io.BytesIO(), values.astype(np.float32))
    encode_s = time.perf_counter() - t0
    return {"parse_s": parse_s, "evaluate_s": evaluate_s, "encode_s": encode_s}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--points", type=int, default=4_000_000, help="points of the npy body")
    parser.add_argument("--filtered", action="store_true", help="records with footprints")
    parser.add_argument("--ply-mb", type=float, default=25.0)
    parser.add_argument("--full-points", type=int, default=1_000_000, help="the full request's")
    parser.add_argument("--repeat", type=int, default=3, help="best of this many per body")
    parser.add_argument("--protocols", default="h11,httptools")
    parser.add_argument(
        "--tree",
        type=pathlib.Path,
        action="append",
        help="a checkout whose server is timed (repeat it: each in turn); this one by default",
    )
    parser.add_argument("--rounds", type=int, default=1, help="times through the trees, in turn")
    args = parser.parse_args()
    trees = [t.resolve() for t in args.tree or [ROOT]]
    if args.points <= args.full_points:
        parser.error("--points must exceed --full-points: the route body is refused at its count")

    raw = npy_body(args.points, args.filtered)
    npy_headers = {"content-type": "application/x-npy"}
    npy_req = as_pieces(httpx.Request("POST", "http://x/v1/none", content=raw, headers=npy_headers))
    route_req = as_pieces(
        httpx.Request("POST", "http://x/v1/noise/points", content=raw, headers=npy_headers)
    )
    ply_req = as_pieces(ply_upload(args.ply_mb))
    ply_bytes = int(ply_req["headers"]["content-length"])
    full_raw = npy_body(args.full_points, args.filtered)
    full_req = as_pieces(
        httpx.Request(
            "POST",
            "http://x/v1/noise/points",
            content=full_raw,
            params={"params": json.dumps({"noise": {}, "mode": "solid"})},
            headers={"accept": "application/x-npy", **npy_headers},
        )
    )
    bodies = [
        ("npy", "/v1/none", npy_req, len(raw)),
        ("ply", "/v1/none", ply_req, ply_bytes),
        ("route", "/v1/noise/points", route_req, len(raw)),
    ]
    runs = []  # (round, tree, protocol, row)
    for k in range(args.rounds):
        for tree in trees:
            for protocol in args.protocols.split(","):
                row = serve_and_time(tree, protocol, bodies, full_req, args)
                runs.append((k + 1, tree, protocol, row))
    here = in_process(full_raw)

    print(
        f"bodies: npy and route {len(raw) / MiB:.1f} MiB ({args.points} points"
        f"{', filtered' if args.filtered else ''}), ply {ply_bytes / 1e6:.1f} MB"
    )
    print(
        f"{'run':>3} {'tree':24} {'protocol':10} {'body':5} {'wall s':>8} {'cpu s':>8} "
        f"{'MiB/s cpu':>10} {'MiB/s wall':>10}"
    )
    for k, tree, protocol, row in runs:
        for name, *_ in bodies:
            m = row[name]
            print(
                f"{k:3} {str(tree)[-24:]:24} {protocol:10} {name:5} {m['wall_s']:8.3f} "
                f"{m['server_cpu_s']:8.3f} "
                f"{m['bytes'] / MiB / max(m['server_cpu_s'], 1e-9):10.0f} "
                f"{m['bytes'] / MiB / m['wall_s']:10.0f}"
            )
    by_key = {}
    for _, tree, protocol, row in runs:
        for name, *_ in bodies:
            by_key.setdefault((tree, name, protocol), []).append(row[name])
    for tree in trees:
        for name, *_ in bodies:
            got = {p: by_key.get((tree, name, p)) for p in ("h11", "httptools")}
            if all(got.values()):
                a = min(m["server_cpu_s"] for m in got["h11"])
                b = min(m["server_cpu_s"] for m in got["httptools"])
                print(f"{str(tree)[-24:]} {name}: h11/httptools server CPU {a / b:.2f}x")
    print(
        f"full POST /v1/noise/points, {args.full_points} points"
        f"{' with footprints' if args.filtered else ''} (.npy in and out):"
    )
    for k, tree, protocol, row in runs:
        f = row["full"]
        stages = ", ".join(f"{s} {v:.4f}" for s, v in f["stages"].items())
        print(
            f"  {k} {str(tree)[-24:]:24} {protocol:10} wall {f['wall_s']:.3f} s, server CPU "
            f"{f['server_cpu_s']:.3f} s, Server-Timing app {f['app_s']:.3f} s"
            + (f"; stages (s): {stages}" if stages else "")
        )
    print(
        f"  in-process, same points: parse {here['parse_s']:.4f} s, "
        f"evaluate {here['evaluate_s']:.3f} s, encode {here['encode_s']:.4f} s"
    )
    out = [
        {"round": k, "tree": str(tree), "protocol": protocol, **row}
        for k, tree, protocol, row in runs
    ]
    print(json.dumps({"runs": out, **here}))


if __name__ == "__main__":
    main()

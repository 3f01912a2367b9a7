"""End-to-end HTTP latency of `POST /v1/render` against a real uvicorn server.

Starts `gabortex-server` on a free port (device from --device), waits for readiness, then
posts an icosphere (binary PLY) for a filtered render (default 512 x 512, 1 spp, PNG),
`--repeat` times after one warm-up request, and reports:

- the median and min wall latency seen by the client (upload, parse, BVH, ray cast,
  noise, shade, encode, download);
- the median server-side split from the `X-Gabortex-Timings` header (decode, bvh_build,
  ray_cast, noise, shade, encode, and `request`: the time the handler spent in the
  scheduler and worker), and what is left for HTTP, multipart parsing and transfer;
- the same render as a job (`"async": true`: 202, events until done, result), and the
  library's own `render.render` in this process, for the service's overhead;
- the mesh stored once (`POST /v1/meshes`, timed) and the same render by its `mesh_id`
  (a JSON body: no upload, no decoding, no BVH build while the server holds it decoded),
  at once and as a job, checked to give the same image bytes.

Usage: python benchmarks/bench_http_render.py [--size 512] [--subdiv 5] [--spp 1]
       [--format png] [--repeat 5] [--device cpu] [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import httpx
import trimesh
from bench_service_memory import as_pieces, start_server, wait_ready

STAGES = (
    "upload",
    "decode",
    "estimate",
    "bvh_build",
    "ray_cast",
    "noise",
    "shade",
    "encode",
    "request",
    "app",
)
NOISE = {"frequency": 4.0, "impulses": 16.0, "seed": 1}


def post_render(client: httpx.Client, mesh: bytes | None, params: dict) -> tuple[bytes, dict]:
    """(image bytes, server timings) of one render of `mesh` (None: the stored mesh that
    `params["mesh_id"]` names, sent as JSON); a 202 (above the server's size threshold,
    or `async`) is followed through its events to the result."""
    if mesh is None:
        built = httpx.Request("POST", "http://x/v1/render", json=params)
    else:
        files = {"mesh": ("sphere.ply", mesh, "application/octet-stream")}
        built = httpx.Request(
            "POST", "http://x/v1/render", files=files, data={"params": json.dumps(params)}
        )
    r = client.post("/v1/render", **as_pieces(built))  # no quadratic send (bench_service_memory)
    r.raise_for_status()
    if r.status_code == 202:
        job = r.json()
        with client.stream("GET", f"/v1/jobs/{job['id']}/events") as stream:
            for line in stream.iter_lines():
                if line.startswith("event: done"):
                    break
        r = client.get(f"/v1/jobs/{job['id']}/result")
        r.raise_for_status()
    timings = json.loads(r.headers["x-gabortex-timings"])
    # Server-Timing: app;dur=<ms>, the time in the app from request in to response start
    for entry in r.headers.get("server-timing", "").split(","):
        name, _, dur = entry.strip().partition(";dur=")
        if name == "app" and dur:
            timings["app"] = float(dur) / 1e3
    return r.content, timings


def renders(client: httpx.Client, mesh: bytes | None, params: dict, repeat: int):
    """(the last image, each render's wall seconds, each stage's server seconds) of
    `repeat` renders (`post_render`)."""
    walls, server = [], {k: [] for k in STAGES}
    for _ in range(repeat):
        t0 = time.perf_counter()
        body, timings = post_render(client, mesh, params)
        walls.append(time.perf_counter() - t0)
        for k in STAGES:
            server[k].append(timings.get(k, 0.0))
    return body, walls, server


def store_mesh(client: httpx.Client, mesh: bytes) -> tuple[str, float]:
    """(the stored mesh's id, seconds its `POST /v1/meshes` took)."""
    files = {"mesh": ("sphere.ply", mesh, "application/octet-stream")}
    built = httpx.Request("POST", "http://x/v1/meshes", files=files)
    t0 = time.perf_counter()
    r = client.post("/v1/meshes", **as_pieces(built))
    seconds = time.perf_counter() - t0
    r.raise_for_status()
    return r.json()["id"], seconds


def as_job(client: httpx.Client, mesh: bytes | None, params: dict) -> float:
    """Seconds from POST to the result's last byte through the job routes."""
    t0 = time.perf_counter()
    post_render(client, mesh, {**params, "async": True})
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--subdiv", type=int, default=5, help="icosphere subdivisions")
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--format", default="png")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", help="also write the figures to this JSON file")
    args = ap.parse_args()

    sphere = trimesh.creation.icosphere(args.subdiv)
    mesh = sphere.export(file_type="ply")
    params = {
        "noise": NOISE,
        "camera": {"width": args.size, "height": args.size},
        "spp": args.spp,
        "format": args.format,
    }
    proc, url = start_server(args.device)
    try:
        with httpx.Client(base_url=url, timeout=600) as client:
            wait_ready(client, proc)
            device = client.get("/readyz").json()["device"]
            post_render(client, mesh, params)  # warm-up: first BVH, allocator
            body, walls, server = renders(client, mesh, params, args.repeat)
            job_walls = [as_job(client, mesh, params) for _ in range(max(1, args.repeat // 2))]
            mesh_id, store_s = store_mesh(client, mesh)
            by_id = {**params, "mesh_id": mesh_id}
            stored_body, stored_walls, stored_server = renders(client, None, by_id, args.repeat)
            if stored_body != body:
                raise SystemExit("a render of the stored mesh differs from its upload's")
            stored_jobs = [as_job(client, None, by_id) for _ in range(max(1, args.repeat // 2))]
            client.delete(f"/v1/meshes/{mesh_id}").raise_for_status()
    finally:
        proc.terminate()
        proc.wait(30)

    from service.bodies import meshes
    from warp_kernels import GaborNoise, render
    from warp_kernels.camera import frame_mesh

    uploaded = meshes.read_mesh(mesh, "ply", 10**9, 10**9)  # as the server reads it
    lib = []
    for _ in range(max(1, args.repeat // 2) + 1):
        t0 = time.perf_counter()
        render.render(
            uploaded.vertices,
            uploaded.faces,
            GaborNoise(**NOISE),
            frame_mesh(uploaded.vertices, args.size, args.size),
            spp=args.spp,
            vertex_normals=uploaded.normals,
            device=args.device,
        )
        lib.append(time.perf_counter() - t0)

    med = statistics.median
    wall = med(walls)
    print(
        f"device {device}; icosphere({args.subdiv}) {len(sphere.faces)} faces, "
        f"{len(mesh) / 1e6:.2f} MB PLY; {args.size}x{args.size} spp {args.spp} "
        f"{args.format} ({len(body) / 1e3:.0f} kB); {args.repeat} requests"
    )
    print(f"HTTP latency: median {wall * 1e3:.1f} ms, min {min(walls) * 1e3:.1f} ms")
    print(
        "server-side (median ms): " + ", ".join(f"{k} {med(server[k]) * 1e3:.1f}" for k in STAGES)
    )
    in_handler = sum(med(server[k]) for k in ("upload", "decode", "estimate", "request"))
    print(
        "in the app besides upload, decode, estimate and the work (checks, camera, "
        f"admission): {(med(server['app']) - in_handler) * 1e3:.1f} ms"
    )
    print(f"HTTP outside the app (client, transfer): {(wall - med(server['app'])) * 1e3:.1f} ms")
    print(f"as a job (POST, events, result): median {med(job_walls) * 1e3:.1f} ms")
    print(f"library render.render in-process: median {med(lib[1:] or lib) * 1e3:.1f} ms")
    print(
        f"stored mesh: POST /v1/meshes {store_s * 1e3:.1f} ms once; then by mesh_id: HTTP "
        f"median {med(stored_walls) * 1e3:.1f} ms, min {min(stored_walls) * 1e3:.1f} ms "
        f"({wall / med(stored_walls):.2f}x faster than uploading it); as a job median "
        f"{med(stored_jobs) * 1e3:.1f} ms"
    )
    print(
        "stored mesh, server-side (median ms): "
        + ", ".join(f"{k} {med(stored_server[k]) * 1e3:.1f}" for k in STAGES)
    )
    if args.out:
        figures = {
            "device": device,
            "faces": len(sphere.faces),
            "mesh_bytes": len(mesh),
            "size": args.size,
            "spp": args.spp,
            "format": args.format,
            "image_bytes": len(body),
            "requests": args.repeat,
            "http_median_s": wall,
            "http_min_s": min(walls),
            "server_median_s": {k: med(server[k]) for k in STAGES},
            "job_median_s": med(job_walls),
            "library_median_s": med(lib[1:] or lib),
            "stored": {
                "store_s": store_s,
                "http_median_s": med(stored_walls),
                "http_min_s": min(stored_walls),
                "server_median_s": {k: med(stored_server[k]) for k in STAGES},
                "job_median_s": med(stored_jobs),
            },
        }
        with open(args.out, "w") as f:
            json.dump(figures, f, indent=2)


if __name__ == "__main__":
    main()

"""Where the host's time goes in `POST /v1/noise/points` for a large .npy upload, per stage,
without the noise kernel (whose share a GPU makes small): the request body's parsing
(multipart as Starlette's form parser does it, spooling each part and `np.load`
copying it back, against `service/bodies/points.py`: the body read once into one buffer, split
by python-multipart in place and the arrays viewed; and the raw application/x-npy body),
the route's array checks, and the .npy answer.

The structured body (one `.npy` of records with `points` and `footprint` fields) is
timed beside them, and the work budget's probe (`cost.plan_chunks`: its three small
`evaluate` calls with the core's fixed cost per call, which `--device` sets).

Medians of process CPU seconds (a shared machine disturbs them less than wall-clock time).
The body arrives in 64 KiB pieces, as uvicorn hands them on.

With --server, a real `gabortex-server` (uvicorn, h11) on --device receives each body
whole: the last point is NaN, so that the answer is a 422 after the body is received,
parsed and checked, and no noise is evaluated: wall seconds of client + server (one
machine), best of three.

    python benchmarks/bench_points_host.py [--points 4000000] [--filtered] [--device cpu]
        [--server]
"""

from __future__ import annotations

import argparse
import asyncio
import io
import os
import statistics
import sys
import time

import httpx
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from starlette.datastructures import Headers  # noqa: E402
from starlette.formparsers import MultiPartParser  # noqa: E402

from service.answers import encoding
from service.bodies import arrays as body_arrays
from service.bodies import multipart
from service.bodies import points as npy_body
from service.schemas import MAX_COORDINATE  # noqa: E402

PIECE = 1 << 16


def cpu_ms(fn, repeats: int = 3) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return 1e3 * statistics.median(times)


def npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


async def pieces(body: bytes):
    view = memoryview(body)
    for k in range(0, len(body), PIECE):
        yield bytes(view[k : k + PIECE])


def parse_multipart(body: bytes, content_type: str) -> dict:
    async def run():
        parser = MultiPartParser(
            Headers({"content-type": content_type}), pieces(body), max_files=3, max_fields=4
        )
        form = await parser.parse()
        arrays = {k: body_arrays.read_npy(v.file, k) for k, v in form.items() if k != "params"}
        await form.close()
        return arrays

    return asyncio.run(run())


class FakeRequest:
    """What `multipart.read_body` reads of a request: its headers and its body stream."""

    def __init__(self, body: bytes):
        self.body = body
        self.headers = {"content-length": str(len(body))}

    def stream(self):
        return pieces(self.body)


def parse_multipart_in_memory(body: bytes, content_type: str) -> dict:
    """What the service does now: the body read once, split in place, arrays viewed."""

    async def run():
        buf = await multipart.read_body(FakeRequest(body))
        parts = multipart.split_multipart(buf, content_type, 7)
        return {k: npy_body.npy_view(v[1], k) for k, v in parts.items() if k != "params"}

    return asyncio.run(run())


def parse_raw(body: bytes) -> np.ndarray:
    async def run():
        return npy_body.npy_view(await multipart.read_body(FakeRequest(body), True), "points")

    return asyncio.run(run())


def parse_structured_bytearray(body: bytes):
    """The structured body read into a bytearray (what `read_body` did before)."""

    async def run():
        buf = await multipart.read_body(FakeRequest(body))
        return npy_body.point_fields(npy_body.npy_view(buf, "points", structured=True))

    return asyncio.run(run())


def parse_structured(body: bytes):
    async def run():
        buf = await multipart.read_body(FakeRequest(body), array=True)
        arr = npy_body.npy_view(buf, "points", structured=True)
        return npy_body.point_fields(arr)

    return asyncio.run(run())


def records(**fields) -> np.ndarray:
    out = np.empty(len(fields["points"]), [(k, v.dtype, v.shape[1:]) for k, v in fields.items()])
    for k, v in fields.items():
        out[k] = v
    return out


def probe_ms(device: str, fields: dict) -> tuple[float, float, int]:
    """(CPU ms of plan_chunks over these arrays, wall ms of one 1-point `evaluate`: the
    fixed cost per call, chunk size) with the default noise on `device`."""
    from service.schemas import PointsParams
    from service.work import cost, evaluate, noise_build
    from warp_kernels import gabor

    gabor.load(device)
    noise = noise_build.build(PointsParams().noise, 3, max_octaves=8, max_impulses=64)
    n = len(fields["points"])
    source = evaluate.array_source(fields["points"], None, fields.get("footprint"))
    out = {}

    def plan():
        work = cost.Workload(noise, n, source, "solid", device, "points", "points")
        out["chunk"] = cost.plan_chunks(work, max_chunk=1 << 20, budget_s=1e9)

    ms = cpu_ms(plan)
    one = fields["points"][:1]
    walls = []
    for _ in range(20):
        t0 = time.perf_counter()
        noise.evaluate(one, device=device)
        walls.append(time.perf_counter() - t0)
    return ms, 1e3 * statistics.median(walls), out["chunk"]


def server_receive(bodies: dict, device: str) -> dict:
    """Wall ms per body through a real server, each answered 422 (its last point NaN)."""
    from benchmarks.bench_service_memory import as_pieces, start_server, wait_ready

    proc, url = start_server(device)
    out = {}
    try:
        with httpx.Client(base_url=url, timeout=600) as client:
            wait_ready(client, proc)
            for name, request in bodies.items():
                walls = []
                for _ in range(3):
                    t0 = time.perf_counter()
                    built = httpx.Request("POST", "http://x/v1/noise/points", **request)
                    r = client.post("/v1/noise/points", **as_pieces(built))
                    walls.append(time.perf_counter() - t0)
                    assert r.status_code == 422, r.text
                out[name] = 1e3 * min(walls)
    finally:
        proc.terminate()
        proc.wait(30)
    return out


def old_check(arr, bound):
    """The route's checks before: isfinite and abs().max(), each an array-sized temporary."""
    if not np.isfinite(arr).all():
        raise ValueError
    if bound is not None and np.abs(arr).max() > bound:
        raise ValueError


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=4_000_000)
    ap.add_argument("--filtered", action="store_true")
    ap.add_argument("--device", default="cpu", help="the probe's device")
    ap.add_argument("--server", action="store_true", help="time real uvicorn receives too")
    args = ap.parse_args()
    n = args.points
    rng = np.random.default_rng(0)
    points = rng.uniform(-4, 4, (n, 3)).astype(np.float32)
    files = {"points": ("p.npy", npy(points), "application/x-npy")}
    if args.filtered:
        fp = np.tile(0.01 * np.eye(3, 2, dtype=np.float32), (n, 1, 1))
        files["footprint"] = ("f.npy", npy(fp), "application/x-npy")
    req = httpx.Request(
        "POST", "http://x/v1/noise/points", data={"params": '{"mode": "solid"}'}, files=files
    )
    body = req.read()
    raw = npy(points)
    fields = {"points": points}
    if args.filtered:
        fields["footprint"] = fp
    structured = npy(records(**fields))
    views = parse_structured(structured)
    arrays = parse_multipart(body, req.headers["content-type"])
    values = np.zeros(n, np.float32)
    print(f"{n:,} points{' + footprints' if args.filtered else ''}, {len(body) / 1e6:.0f} MB")
    print("median CPU ms per stage")

    async def drain():
        async for _ in pieces(body):
            pass

    stages = {
        "the body's pieces alone (uvicorn's share)": lambda: asyncio.run(drain()),
        "multipart before: Starlette form + np.load": lambda: parse_multipart(
            body, req.headers["content-type"]
        ),
        "multipart now: read once, split in place": lambda: parse_multipart_in_memory(
            body, req.headers["content-type"]
        ),
        "raw x-npy body (points only): read + view": lambda: parse_raw(raw),
        "route checks before (isfinite, abs max)": lambda: [
            old_check(a, MAX_COORDINATE) for a in arrays.values()
        ],
        "structured x-npy body, read into a bytearray + view": lambda: parse_structured_bytearray(
            structured
        ),
        "structured x-npy body (all arrays): read + view": lambda: parse_structured(structured),
        "route checks now (min, max)": lambda: [
            body_arrays.check_array(a, k, a.shape[1:], n, MAX_COORDINATE) for k, a in arrays.items()
        ],
        "route checks, structured fields (strided)": lambda: [
            body_arrays.check_array(a, k, a.shape[1:], n, MAX_COORDINATE)
            for k, a in zip(("points", "normals", "footprint"), views, strict=True)
            if a is not None
        ],
        "route checks, structured, one pass (records_within)": lambda: [
            body_arrays.records_within(views[0], MAX_COORDINATE)
        ],
        "contiguous copies of the fields (the core's CPU path)": lambda: [
            np.ascontiguousarray(a) for a in views if a is not None
        ],
        "values finite check (answer)": lambda: encoding.check_finite(values, "points"),
        ".npy answer: header + views": lambda: encoding.npy_parts(values),
    }
    for name, fn in stages.items():
        print(f"  {name:52s} {cpu_ms(fn):8.1f}")
    ms, fixed_ms, chunk = probe_ms(args.device, fields)
    print(f"  {'budget probe (plan_chunks, 3 evaluate calls)':52s} {ms:8.1f}")
    print(f"  {'one 1-point evaluate (fixed cost per call), wall':52s} {fixed_ms:8.2f}")
    print(f"  chunk the probe chose: {chunk:,} points")
    if args.server:
        bad = points.copy()
        bad[-1] = np.nan
        bad_fields = {**fields, "points": bad}
        multi = {k: (f"{k}.npy", npy(v), "application/x-npy") for k, v in bad_fields.items()}
        q = {"params": '{"mode": "solid"}'}
        ctype = {"content-type": "application/x-npy"}
        bodies = {
            "multipart": {"data": q, "files": multi},
            "structured x-npy": {
                "content": npy(records(**bad_fields)),
                "params": q,
                "headers": ctype,
            },
        }
        print(f"real server on {args.device}, body received, parsed, checked, 422: wall ms")
        for name, wall in server_receive(bodies, args.device).items():
            print(f"  {name:52s} {wall:8.1f}")


if __name__ == "__main__":
    main()

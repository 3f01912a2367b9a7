"""Where the host's time goes in `POST /v1/noise/points` for a large .npy upload, per stage,
without the noise kernel (whose share a GPU makes small): the request body's parsing
(multipart as Starlette's form parser does it, spooling each part and `np.load`
copying it back, against `service/npy_body.py`: the body read once into one buffer, split
by python-multipart in place and the arrays viewed; and the raw application/x-npy body),
the route's array checks, and the .npy answer.

Medians of process CPU seconds (a shared machine disturbs them less than wall-clock time).
The body arrives in 64 KiB pieces, as uvicorn hands them on.

    python benchmarks/bench_points_host.py [--points 4000000] [--filtered]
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

from service import decoding, encoding, npy_body  # noqa: E402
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
        arrays = {k: decoding.read_npy(v.file, k) for k, v in form.items() if k != "params"}
        await form.close()
        return arrays

    return asyncio.run(run())


class FakeRequest:
    """What `npy_body.read_body` reads of a request: its headers and its body stream."""

    def __init__(self, body: bytes):
        self.body = body
        self.headers = {"content-length": str(len(body))}

    def stream(self):
        return pieces(self.body)


def parse_multipart_in_memory(body: bytes, content_type: str) -> dict:
    """What the service does now: the body read once, split in place, arrays viewed."""

    async def run():
        buf = await npy_body.read_body(FakeRequest(body))
        parts = npy_body.split_multipart(buf, content_type, 7)
        return {k: npy_body.npy_view(v[1], k) for k, v in parts.items() if k != "params"}

    return asyncio.run(run())


def parse_raw(body: bytes) -> np.ndarray:
    async def run():
        return npy_body.npy_view(await npy_body.read_body(FakeRequest(body)), "points")

    return asyncio.run(run())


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
        "route checks now (min, max)": lambda: [
            decoding.check_array(a, k, a.shape[1:], n, MAX_COORDINATE) for k, a in arrays.items()
        ],
        "values finite check (answer)": lambda: encoding.check_finite(values, "points"),
        ".npy answer: header + views": lambda: encoding.npy_parts(values),
    }
    for name, fn in stages.items():
        print(f"  {name:45s} {cpu_ms(fn):8.1f}")


if __name__ == "__main__":
    main()

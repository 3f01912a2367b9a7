"""Bake a folder of meshes into noise textures (or textured GLBs), a few at a time.

    python batch_bake.py meshes/ baked/ --resolution 1024 [--glb] [--url http://host:8000]

Each mesh is one bake request; large ones come back as jobs, which the client follows to
the end. The service's queue is bounded: a 429 is retried after its Retry-After (up to 40
attempts here), so a handful of concurrent requests (`--parallel`) is safe. Failures are
reported per file and do not stop the batch; the exit status is the number of meshes that
failed (capped at 100).
"""

from __future__ import annotations

import argparse
import asyncio
import pathlib

from gabortex_client import AsyncClient, GabortexError, Noise, Retry

MESHES = {".obj", ".ply", ".stl", ".off", ".glb"}


async def bake_all(src: pathlib.Path, dst: pathlib.Path, args) -> int:
    meshes = sorted(p for p in src.iterdir() if p.suffix.lower() in MESHES)
    dst.mkdir(parents=True, exist_ok=True)
    noise = Noise(frequency=args.frequency, spectrum="anisotropic", direction=(0, 1, 0))
    stems = [p.stem for p in meshes]
    gate = asyncio.Semaphore(args.parallel)
    failed = 0

    def reporter(name: str):
        shown = [-1]

        def report(job):  # a job's progress, every quarter
            quarter = int((job.progress or 0.0) * 4)
            if quarter > shown[0]:
                shown[0] = quarter
                print(f"{name}: job {job.id} {job.state} {25 * quarter}%")

        return report

    async def one(gt: AsyncClient, path: pathlib.Path):
        nonlocal failed
        stem = path.stem if stems.count(path.stem) == 1 else path.name  # a.obj and a.ply
        out = dst / (stem + (".glb" if args.glb else ".png"))
        async with gate:
            try:
                data = await gt.bake(
                    path,
                    noise,
                    resolution=args.resolution,
                    glb=args.glb,
                    progress=reporter(path.name),
                )
            except GabortexError as err:
                failed += 1
                print(f"{path.name}: {err}")
                return
        out.write_bytes(data)
        print(f"{path.name} -> {out} ({len(data)} bytes)")

    # a batch can afford to wait out a busy service: many attempts, each after Retry-After
    async with AsyncClient(args.url, timeout=600, retries=Retry(attempts=40)) as gt:
        await asyncio.gather(*(one(gt, p) for p in meshes))
    return min(failed, 100)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=pathlib.Path)
    ap.add_argument("dst", type=pathlib.Path)
    ap.add_argument("--url", default=None)
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--frequency", type=float, default=8.0)
    ap.add_argument("--glb", action="store_true", help="the mesh as GLB wearing the texture")
    ap.add_argument("--parallel", type=int, default=2)
    args = ap.parse_args()
    return asyncio.run(bake_all(args.src, args.dst, args))


if __name__ == "__main__":
    raise SystemExit(main())

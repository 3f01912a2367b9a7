"""What a normal map or a bump costs: bakes with and without `normal_strength`, renders
with and without `bump`, on one device, as ratios to the plain work.

    python benchmarks/bench_normal_maps.py --device cpu --repeats 5 [--json out.json]

Each case is timed `repeats` times after a warm-up (kernels compiled and loaded); the
medians of wall-clock seconds and of the process's CPU seconds are reported, with the
plain case's rate over the normal/bump case's as the ratio (2.0: twice as long).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np
import trimesh

from warp_kernels import GaborNoise, bake, render
from warp_kernels.camera import frame_mesh


def sphere_with_uvs(subdivisions: int = 4):
    m = trimesh.creation.icosphere(subdivisions)
    p = m.vertices
    # cylindrical-ish uvs are enough for timing (the charts' layout does not matter)
    uv = np.column_stack([0.5 + np.arctan2(p[:, 1], p[:, 0]) / (2 * np.pi), 0.5 + 0.5 * p[:, 2]])
    return p, m.faces, uv, m.vertex_normals


def timed(fn, repeats: int) -> dict:
    fn()  # warm-up: kernels compiled and loaded
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"wall_s": statistics.median(wall), "cpu_s": statistics.median(cpu)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--json")
    args = ap.parse_args()
    dev = args.device
    noise = GaborNoise(frequency=8.0, impulses=16.0, seed=3)
    v, f, uv, n = sphere_with_uvs()
    cam = frame_mesh(v, args.size, args.size)
    res = args.resolution
    cases = {
        "bake": lambda: bake.bake(v, f, noise, res, uvs=uv, vertex_normals=n, device=dev),
        "bake normal_map": lambda: bake.bake(
            v, f, noise, res, uvs=uv, vertex_normals=n, device=dev, normal_strength=0.02
        ),
        "render": lambda: render.render(v, f, noise, cam, vertex_normals=n, device=dev).rgb8(),
        "render bump": lambda: render.render(
            v, f, noise, cam, vertex_normals=n, device=dev, bump=0.02
        ).rgb8(),
    }
    rows = {name: timed(fn, args.repeats) for name, fn in cases.items()}
    for plain, extra in (("bake", "bake normal_map"), ("render", "render bump")):
        for key in ("wall_s", "cpu_s"):
            rows[extra][key.replace("_s", "_ratio")] = rows[extra][key] / rows[plain][key]
    out = {
        "machine": platform.machine(),
        "device": dev,
        "resolution": res,
        "image": args.size,
        "rows": rows,
    }
    print(f"{'case':<18}{'wall s':>10}{'cpu s':>10}{'wall x':>9}{'cpu x':>8}")
    for name, r in rows.items():
        print(
            f"{name:<18}{r['wall_s']:>10.3f}{r['cpu_s']:>10.3f}"
            f"{r.get('wall_ratio', 1.0):>9.2f}{r.get('cpu_ratio', 1.0):>8.2f}"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()

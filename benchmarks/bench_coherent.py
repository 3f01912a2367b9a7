"""Filtered surface noise on coherent points: the kernel alone, arrays resident.

The comparison work of a render or a bake, where neighbouring threads shade neighbouring
points: 2^24 points on a 4096-wide grid of spacing 0.01 in the plane z = 0.37 (normal
+z), F0 = 2, B = 1, 16 impulses, t = 0.02, one constant footprint J = 0.5 [dx, dy] with
dx = (.01, 0, .003), dy = (.002, .01, 0). On CUDA the launch is timed with events (median
of repeats); on the CPU by wall clock over every core (`_runtime.launch_points`).

    python benchmarks/bench_coherent.py [--device cuda] [--log2n 24] [--repeats 10]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import warp as wp  # noqa: E402

from warp_kernels import GaborNoise, _runtime  # noqa: E402
from warp_kernels.noise import EvalContext  # noqa: E402

WIDTH = 4096
SPACING = 0.01
PLANE_Z = 0.37
DX = (0.01, 0.0, 0.003)
DY = (0.002, 0.01, 0.0)


def grid_points(n: int) -> np.ndarray:
    """(n, 3) float32 row-major over a WIDTH-wide grid: thread order is scan-line order."""
    i = np.arange(n)
    return np.stack(
        [(i % WIDTH) * SPACING, (i // WIDTH) * SPACING, np.full(n, PLANE_Z)], axis=1
    ).astype(np.float32)


def time_launch(launch, device: str, repeats: int) -> list[float]:
    launch()  # warm: module load
    wp.synchronize_device(device)
    times = []
    for _ in range(repeats):
        if device.startswith("cuda"):
            start = wp.Event(device, enable_timing=True)
            stop = wp.Event(device, enable_timing=True)
            wp.record_event(start)
            launch()
            wp.record_event(stop)
            wp.synchronize_device(device)
            times.append(wp.get_event_elapsed_time(start, stop) / 1000.0)
        else:
            t0 = time.perf_counter()
            launch()
            wp.synchronize_device(device)
            times.append(time.perf_counter() - t0)
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--log2n", type=int, default=0, help="points = 2^log2n (24 CUDA, 18 CPU)")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    device = _runtime.resolve_device(args.device)
    log2n = args.log2n or (18 if device.startswith("cpu") else 24)
    n = 1 << log2n
    noise = GaborNoise(frequency=2.0, bandwidth=1.0, impulses=16.0, truncation=0.02)
    points = wp.array(grid_points(n), dtype=wp.vec3, device=device)
    normals = wp.array(np.tile([[0.0, 0.0, 1.0]], (n, 1)), dtype=wp.vec3, device=device)
    fu = wp.array(np.tile(0.5 * np.array(DX), (n, 1)), dtype=wp.vec3, device=device)
    fv = wp.array(np.tile(0.5 * np.array(DY), (n, 1)), dtype=wp.vec3, device=device)
    values = wp.empty(n, dtype=wp.float32, device=device)
    rows = []
    for filtered in (True, False):
        kwargs = dict(normals=normals, mode="surface", device=device)
        if filtered:
            kwargs.update(footprint_u=fu, footprint_v=fv)
        times = time_launch(
            lambda kw=kwargs: noise.launch(EvalContext(points, **kw), values), device, args.repeats
        )
        seconds = statistics.median(times)
        v = values.numpy()
        rows.append(
            {
                "device": device,
                "device_name": wp.get_device(device).name,
                "filtered": filtered,
                "n": n,
                "seconds": seconds,
                "samples_per_s": n / seconds,
                "spread": (max(times) - min(times)) / seconds,
                "std_over_sigma": float(v.std() / np.sqrt(noise.variance("surface"))),
            }
        )
        kind = "filtered" if filtered else "unfiltered"
        print(
            f"{device} ({rows[-1]['device_name']}) surface {kind} n=2^{log2n}:"
            f" {n / seconds / 1e6:.2f} M samples/s"
            f" (spread {rows[-1]['spread']:.1%}, std/sigma {rows[-1]['std_over_sigma']:.3f})"
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()

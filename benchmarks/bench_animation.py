"""The cost of animation: a frame of boiling Gabor noise (each accepted impulse draws its
turn rate k_i and turns its phase) and a motion-blurred one (the shutter's sinc per
impulse) against the still frame, per mode, filtered, through `GaborNoise.evaluate`.

Figures are samples per CPU-second of the process (all its threads), which a shared
machine disturbs far less than wall-clock time, with the wall-clock rate beside them; on
CUDA (`--device cuda`) the kernel alone on resident arrays, timed with CUDA events.
Ratios are taken within one run, variants interleaved repeat by repeat.

    python benchmarks/bench_animation.py [--device cpu|cuda] [--n N] [--repeats R] [--json F]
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

from benchmarks.bench_noise import make_inputs  # noqa: E402
from warp_kernels import GaborNoise  # noqa: E402
from warp_kernels.noise import EvalContext  # noqa: E402

VARIANTS = {
    "still": {},
    "boiling": {"time": 0.3, "loop": 1.0},
    "blurred": {"time": 0.3, "loop": 1.0, "shutter": 0.2},
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--n", type=int, default=50_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="e.g. still (older trees)")
    args = ap.parse_args()
    variants = {k: VARIANTS[k] for k in args.variants.split(",")}
    dev = args.device
    animated = {"speed": 2.0, "drift": (0.2, 0.1, 0.0)} if len(variants) > 1 else {}
    noise = GaborNoise(frequency=4.0, impulses=16.0, **animated)
    # footprints 0.1 wavelengths wide, as bench_noise.py's filtered rows
    pts, nrm, fp, planar_fp = make_inputs(args.n, 0.1, 4.0)
    cases = {
        "planar": (pts[:, :2].copy(), None, planar_fp.astype(np.float32)),
        "solid": (pts, None, fp),
        "surface": (pts, nrm, fp),
    }
    rows = []
    for mode, (p, n_, f) in cases.items():
        if dev.startswith("cuda"):
            vec = wp.vec2 if mode == "planar" else wp.vec3
            kw = {
                "points": wp.array(p, dtype=vec, device=dev),
                "normals": None if n_ is None else wp.array(n_, dtype=wp.vec3, device=dev),
                "footprint_u": wp.array(np.ascontiguousarray(f[:, :, 0]), dtype=vec, device=dev),
                "footprint_v": wp.array(np.ascontiguousarray(f[:, :, 1]), dtype=vec, device=dev),
            }
            out = wp.empty(len(p), dtype=wp.float32, device=dev)
        times = {v: [] for v in variants}
        cpu = {v: [] for v in variants}
        for r in range(args.repeats + 1):
            for name, clock in variants.items():
                if dev.startswith("cuda"):
                    from warp_kernels import animation

                    c = {"clock": animation.check_clock(**clock)} if clock else {}
                    ctx = EvalContext(**kw, mode=mode, device=dev, **c)
                    noise.launch(ctx, out)
                    start, stop = wp.Event(enable_timing=True), wp.Event(enable_timing=True)
                    wp.record_event(start)
                    noise.launch(ctx, out)
                    wp.record_event(stop)
                    wp.synchronize_device(dev)
                    seconds = wp.get_event_elapsed_time(start, stop) / 1000.0
                    cpu_s = seconds
                else:
                    t0, c0 = time.perf_counter(), time.process_time()
                    noise.evaluate(p, n_, f, mode, dev, **clock)
                    seconds, cpu_s = time.perf_counter() - t0, time.process_time() - c0
                if r > 0:  # the first round warms up (compiles, caches)
                    times[name].append(seconds)
                    cpu[name].append(cpu_s)
        base = statistics.median(cpu["still"])
        for name in variants:
            c = statistics.median(cpu[name])
            w = statistics.median(times[name])
            row = {
                "mode": mode,
                "variant": name,
                "M_per_cpu_s": args.n / c / 1e6,
                "M_per_s": args.n / w / 1e6,
                "cost_vs_still": c / base,
            }
            rows.append(row)
            print(
                f"{mode:8} {name:8} {row['M_per_cpu_s']:7.3f} M/cpu-s {row['M_per_s']:7.3f} M/s "
                f"x{row['cost_vs_still']:.3f}",
                flush=True,
            )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"device": dev, "n": args.n, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()

"""Where `GaborNoise.evaluate`'s time goes on a device: numpy in, numpy out.

4 M filtered surface points (bench_noise's random inputs, float32), one warm call, then
`--repeats` timed calls and one under cProfile; prints the median rate and the functions
with the most cumulative time, and the kernel alone on the same points for comparison.

    python benchmarks/profile_evaluate.py [--device cuda:0] [--n 4000000] [--top 25]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import warp as wp  # noqa: E402

from benchmarks import bench_noise  # noqa: E402
from warp_kernels import GaborNoise, gabor  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--n", type=int, default=4_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    wp.init()
    gabor.load(args.device)
    noise = GaborNoise(frequency=4.0, bandwidth=1.0, impulses=16.0, spectrum="isotropic")
    pts, nrm, fp, _ = bench_noise.make_inputs(args.n, 0.1, noise.frequency)

    def run():
        return noise.evaluate(pts, nrm, fp, mode="surface", device=args.device)

    run()
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    print(f"evaluate, {args.n:,} filtered surface points on {args.device}: {med * 1e3:.1f} ms")
    print(f"  -> {args.n / med / 1e6:.1f} M samples/s (min {args.n / min(times) / 1e6:.1f})")
    prof = cProfile.Profile()
    prof.enable()
    run()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(args.top)
    print(out.getvalue())
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(args.top)
    print(out.getvalue())


if __name__ == "__main__":
    main()

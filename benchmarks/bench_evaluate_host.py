"""Host-side cost of GaborNoise.evaluate's CUDA path, per stage, measured on the CPU.

On a GPU machine the kernel of 4 M filtered surface points takes a few milliseconds, so the
host's work around it (value tests, layout copies, staging copies, the values' copy back)
decides the throughput. The same Python runs on every machine, so its stages are timed
here without a GPU: the value tests as `check_inputs` does them in numpy (what the CUDA
path did before the staging kernel took them over), the footprint's transposition, the
copies into staging buffers of one chunk and the copy of the values out. Medians of
process CPU seconds (a shared machine disturbs them less than wall-clock time).

    python benchmarks/bench_evaluate_host.py [--n 4000000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from warp_kernels.args import check_inputs  # noqa: E402
from warp_kernels.gabor import EVAL_CHUNK  # noqa: E402


def cpu_seconds(fn, repeats: int = 5) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=4_000_000)
    args = parser.parse_args()
    n = args.n
    rng = np.random.default_rng(0)
    points = rng.uniform(-10, 10, (n, 3)).astype(np.float32)
    normals = rng.normal(size=(n, 3)).astype(np.float32)
    footprint = (rng.normal(size=(n, 3, 2)) * 0.01).astype(np.float32)
    size = min(n, EVAL_CHUNK)
    staged = [np.empty((size, 3), np.float32), np.empty((size, 3), np.float32)]
    rows = np.empty((size, 6), np.float32)
    columns = np.empty((size, 2, 3), np.float32)
    out = np.empty(size, np.float32)
    values = np.empty(n, np.float32)

    def stage_copies(transpose: bool):
        for start in range(0, n, size):
            stop = min(n, start + size)
            m = stop - start
            staged[0][:m] = points[start:stop]
            staged[1][:m] = normals[start:stop]
            if transpose:
                columns[:m] = np.swapaxes(footprint[start:stop], 1, 2)
            else:
                rows[:m] = footprint[start:stop].reshape(m, 6)
            values[start:stop] = out[:m]

    stages = {
        "value tests in numpy (finite x3, normal lengths)": lambda: check_inputs(
            points, normals, footprint, "surface", np.float32
        ),
        "shape checks only (values tested on the device)": lambda: check_inputs(
            points, normals, footprint, "surface", np.float32, values=False
        ),
        "footprint transposed to (N, 2, 3), whole array": lambda: np.ascontiguousarray(
            np.swapaxes(footprint, 1, 2)
        ),
        "staging copies, footprint transposed per chunk": lambda: stage_copies(True),
        "staging copies, footprint as it is (rows)": lambda: stage_copies(False),
    }
    print(f"{n} filtered surface points, float32 in, chunk {size}; median CPU ms")
    for name, fn in stages.items():
        print(f"  {name:55s} {1e3 * cpu_seconds(fn):8.1f}")


if __name__ == "__main__":
    main()

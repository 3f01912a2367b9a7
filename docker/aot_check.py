"""Check on a GPU machine that kernels compiled ahead of time without a GPU are loaded, not
recompiled: what docker/Dockerfile.cuda relies on.

1. In a child process that sees no GPU (CUDA_VISIBLE_DEVICES=""), as in an image build,
   warm_cache.py compiles the module for the given archs into a fresh cache.
2. Here, with the GPU, the module is loaded on cuda:0 from that cache: the check passes
   when the load wrote no new file into the cache (nothing was compiled) and the noise
   evaluates on the GPU to finite, non-constant values.

    python docker/aot_check.py --arch 90 [--modules gabor]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import time


def files(root: pathlib.Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arch", type=int, nargs="+", default=[90])
    parser.add_argument("--modules", nargs="+", default=["gabor"])
    args = parser.parse_args()
    cache = pathlib.Path(tempfile.mkdtemp(prefix="aot-cache-"))
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "WARP_CACHE_PATH": str(cache)}
    here = pathlib.Path(__file__).resolve().parent
    cmd = [sys.executable, str(here / "warm_cache.py"), "--cuda-arch", *map(str, args.arch)]
    t0 = time.perf_counter()
    subprocess.run([*cmd, "--modules", *args.modules], env=env, check=True)
    print(f"aot_check: compiled without a GPU in {time.perf_counter() - t0:.1f} s")
    built = files(cache)
    print("aot_check: cache", *sorted(built), sep="\n  ")

    os.environ["WARP_CACHE_PATH"] = str(cache)
    import importlib

    import numpy as np
    import warp as wp

    from warp_kernels import GaborNoise, _runtime

    _runtime.init()
    dev = wp.get_device("cuda:0")
    rt = wp._src.context.runtime
    print(
        f"aot_check: {dev.name} sm_{dev.arch}, driver {rt.driver_version}, "
        f"toolkit {rt.toolkit_version}, output {dev.get_cuda_output_format()}"
    )
    ok = True
    for name in args.modules:
        mod = importlib.import_module(f"warp_kernels.{name}")
        t0 = time.perf_counter()
        mod.load("cuda:0")
        dt = time.perf_counter() - t0
        new = files(cache) - built
        print(f"aot_check: {name} loaded on cuda:0 in {dt:.2f} s; new cache files: {sorted(new)}")
        ok &= not new
    p = np.random.default_rng(0).uniform(-1, 1, (4096, 3))
    v = GaborNoise(frequency=4.0).evaluate(p, device="cuda:0")
    ok &= bool(np.isfinite(v).all() and v.std() > 0)
    print(f"aot_check: values std {v.std():.4f}; {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

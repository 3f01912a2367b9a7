"""Fill the Warp kernel cache at image build time, so a container serves without compiling.

Run with WARP_CACHE_PATH pointing into the image. Every `warp_kernels` module that has a
`load()` is compiled and loaded for the CPU (`--cpu`), then the service's own start-up
warm-up runs once; for CUDA images (`--cuda-arch 75 80 86 89 90`) each module is compiled
ahead of time, without a GPU, through NVRTC into both forms a GPU may ask the cache for:
PTX (what Warp loads when the driver is at least as new as Warp's CUDA toolkit; the PTX
arch is min(device arch, lowest arch present)) and CUBIN (what it loads with an older
driver, for the device's exact arch). The cache file names carry the module's content
hash, so they match only the code installed in the same image.

A module's hash also depends on the options it was created with; every kernel module sets
its own (`wp.set_module_options`, no adjoints), so the hash does not depend on what was
imported or initialised first. `--cpu` then starts the real server once (`--serve-check`,
the default) and reports any module that its start-up still compiled (it is in the cache
afterwards either way).

CPU objects are compiled with `-march=native` (Warp's default): on a host whose CPU lacks
this builder's instruction-set features the name differs and the container compiles once
at start-up (about 10 s per module) instead of failing.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pathlib
import pkgutil
import socket
import subprocess
import sys
import time
import urllib.request

try:  # the service and its warm-up, when installed
    import service.main  # noqa: F401
except ImportError:  # the kernels alone, without the service
    pass
import warp_kernels
from warp_kernels import _runtime


def kernel_modules(names=None) -> list:
    """The `warp_kernels` submodules that hold Warp kernels (those with a `load()`)."""
    mods = []
    for info in pkgutil.iter_modules(warp_kernels.__path__):
        if info.name.startswith("_") or (names and info.name not in names):
            continue
        mod = importlib.import_module(f"warp_kernels.{info.name}")
        if callable(getattr(mod, "load", None)):
            mods.append(mod)
    return mods


def cache_files() -> set[pathlib.Path]:
    import warp as wp

    root = pathlib.Path(os.environ.get("WARP_CACHE_PATH") or wp.config.kernel_cache_dir)
    return {p for p in root.rglob("*") if p.is_file()}


def serve_check(timeout: float = 600.0) -> None:
    """Start gabortex-server on the CPU until /readyz answers; report what it compiled."""
    before = cache_files()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "GABORTEX_DEVICE": "cpu"}
    cmd = [sys.executable, "-m", "service", "--host", "127.0.0.1", "--port", str(port)]
    proc = subprocess.Popen([*cmd, "--log-level", "warning"], env=env)
    t0 = time.perf_counter()
    try:
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/readyz", timeout=2)
                break
            except OSError:
                if proc.poll() is not None or time.perf_counter() - t0 > timeout:
                    raise RuntimeError("warm_cache: the server did not become ready") from None
                time.sleep(0.2)
    finally:
        proc.terminate()
        proc.wait(30)
    new = sorted({p.parent.name for p in cache_files() - before if p.suffix == ".o"})
    print(
        f"warm_cache: server ready in {time.perf_counter() - t0:.1f} s; "
        f"compiled at its start-up: {', '.join(new) or 'nothing'}",
        flush=True,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cpu", action="store_true", help="compile and load for the CPU")
    parser.add_argument("--cuda-arch", type=int, nargs="*", default=[], help="e.g. 75 86 90")
    parser.add_argument("--modules", nargs="*", help="only these (e.g. gabor); default: all")
    parser.add_argument(
        "--no-serve-check", dest="serve_check", action="store_false", help="skip the server run"
    )
    args = parser.parse_args(argv)
    mods = kernel_modules(args.modules)
    _runtime.init()
    import warp as wp

    print("warm_cache: modules", ", ".join(m.__name__ for m in mods), flush=True)
    if args.cpu:
        for mod in mods:
            t0 = time.perf_counter()
            mod.load("cpu")
            print(f"warm_cache: {mod.__name__} cpu {time.perf_counter() - t0:.1f} s", flush=True)
        if args.serve_check and "service.main" in sys.modules:
            serve_check()
    for mod in mods if args.cuda_arch else []:
        # a package of kernels (gabor) names its Warp modules, their kernels built
        targets = mod.warp_modules() if hasattr(mod, "warp_modules") else [mod]
        for use_ptx in (True, False):
            t0 = time.perf_counter()
            for target in targets:
                wp.compile_aot_module(target, arch=args.cuda_arch, use_ptx=use_ptx)
            kind = "ptx" if use_ptx else "cubin"
            print(
                f"warm_cache: {mod.__name__} {kind} sm_{args.cuda_arch} "
                f"{time.perf_counter() - t0:.1f} s",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())

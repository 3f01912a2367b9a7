"""The machine code of a noise kernel's loops, without a GPU: how many instructions one
iteration of each loop issues, the measure the Hopper profile says bounds the kernel.

Warp's NVRTC compiles `warp_kernels.gabor` to PTX for an architecture (no driver needed),
`ptxas` assembles it and `cuobjdump -sass` disassembles it; every backward branch closes a
loop, whose static instruction count is printed (innermost loops first, as they appear).
`ptxas` and `cuobjdump` come from PyPI (`pip install nvidia-cuda-nvcc
nvidia-cuda-cuobjdump`, the CUDA 13 wheels for Warp 1.19's PTX) or a CUDA toolkit.

    python benchmarks/kernel_sass.py [--kernel NAME] [--arch 90]
        [--ptxas PATH] [--cuobjdump PATH] [--dump FILE]

`cuobjdump` of CUDA 13.5 calls `nvdisasm` (PyPI `nvidia-cuda-nvdisasm`) from PATH.
"""

from __future__ import annotations

import argparse
import glob
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import warp as wp  # noqa: E402

from warp_kernels import _runtime, gabor  # noqa: E402
from warp_kernels.noise import KIND_VALUE  # noqa: E402

LINE = re.compile(r"\s*/\*([0-9a-f]{4,})\*/\s+(.*?)\s*;")


def find_tool(name: str, given: str | None) -> str:
    """`given`, else the tool on PATH, else the one a PyPI nvidia wheel installed."""
    if given:
        return given
    found = shutil.which(name)
    if found:
        return found
    site = sysconfig.get_paths()["purelib"]
    for path in sorted(glob.glob(os.path.join(site, "nvidia", "*", "bin", name))):
        return path
    raise SystemExit(f"{name} not found: pip install nvidia-cuda-nvcc nvidia-cuda-cuobjdump")


def sass_of(arch: int, ptxas: str, cuobjdump: str, module=gabor) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        (ptx,) = wp.compile_aot_module(module, arch=arch, use_ptx=True, module_dir=tmp)
        clean = os.path.join(tmp, "module.ptx")
        with open(ptx, "rb") as src, open(clean, "wb") as dst:
            dst.write(src.read().replace(b"\0", b""))  # NVRTC's PTX ends in a NUL
        cubin = os.path.join(tmp, "module.cubin")
        subprocess.run([ptxas, f"-arch=sm_{arch}", "-O3", clean, "-o", cubin], check=True)
        return subprocess.run(
            [cuobjdump, "-sass", cubin], check=True, capture_output=True, text=True
        ).stdout


def loops(sass: str, kernel: str) -> list[tuple[int, int, int]]:
    """(start, end, instructions) of every loop of `kernel`'s SASS."""
    start = sass.index(f"Function : {kernel}_")
    body = sass[start:]
    nxt = body.find("Function :", 10)
    body = body[: nxt if nxt > 0 else None]
    code = [(int(m.group(1), 16), m.group(2)) for m in map(LINE.match, body.splitlines()) if m]
    index = {addr: i for i, (addr, _) in enumerate(code)}
    found = []
    for i, (addr, text) in enumerate(code):
        if "BRA" not in text:
            continue
        target = re.search(r"0x([0-9a-f]+)", text.split("BRA", 1)[1])
        if target and int(target.group(1), 16) < addr:
            begin = int(target.group(1), 16)
            found.append((begin, addr, i - index[begin] + 1))
    return found


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--kernel",
        default="",
        help="default: the filtered surface kernel, what renders and bakes run",
    )
    ap.add_argument("--arch", type=int, default=90)
    ap.add_argument("--ptxas")
    ap.add_argument("--cuobjdump")
    ap.add_argument("--dump", help="also write the module's whole SASS here")
    args = ap.parse_args()
    _runtime.init()
    module = gabor.kernels
    if not args.kernel:
        args.kernel = gabor.kernel_variants()[KIND_VALUE][gabor.MODE_SURFACE][1].key
    sass = sass_of(
        args.arch, find_tool("ptxas", args.ptxas), find_tool("cuobjdump", args.cuobjdump), module
    )
    if args.dump:
        with open(args.dump, "w") as f:
            f.write(sass)
    print(f"{args.kernel}, sm_{args.arch}: loops by their static instruction count")
    for begin, end, count in loops(sass, args.kernel):
        print(f"  {begin:#07x}..{end:#07x}  {count:5d} instructions")


if __name__ == "__main__":
    main()

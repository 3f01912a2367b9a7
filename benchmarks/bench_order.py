"""What the filtered surface kernel's speed depends on, beyond its arithmetic: the order of
its points, the register cap and the block size (CUDA; each row one launch timed with
events, median of repeats, arrays resident).

Rows:
- `random`: bench_noise's 4 M random points (uniform in [-10, 10]^3, random normals,
  footprints 0.1 wavelength) in their input order, then sorted on the host by the Morton
  code of their Gabor cell (the order a spatial sort before launch would give) and by cell
  and normal octant;
- `coherent`: bench_coherent's 2^24 grid points (already in scan-line order);
- each of them with `cuda_max_registers` caps and block sizes.

    python benchmarks/bench_order.py [--device cuda:0] [--n 4000000] [--repeats 10]
        [--variants default,"block 128"]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import warp as wp  # noqa: E402

from benchmarks import bench_coherent, bench_noise  # noqa: E402
from warp_kernels import GaborNoise, gabor  # noqa: E402


def morton3(cells: np.ndarray) -> np.ndarray:
    """Interleaved bits of three 10-bit cell coordinates (wrapped): a 30-bit key."""
    key = np.zeros(len(cells), dtype=np.uint64)
    c = (cells & 1023).astype(np.uint64)
    for bit in range(10):
        for axis in range(3):
            key |= ((c[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return key


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--n", type=int, default=4_000_000)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--variants", default="", help="comma-separated labels to run (default: every one)"
    )
    args = ap.parse_args()
    dev = args.device
    wp.init()
    rows = []

    # random points: bench_noise's settings
    noise_r = GaborNoise(frequency=4.0, bandwidth=1.0, impulses=16.0, spectrum="isotropic")
    pts, nrm, fp, _ = bench_noise.make_inputs(args.n, 0.1, noise_r.frequency)
    prm_r = noise_r.params(3)
    cell = np.array([prm_r.cell[0], prm_r.cell[1], prm_r.cell[2]])
    cells = np.floor(pts / cell).astype(np.int64)
    by_cell = np.argsort(morton3(cells), kind="stable")
    octant = (nrm[:, 0] > 0) * 4 + (nrm[:, 1] > 0) * 2 + (nrm[:, 2] > 0)
    by_cell_octant = np.lexsort((octant, morton3(cells)))

    # coherent points: bench_coherent's settings
    noise_c = GaborNoise(frequency=2.0, bandwidth=1.0, impulses=16.0, truncation=0.02)
    m = 1 << 24
    cpts = bench_coherent.grid_points(m)
    cnrm = np.tile(np.float32([0, 0, 1]), (m, 1))
    dx = np.float32(bench_coherent.DX) * 0.5
    dy = np.float32(bench_coherent.DY) * 0.5

    def arrays(p, n_, u, v):
        return [
            wp.array(np.ascontiguousarray(p), dtype=wp.vec3, device=dev),
            wp.array(np.ascontiguousarray(n_), dtype=wp.vec3, device=dev),
            wp.array(np.ascontiguousarray(u), dtype=wp.vec3, device=dev),
            wp.array(np.ascontiguousarray(v), dtype=wp.vec3, device=dev),
        ]

    cases = {
        "random/input order": (noise_r, arrays(pts, nrm, fp[:, :, 0], fp[:, :, 1])),
        "random/morton by cell": (
            noise_r,
            arrays(pts[by_cell], nrm[by_cell], fp[by_cell, :, 0], fp[by_cell, :, 1]),
        ),
        "random/morton + normal octant": (
            noise_r,
            arrays(
                pts[by_cell_octant],
                nrm[by_cell_octant],
                fp[by_cell_octant, :, 0],
                fp[by_cell_octant, :, 1],
            ),
        ),
        "coherent/grid": (noise_c, arrays(cpts, cnrm, np.tile(dx, (m, 1)), np.tile(dy, (m, 1)))),
    }
    grid_cells = np.floor(cpts / np.array([noise_c.params(3).cell[i] for i in range(3)]))
    grid_order = np.argsort(morton3(grid_cells.astype(np.int64)), kind="stable")
    cases["coherent/morton by cell"] = (
        noise_c,
        arrays(cpts[grid_order], cnrm, np.tile(dx, (m, 1)), np.tile(dy, (m, 1))),
    )
    variants = [("default", {}, 256), ("block 128", {}, 128), ("block 64", {}, 64)]
    for cap in (40, 48, 56, 72, 96):
        variants.append((f"maxreg {cap}", {"cuda_max_registers": cap}, 256))
    for bounds in ((256, 3), (256, 4), (128, 8)):
        variants.append((f"launch_bounds {bounds}", {"launch_bounds": bounds}, bounds[0]))
    if args.variants:
        wanted = set(args.variants.split(","))
        variants = [v for v in variants if v[0] in wanted]
    for label, options, block in variants:
        if options:
            name = "gabor_surface_" + "_".join(str(v) for v in options.values()).replace(
                ", ", "_"
            ).replace("(", "").replace(")", "")
            # the gabor modules' options (fast math, no adjoints), as the default kernel has
            kernel = gabor.gabor_kernel(
                gabor.MODE_SURFACE,
                name=name,
                module="unique",
                module_options={"enable_backward": False, "fast_math": True},
                **options,
            )
        else:
            kernel = gabor.surface_kernel()
        for case, (noise, (p, n_, u, v)) in cases.items():
            if label != "default" and case.startswith("random/morton +"):
                continue
            n = p.shape[0]
            out = wp.empty(n, dtype=wp.float32, device=dev)
            prm = noise.params(3)

            def launch(kernel=kernel, p=p, n_=n_, u=u, v=v, out=out, prm=prm, n=n, block=block):
                wp.launch(
                    kernel,
                    dim=n,
                    inputs=[p, n_, u, v, prm, float(gabor.MAX_BOX_CELLS)],
                    outputs=[out],
                    device=dev,
                    block_dim=block,
                )

            try:
                seconds = statistics.median(bench_noise.event_seconds(launch, dev, args.repeats))
            except Exception as exc:  # a variant that does not build: say so, go on
                print(f"{label:28} {case:32} failed: {exc}")
                continue
            rate = n / seconds / 1e9
            rows.append({"variant": label, "case": case, "n": n, "G_samples_per_s": rate})
            print(f"{label:28} {case:32} {rate:7.3f} G samples/s", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"gpu": wp.get_device(dev).name, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()

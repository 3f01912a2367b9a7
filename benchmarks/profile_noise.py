"""One launch of each filtered kernel on resident CUDA arrays, for Nsight Compute.

ncu --section SpeedOfLight --kernel-name regex:gabor_ python benchmarks/profile_noise.py
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import warp as wp  # noqa: E402

from benchmarks.bench_noise import make_inputs  # noqa: E402
from warp_kernels import GaborNoise, gabor  # noqa: E402
from warp_kernels.noise import EvalContext  # noqa: E402

device = "cuda:0"
n = int(sys.argv[1]) if len(sys.argv) > 1 else 4_000_000
noise = GaborNoise(frequency=4.0, bandwidth=1.0, impulses=16.0)
gabor.load(device)
points, normals, footprint, planar_fp = make_inputs(n, 0.1, noise.frequency)
for mode in ("planar", "solid", "surface"):
    vec = wp.vec2 if mode == "planar" else wp.vec3
    fp = planar_fp if mode == "planar" else footprint
    pts = wp.array(points[:, :2] if mode == "planar" else points, dtype=vec, device=device)
    fu = wp.array(np.ascontiguousarray(fp[:, :, 0]), dtype=vec, device=device)
    fv = wp.array(np.ascontiguousarray(fp[:, :, 1]), dtype=vec, device=device)
    nrm = wp.array(normals, dtype=wp.vec3, device=device) if mode == "surface" else None
    noise.launch(EvalContext(pts, nrm, fu, fv, mode=mode, device=device))
wp.synchronize_device(device)

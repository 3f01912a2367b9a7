"""Issue 5's quality bar: does one filtered sample per pixel anti-alias the far field?

Two scenes: a plane receding to the horizon (a two-triangle quad, 2000 units wide, seen
from 1 unit above it) and a sphere (trimesh icosphere) seen whole. For each, three renders
of the raw noise value:

    reference   unfiltered noise, `--ref-spp` samples per pixel drawn from the Gaussian
                pixel filter (sigma 0.5 px): the pixel-filtered noise, by brute force
    filtered    1 sample per pixel, the footprint J = 0.5 [dp/dx, dp/dy] (analytic filter)
    unfiltered  1 sample per pixel at the pixel centre, no filter (point sampling)

Pixels covered by every sample of the reference are split into near / mid / far bands by
depth terciles; the table gives each render's RMSE against the reference, in units of the
noise's standard deviation. The bar: in the far band, filtered RMSE <= 1/4 unfiltered RMSE.

    .venv/bin/python benchmarks/render_quality.py [--size 192] [--ref-spp 256] [--out q.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
import trimesh

from warp_kernels import GaborNoise, render
from warp_kernels.camera import Camera
from warp_kernels.mesh import RayMesh


def plane_scene(size: int):
    half = 1000.0
    vertices = np.array([[-half, 0, -half], [half, 0, -half], [half, 0, half], [-half, 0, half]])
    faces = np.array([[0, 2, 1], [0, 3, 2]])
    # eye 1 unit up, looking 6 degrees down: the horizon sits in the upper part of the image
    camera = Camera(
        position=(0.0, 1.0, 0.0),
        look_at=(0.0, 1.0 - math.tan(math.radians(6.0)), -1.0),
        fov_deg=40.0,
        width=size,
        height=size,
    )
    return vertices, faces, None, camera


def sphere_scene(size: int):
    mesh = trimesh.creation.icosphere(subdivisions=5)
    vertices = np.asarray(mesh.vertices)
    normals = vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
    camera = Camera(position=(0.0, 0.0, 3.2), look_at=(0.0, 0.0, 0.0), width=size, height=size)
    return vertices, np.asarray(mesh.faces), normals, camera


# noise frequency per 192 pixels of image: the same pixels per cycle at every --size
# (plane: ~8 px per cycle at the bottom row; sphere: ~4 px per cycle at its centre)
SCENES = {"plane": (plane_scene, 2.0, 3), "sphere": (sphere_scene, 24.0, 5)}


def bands(depth: np.ndarray, valid: np.ndarray) -> dict[str, np.ndarray]:
    """Near / mid / far masks: terciles of depth over the valid pixels."""
    q1, q2 = np.quantile(depth[valid], [1 / 3, 2 / 3])
    return {
        "near": valid & (depth <= q1),
        "mid": valid & (depth > q1) & (depth <= q2),
        "far": valid & (depth > q2),
    }


def measure(name: str, size: int, ref_spp: int, device: str) -> dict:
    make, frequency, seed = SCENES[name]
    noise = GaborNoise(frequency=frequency * size / 192, bandwidth=1.0, impulses=16.0, seed=seed)
    vertices, faces, normals, camera = make(size)
    mesh = RayMesh(vertices, faces, normals, device=device)
    sigma = render.noise_sigma(noise, "surface")
    t0 = time.perf_counter()
    ref = render.render_mesh(mesh, noise, camera, spp=ref_spp, filtered=False)
    t_ref = time.perf_counter() - t0
    t0 = time.perf_counter()
    fil = render.render_mesh(mesh, noise, camera, spp=1, filtered=True)
    t_fil = time.perf_counter() - t0
    t0 = time.perf_counter()
    unf = render.render_mesh(mesh, noise, camera, spp=1, filtered=False)
    t_unf = time.perf_counter() - t0
    valid = (ref.mask >= 1.0) & (fil.mask >= 1.0)
    rows = {}
    for band, m in bands(fil.depth, valid).items():
        e_f = float(np.sqrt(np.mean((fil.value[m] - ref.value[m]) ** 2)) / sigma)
        e_u = float(np.sqrt(np.mean((unf.value[m] - ref.value[m]) ** 2)) / sigma)
        rows[band] = {
            "pixels": int(m.sum()),
            "depth": [float(fil.depth[m].min()), float(fil.depth[m].max())],
            "ref_std": float(ref.value[m].std() / sigma),
            "rmse_filtered": e_f,
            "rmse_unfiltered": e_u,
            "ratio": e_f / e_u if e_u > 0 else math.nan,
        }
    return {
        "scene": name,
        "size": size,
        "ref_spp": ref_spp,
        "frequency": noise.frequency,
        "seconds": {"reference": t_ref, "filtered": t_fil, "unfiltered": t_unf},
        "bands": rows,
        "passes": rows["far"]["ratio"] <= 0.25,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=192, help="image width = height, pixels")
    ap.add_argument("--ref-spp", type=int, default=256, help="samples of the reference")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--scenes", default="plane,sphere")
    ap.add_argument("--out", help="write the results as JSON here")
    args = ap.parse_args(argv)
    render.load(args.device)
    results = [measure(s, args.size, args.ref_spp, args.device) for s in args.scenes.split(",")]
    print(f"RMSE vs {args.ref_spp}-spp unfiltered reference, units of sigma; {args.size}^2 px")
    print(
        f"{'scene':8} {'band':5} {'pixels':>7} {'depth':>15} {'ref std':>8} "
        f"{'filtered':>9} {'unfilt.':>8} {'ratio':>6}"
    )
    for r in results:
        for band, row in r["bands"].items():
            lo, hi = row["depth"]
            print(
                f"{r['scene']:8} {band:5} {row['pixels']:7d} {lo:7.2f}-{hi:<7.1f} "
                f"{row['ref_std']:8.3f} {row['rmse_filtered']:9.3f} "
                f"{row['rmse_unfiltered']:8.3f} {row['ratio']:6.3f}"
            )
        secs = ", ".join(f"{k} {v:.1f} s" for k, v in r["seconds"].items())
        verdict = "PASS" if r["passes"] else "FAIL"
        print(f"{r['scene']:8} far-band bar (ratio <= 0.25): {verdict}   [{secs}]")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"device": args.device, "results": results}, fh, indent=2)
    return 0 if all(r["passes"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())

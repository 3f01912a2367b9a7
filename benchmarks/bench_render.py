"""Time a filtered render of a ~1 M triangle mesh: BVH build, ray cast + noise, encoding.

The mesh is a trimesh icosphere (subdivisions 8: 1.31 M faces, 655 k vertices), radially
displaced by a few low-frequency waves so that rays meet a non-trivial BVH, with smooth
vertex normals. It is framed automatically (three-quarter view) and rendered in surface mode
with one filtered sample per pixel. Stages:

    bvh_build      wp.Mesh construction on the device (median of --repeat builds)
    ray_cast       camera rays, mesh_query_ray, texture context (median of --repeat renders)
    noise          hit compaction, the noise's launch on the hits, scatter (all on the device)
    shade          colormap, light, accumulation, resolve on the device
    encode_png     what the service sends: 8-bit RGB quantised on the device (`rgb8`, its
                   copy to the host included) and PNG bytes in memory (service/png.py:
                   imagecodecs, zlib level 1, 'sub' filter)
    encode_png_oiio_l1  the former way, for comparison: float -> uint8 on the host and an
                   OpenImageIO PNG at zlib level 1 through a temporary file

    .venv/bin/python benchmarks/bench_render.py --device cpu|cuda [--size 1024] \
        [--subdivisions 8] [--repeat 3] [--out timings.json]
Needs numpy, warp, trimesh, imagecodecs and OpenImageIO.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time

import numpy as np
import trimesh

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from service.answers.png import png_bytes  # noqa: E402
from warp_kernels import GaborNoise, _runtime, render  # noqa: E402
from warp_kernels.camera import frame_mesh  # noqa: E402
from warp_kernels.mesh import RayMesh  # noqa: E402


def displaced_sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, faces, vertex normals) of a radially displaced icosphere."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(m.vertices)
    f = np.asarray(m.faces)
    bump = 0.04 * np.sin(5 * v[:, 0]) * np.sin(4 * v[:, 1] + 1) * np.sin(6 * v[:, 2] + 2)
    v = v * (1.0 + bump)[:, None]
    # area-weighted vertex normals: sum of the (unnormalised) face normals
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.stack([np.bincount(f.ravel(), np.repeat(fn[:, k], 3), len(v)) for k in range(3)], 1)
    return v, f, n / np.linalg.norm(n, axis=1, keepdims=True)


def encode_png(color: np.ndarray, level: int | None = None) -> bytes:
    """(H, W, 3) float in [0, 1] -> PNG bytes through OpenImageIO and a temporary file.

    level : zlib compression level 0-9 (None: OpenImageIO's default, 6).
    """
    import OpenImageIO as oiio

    img = (np.clip(color, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    fd, path = tempfile.mkstemp(suffix=".png")
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(path)
        if out is None:
            raise RuntimeError(f"OpenImageIO: {oiio.geterror()}")
        spec = oiio.ImageSpec(img.shape[1], img.shape[0], 3, "uint8")
        if level is not None:
            spec.attribute("png:compressionLevel", int(level))
        out.open(path, spec)
        out.write_image(img)
        out.close()
        with open(path, "rb") as fh:
            return fh.read()
    finally:
        os.unlink(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", help="cpu or cuda (cuda:0)")
    ap.add_argument("--size", type=int, default=1024, help="image width = height, pixels")
    ap.add_argument("--subdivisions", type=int, default=8, help="icosphere subdivisions")
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions (median)")
    ap.add_argument("--frequency", type=float, default=16.0)
    ap.add_argument("--out", help="write the timings as JSON here")
    args = ap.parse_args(argv)
    dev = _runtime.resolve_device("cuda:0" if args.device == "cuda" else args.device)

    t0 = time.perf_counter()
    vertices, faces, normals = displaced_sphere(args.subdivisions)
    t_mesh = time.perf_counter() - t0
    t0 = time.perf_counter()
    render.load(dev)
    t_load = time.perf_counter() - t0
    noise = GaborNoise(frequency=args.frequency, bandwidth=1.0, impulses=16.0, seed=1)
    camera = frame_mesh(vertices, width=args.size, height=args.size)

    # warm-up: first launches, allocator, thread pool
    small = frame_mesh(vertices, width=64, height=64)
    warm = RayMesh(vertices, faces, normals, device=dev)
    render.render_mesh(warm, noise, small)

    builds, runs, encodes, encodes_fast = [], [], [], []
    result = None
    for _ in range(max(1, args.repeat)):
        mesh = RayMesh(vertices, faces, normals, device=dev)
        builds.append(mesh.build_seconds)
        result = render.render_mesh(mesh, noise, camera)
        runs.append(result.timings)
        t0 = time.perf_counter()
        png = png_bytes(result.rgb8())
        encodes.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        png_fast = encode_png(result.color, level=1)
        encodes_fast.append(time.perf_counter() - t0)

    def med(key):
        return statistics.median(r[key] for r in runs)

    stages = {
        "bvh_build": statistics.median(builds),
        "ray_cast": med("ray_cast"),
        "noise": med("noise"),
        "shade": med("shade"),
        "encode_png": statistics.median(encodes),
        "encode_png_oiio_l1": statistics.median(encodes_fast),
    }
    stages["ray_cast+noise"] = stages["ray_cast"] + stages["noise"]
    stages["total"] = sum(stages[k] for k in ("bvh_build", "ray_cast", "noise", "shade"))
    stages["total"] += stages["encode_png"]
    hits = int((result.mask > 0).sum())
    info = {
        "device": dev,
        "device_name": str(__import__("warp").get_device(dev).name),
        "host": platform.node(),
        "cpu_threads": _runtime.cpu_threads(),
        "size": args.size,
        "faces": int(len(faces)),
        "vertices": int(len(vertices)),
        "hit_pixels": hits,
        "png_bytes": len(png),
        "png_oiio_l1_bytes": len(png_fast),
        "repeat": args.repeat,
        "mesh_generation_s": t_mesh,
        "kernel_load_s": t_load,
        "seconds": stages,
    }
    print(
        f"filtered surface render {args.size}x{args.size}, {len(faces):,} faces, "
        f"{hits:,} hit pixels, device {dev} ({info['device_name']}, "
        f"{info['cpu_threads']} CPU threads); median of {args.repeat}"
    )
    print(f"  (mesh generation {t_mesh:.2f} s, kernel load/compile {t_load:.2f} s: not counted)")
    print(f"  {'stage':16} {'ms':>10}")
    for k, v in stages.items():
        print(f"  {k:16} {1000 * v:10.1f}")
    print(f"  noise throughput {hits / stages['noise'] / 1e6:.2f} M filtered points/s")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(info, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

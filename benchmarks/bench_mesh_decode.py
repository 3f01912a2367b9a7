"""Mesh decoding speed: the 25 MB binary PLY of 1.31 M faces, and its STL and GLB twins.

The mesh is `bench_render.py`'s displaced icosphere (subdivisions 8: 1.31 M triangles,
655 k vertices) written as binary PLY (x y z float, `list uchar int` faces: 25 MB), as a
PLY of the same surface in quads and triangles mixed at random (the worst case of the
run-by-run list decoding: a run ends at every change of polygon size), as binary STL, as
GLB and as OBJ with normals (`v`, `vn`, `f v//vn`). Each is decoded by
`service.meshio.read_mesh` (the file as read: file vertices, objects, triangles) and by
`service.meshes.read_mesh` (plus the render mesh: split vertices, smooth normals in
numpy), by the render route's decode (`read_mesh(device_normals=True)` + `checked_mesh` on
--device: the smooth normals made on the device, left there), against trimesh's and
plyfile's readers for reference.

    python benchmarks/bench_mesh_decode.py [--subdivisions 8] [--repeat 3]
        [--device cpu] [--formats ply,ply_mixed,stl,glb,obj]

Prints one JSON object: wall and CPU seconds (best of --repeat) and MB per CPU second
per reader and file.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time

import numpy as np
import trimesh
import warp as wp

sys.path.insert(0, __file__.rsplit("/", 2)[0])

from benchmarks.bench_render import displaced_sphere  # noqa: E402
from service import meshio
from service.bodies import meshes
from warp_kernels import render  # noqa: E402


def best(fn, repeat: int) -> tuple[float, float]:
    """(best wall seconds, best process CPU seconds): on a shared machine the CPU time of
    this single-threaded work is the steadier figure."""
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def mixed_quads(vertices, faces, seed=0):
    """The same surface with a random half of the triangle pairs (i, i + 1) merged into a
    quad when they share an edge: sizes 3 and 4 in random order."""
    rng = np.random.default_rng(seed)
    polys, k = [], 0
    while k < len(faces):
        a, b = faces[k], faces[k + 1] if k + 1 < len(faces) else None
        shared = None if b is None else set(a) & set(b)
        if b is not None and len(shared) == 2 and rng.random() < 0.5:
            (extra,) = set(b) - shared
            i = next(j for j in range(3) if a[j] not in shared)
            ring = [a[i], a[(i + 1) % 3], extra, a[(i + 2) % 3]]
            polys.append(ring)
            k += 2
        else:
            polys.append(list(a))
            k += 1
    sizes = np.array([len(p) for p in polys])
    rec = 1 + 4 * sizes
    buf = bytearray()
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(polys)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    buf += header.encode()
    buf += np.asarray(vertices, "<f4").tobytes()
    body = bytearray(int(rec.sum()))
    pos = 0
    for p in polys:
        body[pos] = len(p)
        body[pos + 1 : pos + 1 + 4 * len(p)] = np.asarray(p, "<i4").tobytes()
        pos += 1 + 4 * len(p)
    return bytes(buf + body), sizes


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--subdivisions", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--device", default="cpu", help="Warp device of the render decode")
    ap.add_argument("--formats", default="ply,ply_mixed,stl,glb,obj")
    args = ap.parse_args()
    formats = args.formats.split(",")
    render.load(args.device)
    v, f, _ = displaced_sphere(args.subdivisions)
    mesh = trimesh.Trimesh(v, f, process=False)
    writers = {
        "ply": lambda: mesh.export(file_type="ply"),
        "stl": lambda: mesh.export(file_type="stl"),
        "glb": lambda: trimesh.Scene(mesh).export(file_type="glb"),
        "obj": lambda: mesh.export(file_type="obj", include_normals=True).encode(),
    }
    files = {k: writers[k]() for k in formats if k in writers}
    sizes = np.zeros(1)
    if "ply_mixed" in formats:
        files["ply_mixed"], sizes = mixed_quads(v, f)
    out = {
        "device": args.device,
        "faces": len(f),
        "vertices": len(v),
        "mixed_ply_runs": int(1 + np.count_nonzero(np.diff(sizes))),
        "bytes": {k: len(b) for k, b in files.items()},
        "seconds": {},
        "cpu_seconds": {},
        "MB_per_s": {},  # file bytes per CPU second
    }

    def record(name, fmt, fn):
        wall, cpu = best(fn, args.repeat)
        out["seconds"][name] = round(wall, 4)
        out["cpu_seconds"][name] = round(cpu, 4)
        out["MB_per_s"][name] = round(len(files[fmt]) / cpu / 1e6, 1)

    def render_decode(d, k):
        """The render route's decode: normals made on the device, waited for."""
        mesh = meshes.read_mesh(d, k, 10**8, 10**8, device_normals=True)
        checked = meshes.checked_mesh(mesh, args.device)
        wp.synchronize_device(args.device)
        return checked

    for fmt in formats:
        kind = "ply" if fmt.startswith("ply") else fmt
        data = files[fmt]
        record(f"meshio.read_mesh {fmt}", fmt, lambda d=data, k=kind: meshio.read_mesh(d, k))
        record(
            f"meshes.read_mesh {fmt}",
            fmt,
            lambda d=data, k=kind: meshes.read_mesh(d, k, 10**8, 10**8),
        )
        record(
            f"meshes.checked_mesh {fmt} (numpy normals)",
            fmt,
            lambda d=data, k=kind: meshes.checked_mesh(meshes.read_mesh(d, k, 10**8, 10**8)),
        )
        record(
            f"render decode {fmt} (device normals)", fmt, lambda d=data, k=kind: render_decode(d, k)
        )
        if fmt != "ply_mixed":
            record(
                f"trimesh.load {fmt}",
                fmt,
                lambda d=data, k=kind: trimesh.load(io.BytesIO(d), file_type=k, process=False),
            )
    if (
        args.subdivisions <= 7 and "ply_mixed" in formats
    ):  # plyfile's per-element lists: minutes at 1.31 M faces
        import plyfile

        record(
            "plyfile.PlyData.read ply_mixed",
            "ply_mixed",
            lambda: plyfile.PlyData.read(io.BytesIO(files["ply_mixed"])),
        )
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Process CPU ms of a render's host stages for a large mesh upload, in process (no HTTP).

What `POST /v1/render` does on the host with an icosphere(8) binary PLY (1.31 M faces,
25 MB) besides the GPU's work: the multipart parse of a body already in hand, the mesh
read, `check_mesh`, the render mesh's preparation besides its BVH build (checks, device
arrays, smooth normals; on the CPU device the normals' kernels are most of it) and the
automatic camera. Each figure is the median of `--repeat` calls after a warm-up.

Run from another checkout's root (its packages first on PYTHONPATH) to time that tree:
trees from before the render mesh was checked and uploaded once (no `meshes.ray_mesh`)
are timed through their own functions (the form parser, `checked_mesh` then `RayMesh`,
whose BVH build's seconds are left out).

Usage: python benchmarks/bench_render_host.py [--subdiv 8] [--repeat 7]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import httpx
import trimesh

from service.bodies import meshes
from warp_kernels.camera import frame_mesh
from warp_kernels.mesh import RayMesh, check_mesh


def cpu_ms(fn, repeat: int) -> float:
    fn()
    xs = []
    for _ in range(repeat):
        c0 = time.process_time()
        fn()
        xs.append(time.process_time() - c0)
    return round(statistics.median(xs) * 1e3, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subdiv", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    mesh = trimesh.creation.icosphere(args.subdiv).export(file_type="ply")
    files = {"mesh": ("s.ply", mesh, "application/octet-stream")}
    built = httpx.Request("POST", "http://x/v1/render", files=files, data={"params": "{}"})
    body, ctype = built.read(), built.headers["content-type"]
    pieces = [body[i : i + 65536] for i in range(0, len(body), 65536)]  # as uvicorn's
    merged = hasattr(meshes, "ray_mesh")
    if merged:
        from service.bodies.multipart import split_multipart

        def parse() -> bytes:
            buf = bytearray(len(body))
            view, seen = memoryview(buf), 0
            for p in pieces:
                view[seen : seen + len(p)] = p
                seen += len(p)
            return bytes(split_multipart(buf, ctype, 6)["mesh"][1])
    else:  # the form parser with spooled files of earlier trees
        import collections

        from starlette.datastructures import Headers

        from service import multipart

        def parse() -> bytes:
            headers = Headers({"content-type": ctype})
            form = multipart.parse_form(collections.deque(pieces), headers, 2, 4)
            f = form["mesh"].file
            data = f.read()
            f.close()
            return data

    assert parse() == mesh
    out = {"multipart parse": cpu_ms(parse, args.repeat)}
    read = (mesh, "ply", 10**8, 10**8, None)
    m = meshes.read_mesh(*read, device_normals=True)
    out["read_mesh"] = cpu_ms(lambda: meshes.read_mesh(*read, device_normals=True), args.repeat)
    out["check_mesh"] = cpu_ms(lambda: check_mesh(m.vertices, m.faces), args.repeat)
    if merged:
        out["mesh prep besides the BVH"] = cpu_ms(lambda: meshes.ray_mesh(m, "cpu"), args.repeat)
    else:
        v, f, n, uv = meshes.checked_mesh(m, "cpu")
        xs = []
        for _ in range(args.repeat + 1):
            c0 = time.process_time()
            meshes.checked_mesh(m, "cpu")
            ray_mesh = RayMesh(v, f, n, uv, device="cpu")
            xs.append(time.process_time() - c0 - ray_mesh.build_seconds)
        out["mesh prep besides the BVH"] = round(statistics.median(xs[1:]) * 1e3, 1)
    out["frame_mesh"] = cpu_ms(lambda: frame_mesh(m.vertices, 256, 256), args.repeat)
    print(
        f"icosphere({args.subdiv}) {len(m.faces)} faces, {len(mesh) / 1e6:.1f} MB PLY; "
        f"process CPU ms, median of {args.repeat}: {json.dumps(out)}"
    )


if __name__ == "__main__":
    main()

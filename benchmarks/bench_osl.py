"""Filtered Gabor noise per second: this project's CPU kernels against OSL's `gabor` noise in
Blender's Cycles, in one run on one machine.

Cycles (bpy from PyPI, with its OSL shading system on the CPU) renders a plane seen
straight on by an orthographic camera, one sample per pixel, through an OSL script whose
emission is `noise("gabor", P * scale, "anisotropic", 0, "bandwidth", 1, "impulses", 16,
"do_filter", 1)`: OSL filters with the ray differentials Dx(P), Dy(P), here 0.1 wavelength
wide. The same render with a script that returns a constant is the renderer's own cost
(rays, film, shader calls); the difference is the noise's. Our side evaluates the same
number of filtered points (a grid on a plane, normals +z, footprints 0.1 wavelength wide,
isotropic, bandwidth 1, 16 impulses) with `GaborNoise.evaluate` on every core. The rounds
alternate between the two, so that both see the same machine.

    python benchmarks/bench_osl.py [--bpy-python .venv-bpy/bin/python] [--res 1024]
        [--rounds 3] [--threads 2] [--out results.json]

The bpy interpreter is `make test-blender`'s `.venv-bpy`. OSL's gabor noise fixes its own
frequency (about one cycle per unit, measured from the spectrum of an unfiltered render),
so its footprint is set in those units; the cost hardly depends on the footprint at 0.1
wavelength (`bench_noise.py`'s sweep).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from warp_kernels import GaborNoise  # noqa: E402

SHADERS = {
    "gabor": """shader bench_gabor(float Scale = 1.0, output color Cout = 0)
{
    float n = noise("gabor", P * Scale, "anisotropic", 0, "bandwidth", 1.0,
                    "impulses", 16.0, "do_filter", 1);
    Cout = color(0.5 + 0.1 * n);
}
""",
    "constant": """shader bench_constant(float Scale = 1.0, output color Cout = 0)
{
    Cout = color(0.5 + 1e-6 * P[0] * Scale);
}
""",
}

# run by the bpy interpreter: argv = shader path, scale, res, threads, repeats
CYCLES = r"""
import json, sys, time
import bpy
shader, scale, res, threads, repeats = sys.argv[-5:]
scale, res, threads, repeats = float(scale), int(res), int(threads), int(repeats)
# Cycles' OSL script nodes read their parameters through oslquery, bundled with bpy
sys.path.append(bpy.utils.system_resource("PYTHON") + "/lib/python3.11/site-packages")
bpy.ops.wm.read_factory_settings(use_empty=True)
sc = bpy.context.scene
sc.render.engine = "CYCLES"
sc.cycles.device = "CPU"
sc.cycles.shading_system = True  # OSL
sc.cycles.samples = 1
sc.cycles.use_denoising = False
sc.cycles.max_bounces = 0
sc.cycles.pixel_filter_type = "BOX"
sc.render.threads_mode = "FIXED"
sc.render.threads = threads
sc.render.resolution_x = sc.render.resolution_y = res
sc.render.resolution_percentage = 100
bpy.ops.mesh.primitive_plane_add(size=2.0)
plane = bpy.context.active_object
mat = bpy.data.materials.new("bench")
mat.use_nodes = True
nodes = mat.node_tree.nodes
nodes.clear()
script = nodes.new("ShaderNodeScript")
script.mode = "EXTERNAL"
script.filepath = shader
script.inputs["Scale"].default_value = scale
emit = nodes.new("ShaderNodeEmission")
out = nodes.new("ShaderNodeOutputMaterial")
mat.node_tree.links.new(script.outputs["Cout"], emit.inputs["Color"])
mat.node_tree.links.new(emit.outputs[0], out.inputs["Surface"])
plane.data.materials.append(mat)
cam = bpy.data.cameras.new("cam")
cam.type = "ORTHO"
cam.ortho_scale = 2.0
obj = bpy.data.objects.new("cam", cam)
sc.collection.objects.link(obj)
obj.location = (0.0, 0.0, 3.0)
sc.camera = obj
bpy.ops.render.render()  # warm: the shader's compile, the scene's BVH
times = []
for _ in range(repeats):
    t0 = time.perf_counter()
    bpy.ops.render.render()
    times.append(time.perf_counter() - t0)
print("BENCH " + json.dumps(times), flush=True)
"""


def cycles_seconds(bpy_python, shader_path, scale, res, threads, repeats, script) -> float:
    """Median seconds of one Cycles render of `shader_path` (after a warm render)."""
    out = subprocess.run(
        [bpy_python, script, shader_path, str(scale), str(res), str(threads), str(repeats)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    for line in out.stdout.splitlines():
        if line.startswith("BENCH "):
            return statistics.median(json.loads(line[6:]))
    raise RuntimeError(f"Cycles run failed:\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")


def ours_seconds(noise, n_side, mode, repeats, tilted=False) -> float:
    """Median wall seconds of one filtered evaluate of n_side^2 plane points: the plane
    z = 0 as Cycles sees it, or (tilted) one of normal (1, 2, 3) / |.|, which crosses
    more of the noise's cells for the slab of a surface point's support to reach."""
    wavelength = 1.0 / noise.frequency
    step = 0.1 * wavelength  # one pixel: 0.1 wavelength, as OSL's differentials here
    n = np.array([0.0, 0.0, 1.0])
    if tilted:
        n = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
    u = np.cross(n, [1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.cross(n, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    i, j = np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij")
    points = (i.reshape(-1, 1) * u + j.reshape(-1, 1) * v) * step
    points = points.astype(np.float32)
    normals = np.tile(n.astype(np.float32), (len(points), 1))
    footprint = np.tile(np.stack([u, v], 1).astype(np.float32) * step, (len(points), 1, 1))

    def run():
        return noise.evaluate(points, normals=normals, footprint=footprint, mode=mode, device="cpu")

    run()  # warm: kernel load
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bpy-python", default=".venv-bpy/bin/python")
    ap.add_argument("--res", type=int, default=1024)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--osl-frequency", type=float, default=1.0, help="OSL gabor's cycles/unit")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    n = args.res * args.res
    # the plane spans 2 units over `res` pixels: a pixel is 0.1 wavelength at this scale
    scale = 0.1 * args.res / 2.0 / args.osl_frequency
    noise = GaborNoise(frequency=4.0, bandwidth=1.0, impulses=16.0, truncation=0.05)
    rows = {"osl_gabor": [], "osl_constant": [], "surface": [], "surface_tilted": [], "solid": []}
    with tempfile.TemporaryDirectory() as tmp:
        paths = {}
        for name, text in SHADERS.items():
            paths[name] = os.path.join(tmp, f"{name}.osl")
            with open(paths[name], "w") as f:
                f.write(text)
        script = os.path.join(tmp, "cycles_bench.py")
        with open(script, "w") as f:
            f.write(CYCLES)
        for r in range(args.rounds):
            for name in ("gabor", "constant"):
                rows[f"osl_{name}"].append(
                    cycles_seconds(
                        args.bpy_python,
                        paths[name],
                        scale,
                        args.res,
                        args.threads,
                        args.repeats,
                        script,
                    )
                )
            for mode in ("surface", "solid"):
                rows[mode].append(ours_seconds(noise, args.res, mode, args.repeats))
            rows["surface_tilted"].append(
                ours_seconds(noise, args.res, "surface", args.repeats, tilted=True)
            )
            print(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.3f} s" for k, v in rows.items()))
    med = {k: statistics.median(v) for k, v in rows.items()}
    osl_noise = med["osl_gabor"] - med["osl_constant"]
    result = {
        "points": n,
        "threads": args.threads,
        "load_average": os.getloadavg(),
        "seconds": med,
        "osl_gabor_M_per_s": n / osl_noise / 1e6,
        "osl_render_M_per_s": n / med["osl_gabor"] / 1e6,
        "surface_M_per_s": n / med["surface"] / 1e6,
        "surface_tilted_M_per_s": n / med["surface_tilted"] / 1e6,
        "solid_M_per_s": n / med["solid"] / 1e6,
    }
    result["surface_over_osl"] = result["surface_M_per_s"] / result["osl_gabor_M_per_s"]
    result["surface_tilted_over_osl"] = (
        result["surface_tilted_M_per_s"] / result["osl_gabor_M_per_s"]
    )
    result["solid_over_osl"] = result["solid_M_per_s"] / result["osl_gabor_M_per_s"]
    print(json.dumps(result, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()

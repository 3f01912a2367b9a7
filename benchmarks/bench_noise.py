"""Samples per second of GaborNoise.evaluate, per mode, filtered and unfiltered.

Settings follow the usual comparison point (isotropic, 16 impulses per kernel, bandwidth 1
octave, t = 0.05). The CPU figures are wall-clock throughput of `evaluate` (numpy in, numpy
out) using every core; beside them the samples per CPU-second of the process (all its
threads), which a shared machine disturbs far less than wall-clock time (on k idle cores
the wall-clock rate is about k times it). On CUDA two figures: `evaluate` end to end
(host copies included) and the kernel alone on arrays already resident on the device
(timed with CUDA events, median of repeats). A sweep of footprint widths shows the cost
of distant pixels.

    python benchmarks/bench_noise.py [--device cpu|cuda|all] [--n N] [--out results.json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import warp as wp  # noqa: E402

from warp_kernels import GaborNoise, _runtime, analytic, coherence, gabor  # noqa: E402
from warp_kernels.noise import EvalContext  # noqa: E402

MODES = ("planar", "solid", "surface")


def make_inputs(n: int, wavelengths: float, frequency: float, seed: int = 0):
    """Random points, normals and tangent footprints `wavelengths` wavelengths wide."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-10.0, 10.0, (n, 3)).astype(np.float32)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    width = wavelengths / frequency
    footprint = np.stack([t1, t2], axis=2) * width  # (n, 3, 2), orthogonal columns
    planar_fp = np.tile(np.eye(2) * width, (n, 1, 1))
    return points, normals.astype(np.float32), footprint.astype(np.float32), planar_fp


def time_call(fn, repeats: int) -> float:
    return time_call_cpu(fn, repeats)[0]


def time_call_cpu(fn, repeats: int) -> tuple[float, float]:
    """Median wall-clock and median process CPU seconds of one call."""
    fn()  # warm
    times, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(times), statistics.median(cpu)


def bench_evaluate(noise, n, device, wavelengths, repeats):
    points, normals, footprint, planar_fp = make_inputs(n, wavelengths, noise.frequency)
    rows = []
    for mode in MODES:
        for filtered in (False, True):
            pts = points[:, :2] if mode == "planar" else points
            fp = (planar_fp if mode == "planar" else footprint) if filtered else None
            nrm = normals if mode == "surface" else None

            def run(pts=pts, fp=fp, nrm=nrm, mode=mode):
                return noise.evaluate(pts, normals=nrm, footprint=fp, mode=mode, device=device)

            seconds, cpu_seconds = time_call_cpu(run, repeats)
            rows.append(
                {
                    "device": device,
                    "what": "evaluate",
                    "mode": mode,
                    "filtered": filtered,
                    "n": n,
                    "seconds": seconds,
                    "samples_per_s": n / seconds,
                    "samples_per_cpu_s": n / cpu_seconds,
                }
            )
    return rows


def device_inputs(inputs, mode: str, device: str):
    """`make_inputs`' arrays on the device for `mode`: points, normals, footprint columns."""
    points, normals, footprint, planar_fp = inputs
    vec = wp.vec2 if mode == "planar" else wp.vec3
    pts = wp.array(points[:, :2] if mode == "planar" else points, dtype=vec, device=device)
    nrm = wp.array(normals, dtype=wp.vec3, device=device)
    fp = planar_fp if mode == "planar" else footprint
    fu = wp.array(np.ascontiguousarray(fp[:, :, 0]), dtype=vec, device=device)
    fv = wp.array(np.ascontiguousarray(fp[:, :, 1]), dtype=vec, device=device)
    return pts, nrm, fu, fv


def event_seconds(launch, device: str, repeats: int) -> list[float]:
    """Seconds of each of `repeats` calls of launch() on `device`, by CUDA events, after a
    warm call (module load, first allocations)."""
    launch()
    wp.synchronize_device(device)
    times = []
    for _ in range(repeats):
        start = wp.Event(device, enable_timing=True)
        stop = wp.Event(device, enable_timing=True)
        wp.record_event(start)
        launch()
        wp.record_event(stop)
        wp.synchronize_device(device)
        times.append(wp.get_event_elapsed_time(start, stop) / 1000.0)
    return times


def bench_cuda_kernel(noise, n, device, wavelengths, repeats):
    """The kernel alone, arrays resident on the GPU, timed with CUDA events."""
    inputs = make_inputs(n, wavelengths, noise.frequency)
    rows = []
    for mode in MODES:
        pts, nrm, fu, fv = device_inputs(inputs, mode, device)
        out = wp.empty(n, dtype=wp.float32, device=device)
        for filtered in (False, True):
            kwargs = dict(normals=nrm if mode == "surface" else None, mode=mode, device=device)
            if filtered:
                kwargs.update(footprint_u=fu, footprint_v=fv)
            for what in ("kernel", "kernel-in-order"):
                # "kernel": launch as a caller would (incoherent points are sorted by cell
                # first, `warp_kernels.coherence`); "kernel-in-order": the points as given
                scope = coherence.coherent_points if what != "kernel" else contextlib.nullcontext
                with scope():
                    times = event_seconds(
                        lambda p=pts, kw=kwargs, o=out: noise.launch(EvalContext(p, **kw), o),
                        device,
                        repeats,
                    )
                seconds = statistics.median(times)
                rows.append(
                    {
                        "device": device,
                        "what": what,
                        "mode": mode,
                        "filtered": filtered,
                        "n": n,
                        "seconds": seconds,
                        "samples_per_s": n / seconds,
                        "spread": (max(times) - min(times)) / seconds,
                    }
                )
    return rows


def bench_distance(noise, n, device, repeats):
    """Surface mode, filtered, footprints from a fraction of a wavelength to far away."""
    rows = []
    for wavelengths in (0.01, 0.1, 0.3, 1.0, 2.0, 5.0, 20.0, 200.0):
        points, normals, footprint, _ = make_inputs(n, wavelengths, noise.frequency)
        seconds = time_call(
            lambda p=points, nr=normals, f=footprint: noise.evaluate(
                p, normals=nr, footprint=f, mode="surface", device=device
            ),
            repeats,
        )
        values = noise.evaluate(
            points, normals=normals, footprint=footprint, mode="surface", device=device
        )
        p = analytic.envelope_variance(noise.a)
        rows.append(
            {
                "device": device,
                "what": "distance",
                "wavelengths": wavelengths,
                "n": n,
                "samples_per_s": n / seconds,
                "std_over_sigma": float(values.std() / np.sqrt(noise.variance())),
                "footprint_over_kernel": wavelengths / noise.frequency / np.sqrt(p),
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="all", help="cpu, cuda or all")
    parser.add_argument("--n", type=int, default=0, help="points (default 200k CPU, 4M CUDA)")
    parser.add_argument(
        "--wavelengths",
        type=float,
        default=0.1,
        help="footprint width in wavelengths for the filtered rows",
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default="")
    args = parser.parse_args()

    _runtime.init()
    devices = []
    if args.device in ("cpu", "all"):
        devices.append("cpu")
    if args.device in ("cuda", "all") and wp.is_cuda_available():
        devices.append("cuda:0")
    noise = GaborNoise(frequency=4.0, bandwidth=1.0, impulses=16.0, spectrum="isotropic")
    rows = []
    info = {
        "machine": platform.processor() or platform.machine(),
        "cpu_threads": _runtime.cpu_threads(),
        "warp": wp.__version__,
    }
    for device in devices:
        start = time.perf_counter()
        gabor.load(device)
        info[f"load_s_{device}"] = time.perf_counter() - start
        if device.startswith("cuda"):
            info["gpu"] = wp.get_device(device).name
        n = args.n or (4_000_000 if device.startswith("cuda") else 200_000)
        rows += bench_evaluate(noise, n, device, args.wavelengths, args.repeats)
        if device.startswith("cuda"):
            rows += bench_cuda_kernel(noise, n, device, args.wavelengths, args.repeats * 4)
        rows += bench_distance(noise, n // 4, device, max(1, args.repeats // 2))

    print(json.dumps(info))
    print(f"{'device':8} {'what':9} {'mode':8} {'filtered':8} {'Msamples/s':>11} {'M/cpu-s':>8}")
    for r in rows:
        if r["what"] == "distance":
            continue
        per_cpu = r.get("samples_per_cpu_s") if r["device"] == "cpu" else None
        print(
            f"{r['device']:8} {r['what']:9} {r['mode']:8} {str(r['filtered']):8} "
            f"{r['samples_per_s'] / 1e6:11.3f} " + (f"{per_cpu / 1e6:8.3f}" if per_cpu else "")
        )
    print(f"\n{'device':8} {'footprint (wavelengths)':>24} {'Msamples/s':>11} {'std/sigma':>10}")
    for r in rows:
        if r["what"] == "distance":
            print(
                f"{r['device']:8} {r['wavelengths']:24.2f} {r['samples_per_s'] / 1e6:11.3f} "
                f"{r['std_over_sigma']:10.4f}"
            )
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"info": info, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()

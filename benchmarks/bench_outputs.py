"""Samples per second of every GaborNoise output relative to `value`, per mode, filtered
and unfiltered.

The settings are bench_noise.py's (isotropic, 16 impulses per kernel, bandwidth 1 octave,
t = 0.05, random points in [-10, 10]^3, footprints 0.1 wavelength wide). Each output is
timed through `evaluate` (numpy in, numpy out); the CPU rows also give samples per
CPU-second of the process, which a shared machine disturbs far less than wall-clock time.
On CUDA the kernels alone are timed too, on arrays resident on the device (CUDA events,
median of repeats): `launch` with the output, so the complex outputs include their
finalisation kernel. `ratio` is the output's throughput over `value`'s in the same row
group (same device, mode, filter, what).

    python benchmarks/bench_outputs.py [--device cpu|cuda:0] [--n N] [--repeats R]
        [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import warp as wp  # noqa: E402

from benchmarks.bench_noise import (  # noqa: E402
    MODES,
    device_inputs,
    event_seconds,
    make_inputs,
)
from warp_kernels import GaborNoise, _runtime, gabor  # noqa: E402
from warp_kernels.noise import OUTPUTS, EvalContext  # noqa: E402


def bench_evaluate(noise, n, device, wavelengths, repeats, outputs):
    """Each (mode, filter) group times its outputs round-robin, `repeats` rounds, so that a
    shared machine's drifting load falls on every output alike; medians per output."""
    points, normals, footprint, planar_fp = make_inputs(n, wavelengths, noise.frequency)
    rows = []
    for mode in MODES:
        for filtered in (False, True):
            pts = points[:, :2] if mode == "planar" else points
            fp = (planar_fp if mode == "planar" else footprint) if filtered else None
            nrm = normals if mode == "surface" else None
            wall = {o: [] for o in outputs}
            cpu = {o: [] for o in outputs}

            def run(output, pts=pts, fp=fp, nrm=nrm, mode=mode):
                return noise.evaluate(
                    pts, normals=nrm, footprint=fp, mode=mode, device=device, output=output
                )

            for output in outputs:
                run(output)  # warm
            for _ in range(repeats):
                for output in outputs:
                    start, start_cpu = time.perf_counter(), time.process_time()
                    run(output)
                    wall[output].append(time.perf_counter() - start)
                    cpu[output].append(time.process_time() - start_cpu)
            for output in outputs:
                seconds = statistics.median(wall[output])
                cpu_seconds = statistics.median(cpu[output])
                rows.append(
                    {
                        "device": device,
                        "what": "evaluate",
                        "mode": mode,
                        "filtered": filtered,
                        "output": output,
                        "n": n,
                        "seconds": seconds,
                        "samples_per_s": n / seconds,
                        "samples_per_cpu_s": n / max(cpu_seconds, 1e-9),
                    }
                )
    return rows


def bench_cuda_kernel(noise, n, device, wavelengths, repeats, outputs):
    """`launch` on resident arrays, timed with CUDA events."""
    inputs = make_inputs(n, wavelengths, noise.frequency)
    rows = []
    for mode in MODES:
        pts, nrm, fu, fv = device_inputs(inputs, mode, device)
        scratch = wp.empty(n, dtype=wp.vec2, device=device)
        for filtered in (False, True):
            for output in outputs:
                dtype = wp.float32
                if output == "gradient":
                    dtype = wp.vec3 if mode == "solid" else wp.vec2
                out = wp.empty(n, dtype=dtype, device=device)
                kwargs = dict(
                    normals=nrm if mode == "surface" else None,
                    mode=mode,
                    device=device,
                    output=output,
                    scratch=scratch,
                )
                if filtered:
                    kwargs.update(footprint_u=fu, footprint_v=fv)
                times = event_seconds(
                    lambda p=pts, kw=kwargs, o=out: noise.launch(EvalContext(p, **kw), o),
                    device,
                    repeats,
                )
                seconds = statistics.median(times)
                rows.append(
                    {
                        "device": device,
                        "what": "kernel",
                        "mode": mode,
                        "filtered": filtered,
                        "output": output,
                        "n": n,
                        "seconds": seconds,
                        "samples_per_s": n / seconds,
                    }
                )
    return rows


def add_ratios(rows) -> None:
    """ratio = samples/s over value's (and per CPU-second on the CPU) in each group."""
    base = {}
    for r in rows:
        if r["output"] == "value":
            base[(r["device"], r["what"], r["mode"], r["filtered"])] = r
    for r in rows:
        b = base[(r["device"], r["what"], r["mode"], r["filtered"])]
        r["ratio"] = r["samples_per_s"] / b["samples_per_s"]
        if "samples_per_cpu_s" in r:
            r["ratio_cpu"] = r["samples_per_cpu_s"] / b["samples_per_cpu_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu or cuda:0")
    parser.add_argument("--n", type=int, default=0, help="points (default 100k CPU, 4M CUDA)")
    parser.add_argument("--wavelengths", type=float, default=0.1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--outputs", default=",".join(OUTPUTS), help="comma-separated")
    parser.add_argument("--out", default="", help="write the rows as JSON here")
    args = parser.parse_args()

    _runtime.init()
    device = _runtime.resolve_device(args.device)
    outputs = [o.strip() for o in args.outputs.split(",") if o.strip()]
    if "value" not in outputs:
        outputs.insert(0, "value")
    noise = GaborNoise(frequency=4.0, bandwidth=1.0, impulses=16.0, spectrum="isotropic")
    info = {
        "machine": platform.processor() or platform.machine(),
        "cpu_threads": _runtime.cpu_threads(),
        "warp": wp.__version__,
        "load_average": os.getloadavg(),
    }
    start = time.perf_counter()
    gabor.load(device)
    info["load_s"] = time.perf_counter() - start
    if device.startswith("cuda"):
        info["gpu"] = wp.get_device(device).name
    n = args.n or (4_000_000 if device.startswith("cuda") else 100_000)
    rows = bench_evaluate(noise, n, device, args.wavelengths, args.repeats, outputs)
    if device.startswith("cuda"):
        rows += bench_cuda_kernel(noise, n, device, args.wavelengths, args.repeats * 4, outputs)
    info["load_average_after"] = os.getloadavg()
    add_ratios(rows)

    print(json.dumps(info))
    print(
        f"{'device':8} {'what':9} {'mode':8} {'filtered':8} {'output':11} "
        f"{'Msamples/s':>11} {'M/cpu-s':>8} {'ratio':>6} {'ratio/cpu':>9}"
    )
    for r in rows:
        per_cpu = r.get("samples_per_cpu_s")
        print(
            f"{r['device']:8} {r['what']:9} {r['mode']:8} {str(r['filtered']):8} "
            f"{r['output']:11} {r['samples_per_s'] / 1e6:11.3f} "
            + (f"{per_cpu / 1e6:8.3f}" if per_cpu else " " * 8)
            + f" {r['ratio']:6.2f}"
            + (f" {r['ratio_cpu']:9.2f}" if "ratio_cpu" in r else "")
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"info": info, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()

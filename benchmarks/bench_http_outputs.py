"""`POST /v1/noise/points` per `output`: end-to-end throughput through the app (a raw .npy
body of points in, .npy out) and the work budget's probe estimate, each relative to the
value's, so that the probe's extra cost for phasor outputs and gradients can be checked
against what the requests then take (the probe's figure: the median of `--repeat` runs of
`plan_chunks`' own timed blocks, wall clock as the service measures it).

Medians of process CPU seconds over `--repeat` requests (the machine is shared: wall
clock would mean little); the app runs in this process (Starlette's TestClient), so the
figure is the whole request: parsing, the probe, the kernels, the answer.

    python benchmarks/bench_http_outputs.py [--points 200000] [--device cpu] [--filtered]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient  # noqa: E402

from service.config import Settings  # noqa: E402
from service.main import create_app  # noqa: E402
from service.schemas import NoiseParams  # noqa: E402
from service.work import cost, evaluate, noise_build
from warp_kernels.noise import OUTPUTS  # noqa: E402

NOISE = {"frequency": 4.0, "impulses": 16.0, "seed": 1}


def npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def probe_us(noise, points, footprint, mode, device, output) -> float:
    """The budget's per-point estimate (microseconds), from `plan_chunks`' own probe."""
    seen = {}
    real = cost._seconds_per_point

    def spy(*args, **kw):
        seen["s"] = real(*args, **kw)
        return seen["s"]

    cost._seconds_per_point = spy
    try:
        source = evaluate.array_source(points, None, footprint)
        cost.plan_chunks(
            noise,
            len(points),
            source,
            mode,
            device,
            1 << 20,
            1e9,
            "points",
            "points",
            output=output,
        )
    finally:
        cost._seconds_per_point = real
    return 1e6 * seen["s"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--filtered", action="store_true", help="each point with a footprint")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (args.points, 3)).astype(np.float32)
    footprint = np.tile(0.02 * np.eye(3)[:, :2], (args.points, 1, 1)) if args.filtered else None
    noise = noise_build.build(NoiseParams(**NOISE), 3)
    rows = []
    app = create_app(Settings(device=args.device, work_budget_s=1e9))
    with TestClient(app, base_url="http://127.0.0.1") as c:
        for output in OUTPUTS:
            params = {"params": json.dumps({"noise": NOISE, "output": output})}
            if args.filtered:
                files = {"points": ("p.npy", npy(points)), "footprint": ("f.npy", npy(footprint))}

                def send(files=files, params=params):
                    return c.post(
                        "/v1/noise/points",
                        data=params,
                        files=files,
                        headers={"accept": "application/x-npy"},
                    )
            else:
                body = npy(points)

                def send(body=body, params=params):
                    return c.post(
                        "/v1/noise/points",
                        content=body,
                        params=params,
                        headers={
                            "content-type": "application/x-npy",
                            "accept": "application/x-npy",
                        },
                    )

            assert send().status_code == 200  # compiles and warms
            times = []
            for _ in range(args.repeat):
                t0 = time.process_time()
                r = send()
                times.append(time.process_time() - t0)
                assert r.status_code == 200, r.text
            est = statistics.median(
                probe_us(noise, points, footprint, "solid", args.device, output)
                for _ in range(args.repeat)
            )
            rows.append((output, statistics.median(times), est))
    base_t, base_p = rows[0][1], rows[0][2]
    kind = "filtered" if args.filtered else "unfiltered"
    print(f"{args.points} {kind} solid points, device {args.device}, median of {args.repeat}")
    print("| output | M points/s (CPU s) | time / value's | probe us/point | probe / value's |")
    print("|---|---|---|---|---|")
    for output, t, est in rows:
        print(
            f"| {output} | {args.points / t / 1e6:.3g} | {t / base_t:.2f} | {est:.3g} | "
            f"{est / base_p:.2f} |"
        )


if __name__ == "__main__":
    main()

"""Where the evaluation of 4 M filtered points goes on a device, piece by piece.

The points and footprints as the fields of one structured array (what a raw .npy points
body gives the service): `GaborNoise.evaluate` on them whole and in parts of 256 k, 512 k
and 1 M points, then the pieces of one 1 M chunk of the staging lane, each synchronised
(the fields' copies into pinned buffers, the host-to-device copy, the check and noise
kernels, the copy back), and the records' bytes copied whole for comparison. Best of 5.

    python benchmarks/profile_staging.py [--device cuda:0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

from warp_kernels import GaborNoise, gabor  # noqa: E402
from warp_kernels._runtime import copy_rows  # noqa: E402
from warp_kernels._runtime.staging import STAGING, size_class  # noqa: E402
from warp_kernels.noise import EvalContext  # noqa: E402


def show(label: str, fn) -> None:
    print(f"{label:<40} {best_ms(fn):7.2f} ms")


def best_ms(fn, k: int = 5) -> float:
    times = []
    for _ in range(k):
        t0 = time.perf_counter()
        fn()
        wp.synchronize()
        times.append(time.perf_counter() - t0)
    return min(times) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--n", type=int, default=4_000_000)
    args = ap.parse_args()
    dev, n = args.device, args.n
    wp.init()
    gabor.load(dev)
    rng = np.random.default_rng(0)
    rec = np.empty(n, [("points", "<f4", (3,)), ("footprint", "<f4", (3, 2))])
    rec["points"] = rng.uniform(-4, 4, (n, 3)).astype(np.float32)
    rec["footprint"] = np.tile(0.01 * np.eye(3, 2, dtype=np.float32), (n, 1, 1))
    p, fp = rec["points"], rec["footprint"]
    noise = GaborNoise()
    show("evaluate, the fields of records", lambda: noise.evaluate(p, footprint=fp, device=dev))
    pc, fc = np.ascontiguousarray(p), np.ascontiguousarray(fp)
    show("evaluate, contiguous arrays", lambda: noise.evaluate(pc, footprint=fc, device=dev))
    for part in (262_144, 524_288, 1_048_576):

        def parts(part=part):
            for a in range(0, n, part):
                noise.evaluate(p[a : a + part], footprint=fp[a : a + part], device=dev)

        show(f"evaluate in parts of {part}", parts)
    m = 1 << 20
    lane = STAGING.acquire(dev, ("solid", False, True, 0), size_class(m, m))
    staged = lane.staged_np

    def h2d():
        wp.copy(lane.on_device[0][:m], lane.staged[0][:m], stream=lane.stream)
        wp.copy(lane.on_device[2][:m], lane.staged[2][:m], stream=lane.stream)
        lane.wait()

    def kernel():
        ctx = EvalContext(
            **lane.kernel_inputs(m), mode="solid", output="value", device=dev, stream=lane.stream
        )
        noise.launch(ctx, lane.out[:m])
        lane.wait()

    pieces = [
        ("copy points to pinned", lambda: copy_rows(staged[0][:m].reshape(p[:m].shape), p[:m])),
        (
            "copy footprint to pinned",
            lambda: copy_rows(staged[2][:m].reshape(fp[:m].shape), fp[:m]),
        ),
        ("H2D both", h2d),
        ("check kernel", lambda: (lane.check(m), lane.wait())),
        ("noise kernel", kernel),
        ("D2H", lambda: (lane.download(m), lane.wait())),
        ("copy values out", lambda: copy_rows(np.empty(m, np.float32), lane.out_np[:m])),
    ]
    for name, fn in pieces:
        show(f"1M chunk: {name}", fn)
    STAGING.release(lane)
    raw = rec.view(np.uint8).reshape(-1)
    pinned = wp.empty(raw.size, dtype=wp.uint8, device="cpu", pinned=dev != "cpu")
    on_device = wp.empty(raw.size, dtype=wp.uint8, device=dev)
    show("records memcpy to pinned (one thread)", lambda: np.copyto(pinned.numpy(), raw))
    show("records H2D pinned", lambda: wp.copy(on_device, pinned))
    show("records H2D pageable", lambda: on_device.assign(raw))


if __name__ == "__main__":
    main()

"""How close each MIP level comes to the Gaussian-filtered texture of its own size: the
service's chain (every level evaluated by the noise with its own texel footprint, as
`/v1/texture` with `mipmaps` does) against a box-downsampled chain of its level 0 (what
maketx and engines build from one image).

Level L of a W x W texture over [0, 1]^2 holds (W >> L)^2 texels; its ideal texel is the
unfiltered noise averaged over the texel's Gaussian, 1-sigma half the level's texel
(the service's pixel filter). The reference estimates that by Monte Carlo (`--samples`
unfiltered evaluations per texel; its own standard error is reported beside). Both chains
are scored by RMSE against it, in units of the unfiltered noise's standard deviation, and
by that RMSE less the reference's own error in quadrature (`excess`: what is left once
the Monte-Carlo noise is taken out; 0 where a chain cannot be told from the ideal).
Level 0 is the same in both chains; the base frequency is set so that level 0 holds
frequencies near its Nyquist limit (`--cycles` per texel, 0.5 is Nyquist).

    python benchmarks/mip_quality.py [--width 64] [--cycles 0.35] [--samples 2048]
        [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from warp_kernels import GaborNoise, PerlinNoise, WaveletNoise  # noqa: E402


def texels(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel centres (size^2, 2) over [0, 1]^2, row-major, and their footprints."""
    c = (np.arange(size) + 0.5) / size
    v, u = np.meshgrid(c, c, indexing="ij")
    points = np.column_stack([u.ravel(), v.ravel()])
    return points, np.tile(np.eye(2) * (0.5 / size), (len(points), 1, 1))


def reference(noise, size: int, samples: int, rng) -> tuple[np.ndarray, float]:
    """Monte-Carlo Gaussian-filtered level (size^2,) and its mean standard error."""
    points, _ = texels(size)
    sigma = 0.5 / size
    mean = np.zeros(len(points))
    err2 = np.zeros(len(points))
    step = max(1, (1 << 22) // samples)  # texels a batch: ~4 M evaluations
    for a in range(0, len(points), step):
        p = points[a : a + step]
        z = rng.normal(size=(len(p), samples, 2)) * sigma
        v = noise.evaluate((p[:, None, :] + z).reshape(-1, 2), mode="planar", device="cpu")
        v = v.reshape(len(p), samples).astype(np.float64)
        mean[a : a + step] = v.mean(axis=1)
        err2[a : a + step] = v.var(axis=1) / samples
    return mean, float(np.sqrt(err2.mean()))


def chains(noise, width: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The analytic chain (each level evaluated with its own footprint) and the box chain
    (2 x 2 means of the level above, from the same level 0)."""
    analytic, box = [], []
    size = width
    while size >= 1:
        points, fp = texels(size)
        analytic.append(
            noise.evaluate(points, footprint=fp, mode="planar", device="cpu").reshape(size, size)
        )
        if not box:
            box.append(analytic[0])
        else:
            box.append(box[-1].reshape(size, 2, size, 2).mean(axis=(1, 3)))
        size //= 2
    return analytic, box


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=64, help="level 0's texels a side (2^k)")
    ap.add_argument("--cycles", type=float, default=0.35, help="noise cycles per level-0 texel")
    ap.add_argument("--samples", type=int, default=2048, help="Monte-Carlo samples a texel")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    f0 = args.cycles * args.width
    noises = {
        "gabor": GaborNoise(frequency=f0, impulses=16.0, truncation=1e-3, seed=4),
        "perlin": PerlinNoise(frequency=f0, seed=4),
        "wavelet": WaveletNoise(frequency=f0, seed=4),
    }
    rng = np.random.default_rng(1)
    rows = []
    for kind, noise in noises.items():
        sigma = float(np.sqrt(noise.variance("planar")))
        analytic, box = chains(noise, args.width)
        for level, (a, b) in enumerate(zip(analytic, box, strict=True)):
            size = a.shape[0]
            ref, ref_err = reference(noise, size, args.samples, rng)
            row = {
                "noise": kind,
                "level": level,
                "size": size,
                "rmse_analytic": float(np.sqrt(np.mean((a.ravel() - ref) ** 2))) / sigma,
                "rmse_box": float(np.sqrt(np.mean((b.ravel() - ref) ** 2))) / sigma,
                "reference_error": ref_err / sigma,
                "reference_rms": float(np.sqrt(np.mean(ref**2))) / sigma,
            }
            for chain in ("analytic", "box"):
                rmse = row[f"rmse_{chain}"]
                row[f"excess_{chain}"] = float(
                    np.sqrt(max(0.0, rmse**2 - row["reference_error"] ** 2))
                )
            rows.append(row)
            print(
                f"{kind:8s} L{level} {size:4d}^2  analytic {row['rmse_analytic']:.4f}  "
                f"box {row['rmse_box']:.4f}  excess {row['excess_analytic']:.4f} / "
                f"{row['excess_box']:.4f}  (reference rms {row['reference_rms']:.4f}, "
                f"its error {row['reference_error']:.4f})",
                flush=True,
            )
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"machine": platform.processor() or platform.machine(),
                       "args": vars(args), "rows": rows}, f, indent=1)  # fmt: skip


if __name__ == "__main__":
    main()

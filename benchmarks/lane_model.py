"""How many impulse terms a 32-lane warp runs, direct and queued: a count, no GPU.

A warp runs an impulse's term (its draws, amplitude and cosine: ~150 SASS instructions)
wherever any of its lanes accepted that impulse; with the accepted impulses queued
(`gabor_kernel(defer=...)`) it runs as many as its busiest lane accepted. This draws the
kernel's own cells (cell size, impulses per cell, truncation radius of `GaborNoise`)
around warps of 32 points and counts, per warp: the candidates in the cells its lanes
visit, the impulses some lane accepts, what the busiest lane accepts (a queue drained per
point), the sum over x layers of cells of the busiest lane's in that layer (a queue
drained per layer, as `drain="layer"` does) and what the average lane accepts.
Unfiltered supports (a ball of the truncation radius), cells culled as the kernel culls
them (bounding sphere, and a surface point's slab along its normal).

    python benchmarks/lane_model.py [--warps 300]

Cases: `bench_noise`'s random points at its density, sorted by the Morton code of their
cell as `warp_kernels.coherence` launches them (a warp is 32 consecutive points, about 20
a cell, random normals), and `bench_coherent`'s grid (a warp is 32 neighbours 0.01 apart
along x, normal z). A warp runs the loop by position (neighbour cell, impulse index), so
"accepted by some lane" counts positions, not impulses.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from warp_kernels import GaborNoise  # noqa: E402


class Cells:
    """Impulse positions of the cells a count visits, drawn once per cell."""

    def __init__(self, noise: GaborNoise, rng: np.random.Generator):
        prm = noise.params(3)
        self.cell = np.array([prm.cell[0], prm.cell[1], prm.cell[2]])
        self.r = float(np.sqrt(prm.q_max_p))
        self.slab = float(prm.slab_reach)
        self.mean = noise.impulses / (4.0 / 3.0 * np.pi * self.r**3) * np.prod(self.cell)
        self.rng = rng
        self.drawn: dict[tuple, np.ndarray] = {}

    def impulses(self, c: tuple) -> np.ndarray:
        if c not in self.drawn:
            k = self.rng.poisson(self.mean)
            self.drawn[c] = (np.array(c) + self.rng.random((k, 3))) * self.cell
        return self.drawn[c]


def warp_counts(cells: Cells, points: np.ndarray, normals: np.ndarray) -> tuple:
    """(candidates, accepted by some lane, by the busiest lane, the sum over x layers of
    the busiest lane's in that layer, by the mean lane)."""
    candidates: dict[tuple, int] = {}  # loop position -> the most impulses a lane meets
    some_lane: set = set()
    per_lane = []
    per_layer = np.zeros((len(points), 3), int)  # cell size = r: every lane has 3 layers
    for lane, (x, n) in enumerate(zip(points, normals, strict=True)):
        base = np.floor(x / cells.cell).astype(int)
        accepted = 0
        for offset in np.ndindex(3, 3, 3):
            c = tuple(base + np.array(offset) - 1)
            lo = np.array(c) * cells.cell
            nearest = np.clip(x, lo, lo + cells.cell) - x
            if nearest @ nearest > cells.r**2:
                continue  # beyond the support's bounding sphere
            if abs((lo + cells.cell / 2 - x) @ n) > cells.slab:
                continue  # beyond a flat support's slab
            found = cells.impulses(c)
            # a warp runs the loop by position (which neighbour cell, which impulse m), so
            # lanes in different cells share an iteration with different impulses
            candidates[offset] = max(candidates.get(offset, 0), len(found))
            for m, p in enumerate(found):
                d = x - p
                if d @ d <= cells.r**2:
                    accepted += 1
                    per_layer[lane, offset[0]] += 1
                    some_lane.add((offset, m))
        per_lane.append(accepted)
    layers = int(per_layer.max(axis=0).sum())
    return (
        sum(candidates.values()),
        len(some_lane),
        max(per_lane),
        layers,
        float(np.mean(per_lane)),
    )


def morton(cells: np.ndarray) -> np.ndarray:
    """Morton codes of non-negative integer cells (10 bits an axis)."""
    key = np.zeros(len(cells), np.int64)
    for bit in range(10):
        for axis in range(3):
            key |= ((cells[:, axis] >> bit) & 1) << (3 * bit + axis)
    return key


def random_warps(cells: Cells, rng: np.random.Generator, count: int) -> list:
    """Warps of `bench_noise`'s random points as `coherence` launches them: uniform at its
    density (4 M points in a cube of side 20), sorted by the Morton code of their cell,
    32 consecutive points a warp; random normals."""
    density = 4_000_000 / 20.0**3
    side = 1.0
    while density * side**3 < 32 * count:
        side *= 1.25
    points = rng.uniform(0.0, side, (int(density * side**3), 3))
    order = np.argsort(morton(np.floor(points / cells.cell).astype(np.int64)), kind="stable")
    points = points[order]
    normals = rng.normal(size=points.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    starts = rng.choice(len(points) // 32, count, replace=False) * 32
    return [(points[i : i + 32], normals[i : i + 32]) for i in starts]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warps", type=int, default=300)
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    cases = {
        "random points, Morton order (bench_noise)": GaborNoise(
            frequency=4.0, bandwidth=1.0, impulses=16.0, spectrum="isotropic"
        ),
        "coherent grid rows (bench_coherent)": GaborNoise(
            frequency=2.0, bandwidth=1.0, impulses=16.0, truncation=0.02
        ),
    }
    print(
        f"{'case':44} {'candidates':>10} {'some lane':>10} {'busiest':>8} "
        f"{'by layer':>8} {'mean lane':>9}"
    )
    for label, noise in cases.items():
        cells = Cells(noise, rng)
        rows = []
        if label.startswith("random"):
            warps = random_warps(cells, rng, args.warps)
        for w in range(args.warps):
            if label.startswith("random"):
                points, normals = warps[w]
            else:
                start = rng.uniform(-20, 20, 3)
                start[2] = 0.37
                points = start + np.outer(np.arange(32) * 0.01, [1.0, 0.0, 0.0])
                normals = np.tile([0.0, 0.0, 1.0], (32, 1))
            rows.append(warp_counts(cells, points, normals))
        mean = np.mean(rows, axis=0)
        print(
            f"{label:44} {mean[0]:10.1f} {mean[1]:10.1f} {mean[2]:8.1f} {mean[3]:8.1f} "
            f"{mean[4]:9.1f}"
        )


if __name__ == "__main__":
    main()

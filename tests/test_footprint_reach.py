"""The footprint's reach: a filtered kernel's support is the ellipsoid d^T C^-1 d <= q_max,
C = p I + J J^T, so a footprint stretches it along each of its columns. Footprints of one
column along one axis (either column, every axis) and sheared ones of two columns must
give the exhaustive float64 sum over every impulse (tests/gabor_reference.py) in every
mode: cells the stretched support reaches but a box of the wrong shape leaves out show as
missing kernels.

The spectrum's axis is across the footprint where it can be, so that the filtered kernels
keep their amplitude (omega^T J = 0) and the stretched tails weigh as much as the centre.
Tolerances are float32 rounding's, as in tests/test_gabor_outputs.py.
"""

import math

import numpy as np
import pytest
from gabor_reference import EPS32, reference, ulp32

from warp_kernels import GaborNoise, analytic

STRETCH = 2.0  # column length in units of the envelope's sqrt(p): the support ~2.2 cells


def unit(axis: int) -> np.ndarray:
    e = np.zeros(3)
    e[axis] = 1.0
    return e


def cases():
    """(mode, name, direction, normal, J (3, 2)) for each footprint shape."""
    out = []
    for mode in ("planar", "solid", "surface"):
        axes = (0, 1) if mode == "planar" else (0, 1, 2)
        for axis in axes:
            across = (axis + 1) % 2 if mode == "planar" else (axis + 1) % 3
            normal = unit((axis + 2) % 3) if mode == "surface" else None
            for column in (0, 1):
                J = np.zeros((3, 2))
                J[:, column] = unit(axis)
                out.append((mode, f"axis{axis}-col{column}", unit(across), normal, J))
        # sheared: two unequal, non-orthogonal columns along no axis; the spectrum's axis
        # across the longer one (solid: across both, the plane they span leaves room)
        u = np.array([0.8, 0.5, 0.33]) if mode != "planar" else np.array([0.8, 0.6, 0.0])
        u = u / np.linalg.norm(u)
        w = np.cross(u, unit(2)) if mode == "planar" else np.cross(u, unit(0))
        w = w / np.linalg.norm(w)
        if mode == "solid":
            J = np.stack([u, 0.5 * u + 0.7 * w], 1)
            out.append((mode, "sheared", np.cross(u, w), None, J))
        else:
            J = np.stack([u + 0.15 * w, -0.6 * u + 0.1 * w], 1)
            normal = np.cross(u, w) if mode == "surface" else None
            out.append((mode, "sheared", w, normal, J))
    return out


CASES = cases()


@pytest.mark.parametrize(
    "mode, name, direction, normal, J", CASES, ids=[f"{c[0]}-{c[1]}" for c in CASES]
)
def test_stretched_footprints_filter_as_the_exhaustive_sum(mode, name, direction, normal, J):
    g = GaborNoise(
        frequency=2.0, impulses=16.0, seed=23, spectrum="anisotropic", direction=tuple(direction)
    )
    p = analytic.envelope_variance(g.a)
    J = J / np.linalg.norm(J, axis=0).max() * STRETCH * math.sqrt(p)
    dim = 2 if mode == "planar" else 3
    rng = np.random.default_rng(31)
    n = 40
    pts = rng.uniform(-2.0, 2.0, (n, dim)).astype(np.float32).astype(np.float64)
    fp = np.repeat(J[None, :dim, :], n, axis=0).astype(np.float32).astype(np.float64)
    nrm = None if normal is None else np.repeat(normal[None], n, axis=0)
    got = g.evaluate(pts, nrm, fp, mode=mode, device="cpu").astype(np.float64)
    delta = 2 * ulp32(4.0 + g.radius)
    within = np.zeros(n, bool)
    worst = np.zeros(n)
    want = np.zeros(n)
    for i in range(n):
        ref = reference(g, pts[i], mode, normal, fp[i], reach=4)
        want[i] = ref.z.real
        rel = 2 * math.pi * ref.max_freq * delta + 8 * EPS32
        err = abs(got[i] - want[i])
        within[i] = err <= 2 * ref.abs_sum * rel + 1e-6
        # a kernel right on its support's edge, kept by one sum and cut by the other
        worst[i] = err / (2 * g.truncation * (1 + 2 * math.pi * ref.max_freq + 1 / g.radius))
    # rounding's tolerance but for the rare edge kernel: a missed cell shows at most points
    assert within.mean() >= 0.95, (name, within.mean(), np.max(np.abs(got - want)))
    assert worst.max() <= 1.0
    # the footprint left the noise alive: the comparison is not of near-zeros
    assert np.std(want) > 0.1 * math.sqrt(g.variance(mode))

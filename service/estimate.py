"""Up-front cost estimates of renders, bakes and spectra: refused (413) before they start.

A render evaluates the noise once per sample that hits the mesh (at most pixels x spp), a
bake once per covered texel (at most resolution^2). Their cost per evaluation depends on
the noise (octaves, impulses, period) and on the footprints (a pixel or texel seen far
away or at a grazing angle spans many cells), so it is measured, not guessed: the noise
is timed at a few hundred of the mesh's own vertices with the footprint a pixel (or a
texel) would have there, through `budget.plan_chunks`, and the count of evaluations is
the upper bound above. Ray casting and rasterization are not in the estimate: they are
bounded by the face, pixel and sample limits. A bake with a normal map or a bumped render
evaluates the gradient beside the value: its probe times both (`with_gradient`).
"""

from __future__ import annotations

import asyncio
import functools
import math

import numpy as np

from warp_kernels.bake import TEXEL_SIGMA
from warp_kernels.mesh import gather_rows
from warp_kernels.render import NOISE_MODE

from . import budget, geometry

PROBE_VERTICES = 512  # vertices the probe points are drawn from (spread over the mesh)


async def refuse_if_costly(scheduler, as_job: bool, check, *args, **kwargs) -> float:
    """Run `check(*args, **kwargs, cancel=...)` (`check_render`, `check_bake`): on the
    worker for a request answered now (it waits for the worker anyway, and the probe's
    timing is then undisturbed), in a thread beside it for a job, whose POST answers at
    once (202 or 413) even while the worker is busy. Returns the estimated seconds."""
    if as_job:
        return await asyncio.to_thread(check, *args, **kwargs, cancel=None)
    return await scheduler.submit(functools.partial(check, *args, **kwargs))


class with_gradient:  # noqa: N801 (reads as the function it stands for)
    """`noise` for the probe of work that evaluates the gradient beside each value (a
    normal-map bake, a bumped render): each probed evaluation does both."""

    def __init__(self, noise):
        self._noise = noise
        self.filter = noise.filter

    def evaluate(
        self, points, normals=None, footprint=None, mode="solid", device=None, output="value"
    ):
        kw = {"mode": mode, "device": device}
        self._noise.evaluate(points, normals, footprint, output="gradient", **kw)
        return self._noise.evaluate(points, normals, footprint, output=output, **kw)


def _spread(n: int, m: int) -> np.ndarray:
    """About m of n rows spread evenly, every other one first: the probe's first block
    (`budget.FIRST_PROBE`, half of them) is then spread over the whole mesh too."""
    k = np.unique(np.linspace(0, n - 1, min(n, m)).astype(np.int64))
    return np.concatenate([k[0::2], k[1::2]])


def _cyclic(points, normals, footprint):
    """fetch(start, stop) over an endless repetition of the probe arrays."""
    m = len(points)

    def fetch(start: int, stop: int):
        k = np.arange(start, stop) % m
        return points[k], None if normals is None else normals[k], footprint[k]

    return fetch


def check_render(
    noise,
    mode,
    vertices,
    normals,
    uvs,
    camera,
    samples,
    budget_s,
    field,
    device,
    cancel=None,
    decide_s=None,
) -> float:
    """The estimated seconds of `samples` noise evaluations at this camera's pixel
    footprints; 413 naming `field` when longer than `budget_s`. decide_s : the seconds
    above which the render becomes a job (`budget.estimate_seconds`).

    vertices, normals : (V, 3) float64; uvs : (V, 2) float64 or None; camera : the render's
    `Camera`; mode : the render mode ("surface", "solid", "uv").
    """
    k = _spread(len(vertices), PROBE_VERTICES)
    # normals made on the device stay there: only the probe's rows come back
    p, nrm = vertices[k], gather_rows(normals, k)
    # a pixel's 1-sigma footprint at depth d is about d * tan(fov/2) / (H/2) / 2 wide
    depth = np.linalg.norm(p - np.asarray(camera.position), axis=1)
    radius = 0.5 * np.maximum(depth, 1e-12) * camera.pixel_scale()
    noise_mode = NOISE_MODE[mode]
    if noise_mode == "planar":
        extent = float(np.ptp(vertices, axis=0).max()) or 1.0
        scale = float(np.ptp(uvs, axis=0).max()) / extent
        fp = np.zeros((len(k), 2, 2))
        fp[:, 0, 0] = fp[:, 1, 1] = radius * scale
        fetch = _cyclic(uvs[k], None, fp)
    else:
        fp = geometry.surface_footprints(nrm, radius)
        fetch = _cyclic(p, nrm if noise_mode == "surface" else None, fp)
    what = "samples (pixels x spp)"
    return budget.estimate_seconds(
        noise, samples, fetch, noise_mode, device, budget_s, field, what, cancel, "value",
        decide_s,
    )  # fmt: skip


def check_bake(
    noise, mode, vertices, faces, normals, resolution, budget_s, device, cancel=None,
    decide_s=None,
) -> float:  # fmt: skip
    """The estimated seconds of resolution^2 texels of this noise; 413 naming `resolution`
    when longer than `budget_s`. The texel footprint is that of the surface spread over
    the texture (sqrt(area / texels) per texel side, TEXEL_SIGMA of it); decide_s as for
    `check_render`."""
    texels = resolution * resolution
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # |.| = 2 * area
    area = 0.5 * float(np.linalg.norm(cross, axis=1).sum())
    radius = TEXEL_SIGMA * math.sqrt(max(area, 1e-300) / texels)
    k = _spread(len(vertices), PROBE_VERTICES)
    nrm = normals[k]
    fp = geometry.surface_footprints(nrm, np.full(len(k), radius))
    fetch = _cyclic(vertices[k], nrm if mode == "surface" else None, fp)
    return budget.estimate_seconds(
        noise, texels, fetch, mode, device, budget_s, "resolution", "texels", cancel, "value",
        decide_s,
    )  # fmt: skip

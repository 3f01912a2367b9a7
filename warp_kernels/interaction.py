"""What the ray stage hands on: the texture context of every hit, and the mesh it hits.

pbrt-v4 reduces a ray's intersection to a `SurfaceInteraction` and its differentials to a
`TextureEvalContext`; here one pass of rays writes one `TextureContext`, a struct of
per-pixel arrays (warp.fem's `TrimeshCellArg` is the model: device arguments travel as one
`wp.struct`, not as positional lists):

    mask        1 where the ray hit, else 0
    p, n        the hit point and the shading normal facing the camera
    dpdx, dpdy  the change of p per pixel step in x and y (on the tangent plane)
    uv          texture coordinates, duvdx and duvdy their change per pixel step
    depth       camera-space z of the hit (inf on a miss)

`HitPoints` is the same pass compacted to its hits (`raycast.gather_hits`), with the
footprint columns the noise filters with. `MeshGeometry` is the mesh the rays are cast
against (BVH id, vertex arrays, flags), with the clamp on derivatives that scales with the
mesh. Noise and shading read only these.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from . import _runtime
from .film import PIXEL_SIGMA


@wp.struct
class TextureContext:
    """The texture context of n rays (one pass of pixels), one entry per ray."""

    mask: wp.array(dtype=wp.int32)
    p: wp.array(dtype=wp.vec3)
    n: wp.array(dtype=wp.vec3)
    dpdx: wp.array(dtype=wp.vec3)
    dpdy: wp.array(dtype=wp.vec3)
    uv: wp.array(dtype=wp.vec2)
    duvdx: wp.array(dtype=wp.vec2)
    duvdy: wp.array(dtype=wp.vec2)
    depth: wp.array(dtype=wp.float32)


CONTEXT_FIELDS = _runtime.struct_fields(TextureContext)


@wp.struct
class HitPoints:
    """The hits of one pass compacted (`raycast.gather_hits`), one entry per hit: the pixel
    it came from, p and n, the footprint columns J = sigma [dp/dx, dp/dy] (ju, jv), uv and
    its footprint columns sigma [duv/dx, duv/dy] (juv_u, juv_v)."""

    pixel: wp.array(dtype=wp.int32)
    p: wp.array(dtype=wp.vec3)
    n: wp.array(dtype=wp.vec3)
    ju: wp.array(dtype=wp.vec3)
    jv: wp.array(dtype=wp.vec3)
    uv: wp.array(dtype=wp.vec2)
    juv_u: wp.array(dtype=wp.vec2)
    juv_v: wp.array(dtype=wp.vec2)


@wp.struct
class MeshGeometry:
    """A triangle mesh on the device as the ray kernels read it."""

    mesh: wp.uint64  # the BVH (wp.Mesh.id)
    vertices: wp.array(dtype=wp.vec3)
    faces: wp.array(dtype=wp.vec3i)
    normals: wp.array(dtype=wp.vec3)  # per vertex; a placeholder when has_normals is 0
    has_normals: int
    uvs: wp.array(dtype=wp.vec2)  # per vertex; a placeholder when has_uvs is 0
    has_uvs: int
    max_derivative: float  # longer dp/dx, dp/dy are clamped to this length


def context_empty(n: int, device: str) -> TextureContext:
    """A TextureContext of n uninitialised entries on `device`."""
    return _runtime.struct_arrays(TextureContext, n, device)


def context_slice(ctx: TextureContext, start: int, stop: int) -> TextureContext:
    """Entries start..stop of `ctx` (views, no copies): one CPU chunk's context."""
    return _runtime.struct_slice(TextureContext, ctx, start, stop)


def context_numpy(ctx: TextureContext) -> dict[str, np.ndarray]:
    """The context as numpy arrays keyed by field name."""
    return _runtime.struct_numpy(TextureContext, ctx)


def footprints(ctx: dict, mode: str, sigma_px: float = PIXEL_SIGMA) -> np.ndarray:
    """Noise-space footprints J = sigma_px [d/dx, d/dy] of hit texture contexts.

    ctx : texture context arrays restricted to hits. Returns (n, 3, 2) for surface/solid
    (columns sigma dp/dx, sigma dp/dy) or (n, 2, 2) for uv (columns sigma duv/dx, duv/dy).
    """
    if mode == "uv":
        return sigma_px * np.stack([ctx["duvdx"], ctx["duvdy"]], axis=-1)
    return sigma_px * np.stack([ctx["dpdx"], ctx["dpdy"]], axis=-1)


__all__ = [
    "CONTEXT_FIELDS",
    "HitPoints",
    "MeshGeometry",
    "TextureContext",
    "context_empty",
    "context_numpy",
    "context_slice",
    "footprints",
]

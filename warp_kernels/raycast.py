"""The ray stage: camera rays cast against a mesh's BVH, reduced to texture contexts.

Each pixel's camera ray is cast against a `wp.Mesh` BVH (`wp.mesh_query_ray`). At the hit
the ray and its one-pixel offset rays (pbrt-v4 `RayDifferential`) are reduced to a texture
context (pbrt-v4 `SurfaceInteraction::ComputeDifferentials`, `interaction.TextureContext`):
p, n, dpdx, dpdy, uv and dudx..dvdy. pbrt intersects the offset rays with the tangent plane
at p; we take the derivative of that same construction,

    dp/dx = do + t dd + dt d,   dt = -(n . do + t n . dd) / (n . d),

with (do, dd) the offset ray minus the ray, which is what the finite difference tends to
and is exact for a plane. Non-finite derivatives become zero and longer ones than
`MeshGeometry.max_derivative` are clamped. The hits of a pass are then compacted on the
device (`ray_gather_hits`), with the footprints J = sigma [dp/dx, dp/dy] the noise filters
with; the noise values go back to their pixels through `coherence.scatter`.

The stages of a render live in their own modules (pbrt-v4's camera, sampler, interaction,
texture): `camera` (rays with differentials), `film` (the pixel sampler), `interaction`
(texture contexts), this module (ray casting), `mesh` (mesh checks and the BVH),
`shading` (colour maps, light, resolve) and `render` (orchestration); callers import
each name from the stage that defines it (`render.render`, `mesh.RayMesh`, ...).
"""

from __future__ import annotations

import sys

import numpy as np
import warp as wp

from . import _runtime
from .args import check_rows
from .camera import Camera, CameraParams, camera_ray_direction
from .interaction import (
    HitPoints,
    MeshGeometry,
    TextureContext,
    context_empty,
    context_numpy,
    context_slice,
)

# no adjoints: nothing here is differentiated (faster compiles, import order irrelevant)
wp.set_module_options({"enable_backward": False})

# a derivative longer than this many scene diagonals is clamped: the noise is fully
# filtered long before, and it keeps grazing hits finite
MAX_DERIVATIVE_DIAGONALS = 1.0e3
MAX_SPP = 4096  # samples per pixel of a render
MAX_UV_DERIVATIVE = wp.constant(1.0e8)  # uv derivatives are clamped to this length

# ---------------------------------------------------------------------------------------
# helpers


@wp.func
def ray_transfer(o: wp.vec3, d: wp.vec3, do: wp.vec3, dd: wp.vec3, t: float, n: wp.vec3) -> wp.vec3:
    # dp of the tangent-plane hit for the ray change (do, dd): do + t dd + dt d
    nd = wp.dot(n, d)
    if nd == 0.0:
        return wp.vec3(0.0)
    dt = -(wp.dot(n, do) + t * wp.dot(n, dd)) / nd
    return do + t * dd + dt * d


def _make_sanitize(vec):
    """`ray_sanitize` for one vector type: dp (vec3) and duv (vec2) derivatives alike."""

    @wp.func
    def ray_sanitize(v: vec, max_len: float):
        # non-finite derivatives become zero, huge ones are clamped
        if not wp.isfinite(v):
            return vec(0.0)
        ln = wp.length(v)
        if ln > max_len:
            return v * (max_len / ln)
        return v

    return ray_sanitize


ray_sanitize = _make_sanitize(wp.vec3)
ray_sanitize2 = _make_sanitize(wp.vec2)


@wp.func
def ray_bary_delta(e0: wp.vec3, e1: wp.vec3, dp: wp.vec3) -> wp.vec2:
    # least-squares (db0, db1) with dp = db0 e0 + db1 e1 (dp lies in the triangle's plane)
    a00 = wp.dot(e0, e0)
    a01 = wp.dot(e0, e1)
    a11 = wp.dot(e1, e1)
    det = a00 * a11 - a01 * a01
    if det <= 0.0:
        return wp.vec2(0.0)
    b0 = wp.dot(e0, dp)
    b1 = wp.dot(e1, dp)
    return wp.vec2(a11 * b0 - a01 * b1, a00 * b1 - a01 * b0) / det


# ---------------------------------------------------------------------------------------
# kernels


@wp.kernel
def ray_cast_kernel(
    p_film: wp.array(dtype=wp.vec2),
    geo: MeshGeometry,
    cam: CameraParams,
    # outputs
    ctx: TextureContext,
):
    tid = wp.tid()
    o = cam.origin
    d = camera_ray_direction(cam, p_film[tid])
    q = wp.mesh_query_ray(geo.mesh, o, d, 1.0e30)
    if not q.result:
        ctx.mask[tid] = 0
        ctx.p[tid] = wp.vec3(0.0)
        ctx.n[tid] = wp.vec3(0.0)
        ctx.dpdx[tid] = wp.vec3(0.0)
        ctx.dpdy[tid] = wp.vec3(0.0)
        ctx.uv[tid] = wp.vec2(0.0)
        ctx.duvdx[tid] = wp.vec2(0.0)
        ctx.duvdy[tid] = wp.vec2(0.0)
        ctx.depth[tid] = wp.inf
        return
    tri = geo.faces[q.face]
    b = wp.vec3(q.u, q.v, 1.0 - q.u - q.v)  # weights of the face's vertices 0, 1, 2
    p = o + q.t * d
    # geometric normal facing the viewer; the shading normal on its side
    ng = q.normal
    if wp.dot(ng, d) > 0.0:
        ng = -ng
    ns = ng
    if geo.has_normals != 0:
        ni = b[0] * geo.normals[tri[0]] + b[1] * geo.normals[tri[1]] + b[2] * geo.normals[tri[2]]
        if wp.length(ni) > 0.0:
            ns = wp.normalize(ni)
            if wp.dot(ns, ng) < 0.0:
                ns = -ns
    # ray differentials onto the tangent plane (pinhole: the offset rays share the origin)
    max_deriv = geo.max_derivative
    dpdx = ray_sanitize(ray_transfer(o, d, wp.vec3(0.0), cam.d_dx, q.t, ng), max_deriv)
    dpdy = ray_sanitize(ray_transfer(o, d, wp.vec3(0.0), cam.d_dy, q.t, ng), max_deriv)
    uv = wp.vec2(0.0)
    duvdx = wp.vec2(0.0)
    duvdy = wp.vec2(0.0)
    if geo.has_uvs != 0:
        p2 = geo.vertices[tri[2]]
        e0 = geo.vertices[tri[0]] - p2
        e1 = geo.vertices[tri[1]] - p2
        uv2 = geo.uvs[tri[2]]
        f0 = geo.uvs[tri[0]] - uv2
        f1 = geo.uvs[tri[1]] - uv2
        uv = uv2 + b[0] * f0 + b[1] * f1
        bx = ray_bary_delta(e0, e1, dpdx)
        by = ray_bary_delta(e0, e1, dpdy)
        duvdx = ray_sanitize2(bx[0] * f0 + bx[1] * f1, MAX_UV_DERIVATIVE)
        duvdy = ray_sanitize2(by[0] * f0 + by[1] * f1, MAX_UV_DERIVATIVE)
    ctx.mask[tid] = 1
    ctx.p[tid] = p
    ctx.n[tid] = ns
    ctx.dpdx[tid] = dpdx
    ctx.dpdy[tid] = dpdy
    ctx.uv[tid] = uv
    ctx.duvdx[tid] = duvdx
    ctx.duvdy[tid] = duvdy
    ctx.depth[tid] = q.t


@wp.kernel
def ray_gather_hits(
    ctx: TextureContext,
    slot: wp.array(dtype=wp.int32),
    sigma_px: float,
    # outputs
    hit: HitPoints,
):
    # compact the hits of a pass on the device (slot = exclusive scan of mask)
    tid = wp.tid()
    if ctx.mask[tid] == 0:
        return
    j = slot[tid]
    hit.pixel[j] = tid
    hit.p[j] = ctx.p[tid]
    hit.n[j] = ctx.n[tid]
    hit.ju[j] = sigma_px * ctx.dpdx[tid]
    hit.jv[j] = sigma_px * ctx.dpdy[tid]
    hit.uv[j] = ctx.uv[tid]
    hit.juv_u[j] = sigma_px * ctx.duvdx[tid]
    hit.juv_v[j] = sigma_px * ctx.duvdy[tid]


# ---------------------------------------------------------------------------------------
# host side


def load_stage(device=None) -> None:
    """Compile and load the ray kernels once for `device` (`load` loads every stage)."""
    _runtime.load_modules([sys.modules[__name__]], _runtime.resolve_device(device))


def cast(geometry: MeshGeometry, camera: CameraParams, p_film, ctx: TextureContext, dev: str):
    """Cast the rays through `p_film` (n,) wp.vec2, writing their texture contexts to `ctx`."""

    def args(start: int, stop: int):
        return [p_film[start:stop], geometry, camera], [context_slice(ctx, start, stop)]

    _runtime.launch_split(ray_cast_kernel, p_film.shape[0], args, dev)


def gather_hits(ctx: TextureContext, sigma_px: float, dev: str) -> HitPoints | None:
    """The hits of a pass compacted on the device, or None when nothing was hit.

    Returns a `HitPoints` of count entries: pixel (int32), p, n, J_u, J_v (vec3), uv,
    J_uv_u, J_uv_v (vec2), the footprint columns sigma_px times the context's
    derivatives; only the count (4 bytes) crosses to the host.
    """
    n = ctx.mask.shape[0]
    slot = wp.empty(n, dtype=wp.int32, device=dev)
    wp.utils.array_scan(ctx.mask, slot, inclusive=False)
    count = int(slot[n - 1 : n].numpy()[0] + ctx.mask[n - 1 : n].numpy()[0])
    if count == 0:
        return None
    hit = _runtime.struct_arrays(HitPoints, count, dev)
    inputs = [ctx, slot, float(sigma_px)]
    wp.launch(ray_gather_hits, dim=n, inputs=inputs, outputs=[hit], device=dev)
    return hit


def texture_context(mesh, camera: Camera, p_film=None) -> dict[str, np.ndarray]:
    """The texture context (pbrt-v4) of the rays through film positions, as numpy.

    mesh : `mesh.RayMesh`; p_film : (n, 2) float, optional; default every pixel centre.
    Returns mask (n,) int32, p, n, dpdx, dpdy (n, 3), uv, duvdx, duvdy (n, 2) (columns
    (du, dv) per pixel step in x and in y), depth (n,). Tests compare it to closed forms.
    """
    dev = mesh.device
    load_stage(dev)
    pf = camera.pixel_centres() if p_film is None else check_rows("p_film", p_film, 2)
    ctx = context_empty(len(pf), dev)
    p = wp.array(np.asarray(pf, dtype=np.float32), dtype=wp.vec2, device=dev)
    cast(mesh.geometry, camera.params(), p, ctx, dev)
    return context_numpy(ctx)


__all__ = ["cast", "gather_hits", "load_stage", "texture_context"]

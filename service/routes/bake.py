"""Baked noise textures in a mesh's UV space, or the mesh back as a textured GLB."""

from __future__ import annotations

import asyncio
import time

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import Response

from warp_kernels import bake as baking

from .. import evaluate, formats, noise_build
from ..jobs import Outcome
from ..problems import Problem
from ..schemas import BAKE_FORMATS, BakeParams
from ._common import check_count, mesh_upload, state
from .jobs import TIMINGS_HEADER, run_or_start
from .noise import _sigma
from .render import checked_mesh, job_response, mesh_body

router = APIRouter(prefix="/v1", tags=["bake"])

BAKE_TYPES = {**formats.IMAGE_TYPES, "glb": formats.GLB}


@router.post(
    "/bake",
    operation_id="bake_texture",
    summary="Bake noise into a mesh's UV space",
    description=BakeParams.__doc__,
    responses={
        200: {
            "description": "The texture (PNG, EXR, TIFF), or with Accept: model/gltf-binary "
            "(or format glb) the mesh as GLB with the texture as its base colour. "
            "`X-Gabortex-Timings`: JSON seconds per stage.",
            "content": {
                t: {"schema": {"type": "string", "format": "binary"}} for t in BAKE_TYPES.values()
            },
            "headers": {TIMINGS_HEADER: {"schema": {"type": "string"}}},
        },
        202: job_response(),
    },
    openapi_extra=mesh_body(BakeParams, "BakeParams"),
)
async def bake_texture(request: Request) -> Response:
    """A texture of the noise on the mesh's surface, padded across UV seams (xatlas UVs
    when the mesh has none)."""
    st = state(request)
    cfg = st.settings
    params, fmt, data = await mesh_upload(request, BakeParams, BAKE_FORMATS)
    out_format = (
        "glb" if formats.wants(request.headers.get("accept"), formats.GLB) else params.format
    )
    noise = noise_build.build_for_mesh(params.noise, params.mode, cfg.max_octaves, cfg.max_impulses)
    res = params.resolution
    texels = res * res
    check_count(texels, cfg.max_image_pixels, "resolution", "texels")
    t0 = time.perf_counter()
    mesh = await asyncio.to_thread(formats.read_mesh, data, fmt, cfg.max_vertices, cfg.max_faces)
    vertices, faces, normals, uvs = checked_mesh(mesh)
    decode = time.perf_counter() - t0
    as_job = params.run_async or texels > cfg.async_texels or len(faces) > cfg.async_faces
    unwrap_timeout = cfg.job_timeout_s if as_job else cfg.request_timeout_s

    def work(should_stop, progress) -> Outcome:
        progress(0, 1)
        try:
            result = baking.bake(
                vertices,
                faces,
                noise,
                res,
                params.mode,
                uvs=uvs,
                vertex_normals=normals,
                padding=params.padding,
                filtered=noise.filter,
                device=st.device,
                unwrap_timeout=unwrap_timeout,
            )
        except TimeoutError as exc:
            raise Problem(503, f"mesh: {exc}; upload a mesh with UVs", kind="timeout") from exc
        if should_stop():
            raise evaluate.Cancelled()
        t = {k: result.timings[k] for k in ("unwrap", "rasterize", "noise", "padding")}
        start = time.perf_counter()
        body = encode_bake(result, noise, params, out_format)
        t["encode"] = time.perf_counter() - start
        return Outcome(body, BAKE_TYPES[out_format], t)

    response = await run_or_start(request, "bake", work, as_job, {"decode": decode})
    st.metrics.samples.labels("bake").inc(texels)
    return response


def encode_bake(result: baking.BakeResult, noise, params: BakeParams, out_format: str) -> bytes:
    """The texture as PNG (grey map of /v1/texture), EXR/TIFF (raw), or a textured GLB."""
    if out_format in ("exr", "tiff"):
        return formats.image_bytes(result.texture, out_format)
    sigma = _sigma(noise, params.mode, result.texture[result.padded_mask])
    grey = formats.grey(result.texture, sigma)
    if out_format == "png":
        return formats.image_bytes(grey, "png", params.bit_depth)
    rgb = np.repeat(formats.quantize(grey, 8)[:, :, None], 3, axis=2)
    return formats.textured_glb_bytes(
        result.vertices, result.faces, result.uvs, rgb, result.vertex_normals
    )

"""Baked noise textures in a mesh's UV space, or the mesh back as a textured GLB."""

from __future__ import annotations

import asyncio
import time

from fastapi import APIRouter, Request
from fastapi.responses import Response

from warp_kernels import bake as baking

from .. import budget, decoding, encoding, estimate, evaluate, noise_build, openapi
from ..deps import state
from ..jobs import TIMINGS_HEADER, Outcome, run_or_start
from ..limits import check_count
from ..problems import Problem
from ..schemas import BAKE_FORMATS, BakeParams

router = APIRouter(prefix="/v1", tags=["bake"])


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
            "content": openapi.binary(encoding.BAKE_TYPES.values()),
            "headers": {TIMINGS_HEADER: {"schema": {"type": "string"}}},
        },
        202: openapi.job_response(),
    },
    openapi_extra=openapi.mesh_body(BakeParams),
)
async def bake_texture(request: Request) -> Response:
    """A texture of the noise on the mesh's surface, padded across UV seams (xatlas UVs
    when the mesh has none)."""
    st = state(request)
    cfg = st.settings
    params, fmt, data = await decoding.mesh_upload(request, BakeParams, BAKE_FORMATS)
    out_format = (
        "glb" if encoding.wants(request.headers.get("accept"), encoding.GLB) else params.format
    )
    noise = noise_build.build_for_mesh(params.noise, params.mode, cfg.max_octaves, cfg.max_impulses)
    res = params.resolution
    texels = res * res
    check_count(texels, cfg.max_image_pixels, "resolution", "texels")
    t0 = time.perf_counter()
    vertices, faces, normals, uvs = await asyncio.to_thread(
        lambda: decoding.checked_mesh(
            decoding.read_mesh(data, fmt, cfg.max_vertices, cfg.max_faces)
        )
    )
    decode = time.perf_counter() - t0
    as_job = params.run_async or texels > cfg.async_texels or len(faces) > cfg.async_faces
    unwrap_timeout = cfg.job_timeout_s if as_job else cfg.request_timeout_s
    await estimate.refuse_if_costly(
        st.scheduler,
        as_job,
        estimate.check_bake,
        *(noise, params.mode, vertices, faces, normals, res),
        cfg.job_timeout_s if as_job else cfg.budget_s(),
        st.device,
    )

    def work(should_stop, progress) -> Outcome:
        progress(0, 1)
        try:
            result = baking.bake(
                vertices,
                faces,
                budget.Stoppable(noise, should_stop, st.chunk),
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
        body = encoding.bake_bytes(result, noise, params.mode, out_format, params.bit_depth)
        t["encode"] = time.perf_counter() - start
        return Outcome(body, encoding.BAKE_TYPES[out_format], t)

    response = await run_or_start(request, "bake", work, as_job, {"decode": decode})
    st.metrics.samples.labels("bake").inc(texels)
    return response

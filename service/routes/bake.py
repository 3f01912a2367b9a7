"""Baked noise textures in a mesh's UV space, or the mesh back as a textured GLB."""

from __future__ import annotations

import asyncio
import json
import time

from fastapi import APIRouter, Request
from fastapi.responses import Response

from warp_kernels import bake as baking

from .. import budget, decoding, encoding, estimate, evaluate, meshio, noise_build, openapi
from ..deps import state
from ..jobs import TIMINGS_HEADER, Outcome, run_or_start
from ..limits import check_count
from ..meshio import atlas
from ..noise_build import check_gradient
from ..problems import Problem
from ..schemas import BAKE_FORMATS, BakeParams

router = APIRouter(prefix="/v1", tags=["bake"])

# where each object's UVs went in a several-object atlas: JSON [{object, offset, scale}]
ATLAS_HEADER = "X-Gabortex-Atlas"


@router.post(
    "/bake",
    operation_id="bake_texture",
    summary="Bake noise into a mesh's UV space",
    description=BakeParams.__doc__,
    responses={
        200: {
            "description": "The texture (PNG, EXR, TIFF; with map normal the normal map), "
            "or with Accept: model/gltf-binary (or format glb) the mesh as GLB with the "
            "texture as its base colour (and the normal map as its normalTexture, with "
            "TANGENT attributes). `X-Gabortex-Timings`: JSON seconds per stage.",
            "content": openapi.binary(encoding.BAKE_TYPES.values()),
            "headers": {
                TIMINGS_HEADER: {"schema": {"type": "string"}},
                meshio.CHANGES_HEADER: meshio.CHANGES_DOC,
                ATLAS_HEADER: {
                    "description": "Several objects: where each one's UVs went in the "
                    'atlas, JSON [{"object", "offset": [u, v], "scale"}].',
                    "schema": {"type": "string"},
                },
            },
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
    strength = params.normal_map.strength if params.normal_map is not None else None
    if strength is not None:
        check_gradient(noise, params.mode, "normal_map")
    res = params.resolution
    texels = res * res
    check_count(texels, cfg.max_image_pixels, "resolution", "texels")
    t0 = time.perf_counter()
    mesh = await asyncio.to_thread(
        decoding.read_mesh, data, fmt, cfg.max_vertices, cfg.max_faces, params.up
    )
    vertices, faces, normals, _ = await asyncio.to_thread(decoding.checked_mesh, mesh)
    scene = mesh.scene
    decode = time.perf_counter() - t0
    faced = [k for k, o in enumerate(scene.objects) if len(o.triangles)]
    try:
        atlas.grid_for(len(faced), res)
    except ValueError as exc:
        field = "mesh" if str(exc).startswith("mesh") else "resolution"
        raise Problem(422, str(exc), field=field) from exc
    changes = []
    unwrapped = [scene.objects[k].name for k in faced if scene.objects[k].uvs is None]
    if unwrapped:
        changes.append("uvs generated (xatlas): " + ", ".join(unwrapped))
    if len(faced) > 1:
        g, _ = atlas.grid_for(len(faced), res)
        changes.append(f"uvs of {len(faced)} objects laid out in a {g} x {g} atlas")
    faces_limit = cfg.async_faces_for(st.device, "bake")
    as_job = (
        params.run_async
        or texels > cfg.async_texels
        or (faces_limit is not None and len(mesh.faces) > faces_limit)
    )
    probe = noise if strength is None else estimate.with_gradient(noise)
    limit_s, job_after_s = cfg.work_limits(as_job)
    seconds = await estimate.refuse_if_costly(
        st.scheduler,
        as_job,
        estimate.check_bake,
        *(probe, params.mode, vertices, faces, normals, res),
        limit_s,
        st.device,
        decide_s=job_after_s,
    )
    as_job = as_job or seconds > job_after_s  # long noise work: a job, as above
    unwrap_timeout = cfg.job_timeout_s if as_job else cfg.request_timeout_s

    def bake_one(k: int, cell: int, should_stop) -> baking.BakeResult:
        obj = scene.objects[k]

        def stop_point() -> None:  # xatlas and the bake's stages stop here when cancelled
            if should_stop():
                raise evaluate.Cancelled()

        try:
            return baking.bake(
                obj.world_positions(),
                obj.triangles,
                budget.Stoppable(noise, should_stop, st.chunk),
                cell,
                params.mode,
                uvs=obj.uvs,
                vertex_normals=scene.split_normals(obj),
                padding=params.padding,
                filtered=noise.filter,
                device=st.device,
                unwrap_timeout=unwrap_timeout,
                checkpoint=stop_point,
                normal_strength=strength,
            )
        except TimeoutError as exc:
            raise Problem(503, f"mesh: {exc}; upload a mesh with UVs", kind="timeout") from exc
        except ValueError as exc:
            raise Problem(422, f"mesh: {obj.name}: {exc}", field="mesh") from exc

    def work(should_stop, progress) -> Outcome:
        progress(0, 1)
        result = atlas.bake_objects(
            faced, lambda k, cell: bake_one(k, cell, should_stop), res, should_stop
        )
        if should_stop():
            raise evaluate.Cancelled()
        stages = ("unwrap", "rasterize", "noise", "padding")
        stages += ("normal_map",) if strength is not None else ()
        t = {k: result.timings.get(k, 0.0) for k in stages}
        start = time.perf_counter()
        body = encoding.bake_bytes(
            result, scene, noise, params.mode, out_format, params.bit_depth, params.map
        )
        t["encode"] = time.perf_counter() - start
        return Outcome(body, encoding.BAKE_TYPES[out_format], t, headers)

    headers = meshio.changes_header(scene, changes)
    if len(faced) > 1:
        layout = atlas.layout([scene.objects[k].name for k in faced], res)
        headers[ATLAS_HEADER] = json.dumps(layout, separators=(",", ":"))
    response = await run_or_start(request, "bake", work, as_job, {"decode": decode})
    response.headers.update(headers)  # the 202 of a job too
    st.metrics.samples.labels("bake").inc(texels)
    return response

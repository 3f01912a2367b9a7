"""Baked noise textures in a mesh's UV space, or the mesh back as a textured GLB."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import Response

from warp_kernels import bake as baking

from .. import evaluate, formats, meshio
from ..jobs import Outcome
from ..meshio import atlas
from ..problems import Problem
from ..schemas import BAKE_FORMATS, BakeParams
from ._common import check_count, mesh_upload, state
from .jobs import TIMINGS_HEADER, run_or_start
from .noise import _sigma
from .render import checked_mesh, job_response, mesh_body

router = APIRouter(prefix="/v1", tags=["bake"])

BAKE_TYPES = {**formats.IMAGE_TYPES, "glb": formats.GLB}
# where each object's UVs went in a several-object atlas: JSON [{object, offset, scale}]
ATLAS_HEADER = "X-Gabortex-Atlas"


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
    noise = evaluate.build_for_mesh(params.noise, params.mode, cfg.max_octaves, cfg.max_impulses)
    res = params.resolution
    texels = res * res
    check_count(texels, cfg.max_image_pixels, "resolution", "texels")
    t0 = time.perf_counter()
    mesh = await asyncio.to_thread(
        formats.read_mesh, data, fmt, cfg.max_vertices, cfg.max_faces, params.up
    )
    checked_mesh(mesh)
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
    as_job = params.run_async or texels > cfg.async_texels or len(mesh.faces) > cfg.async_faces
    unwrap_timeout = cfg.job_timeout_s if as_job else cfg.request_timeout_s

    def bake_one(k: int, cell: int) -> baking.BakeResult:
        obj = scene.objects[k]
        try:
            return baking.bake(
                obj.world_positions(),
                obj.triangles,
                noise,
                cell,
                params.mode,
                uvs=obj.uvs,
                vertex_normals=scene.split_normals(obj),
                padding=params.padding,
                filtered=noise.filter,
                device=st.device,
                unwrap_timeout=unwrap_timeout,
            )
        except TimeoutError as exc:
            raise Problem(503, f"mesh: {exc}; upload a mesh with UVs", kind="timeout") from exc
        except ValueError as exc:
            raise Problem(422, f"mesh: {obj.name}: {exc}", field="mesh") from exc

    def work(should_stop, progress) -> Outcome:
        progress(0, 1)
        result = atlas.bake_objects(faced, bake_one, res, should_stop)
        if should_stop():
            raise evaluate.Cancelled()
        t = {k: result.timings.get(k, 0.0) for k in ("unwrap", "rasterize", "noise", "padding")}
        start = time.perf_counter()
        body = encode_bake(result, scene, noise, params, out_format)
        t["encode"] = time.perf_counter() - start
        return Outcome(body, BAKE_TYPES[out_format], t, headers)

    headers = meshio.changes_header(scene, changes)
    if len(faced) > 1:
        layout = atlas.layout([scene.objects[k].name for k in faced], res)
        headers[ATLAS_HEADER] = json.dumps(layout, separators=(",", ":"))
    response = await run_or_start(request, "bake", work, as_job, {"decode": decode})
    response.headers.update(headers)  # the 202 of a job too
    st.metrics.samples.labels("bake").inc(texels)
    return response


def encode_bake(result: atlas.Atlas, scene, noise, params: BakeParams, out_format: str) -> bytes:
    """The texture as PNG (grey map of /v1/texture), EXR/TIFF (raw), or a textured GLB of
    the scene (objects, names and transforms kept; each object over its atlas UVs)."""
    if out_format in ("exr", "tiff"):
        return formats.image_bytes(result.texture, out_format)
    sigma = _sigma(noise, params.mode, result.texture[result.padded_mask])
    grey = formats.grey(result.texture, sigma)
    if out_format == "png":
        return formats.image_bytes(grey, "png", params.bit_depth)
    rgb = np.repeat(formats.quantize(grey, 8)[:, :, None], 3, axis=2)
    png = formats.encode(rgb, "png")
    parts = {}
    for b in result.bakes:
        obj = scene.objects[b.obj]
        vmap = b.result.vertex_map
        normals = meshio.writers.object_normals(scene, obj)[vmap]
        parts[b.obj] = (obj.positions[vmap], b.result.faces, result.atlas_uvs(b), normals)
    return meshio.textured_glb_bytes(scene, parts, png)

"""`POST /v1/render`: a ray-cast image of an uploaded mesh wearing the noise."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request
from fastapi.responses import Response

from service import openapi
from service.answers import encoding
from service.bodies import meshes
from service.deps import OwnerDep, RuntimeDep
from service.schemas import RENDER_FORMATS, RenderParams
from service.work.render import render_upload

router = APIRouter(prefix="/v1", tags=["render"])


@router.post(
    "/render",
    operation_id="render_mesh",
    summary="Render a mesh wearing filtered noise",
    **openapi.mesh_route(
        RenderParams,
        "The image. `X-Gabortex-Timings`: JSON seconds per stage "
        "(decode, bvh_build, ray_cast, noise, shade, encode, request).",
        encoding.RENDER_TYPES.values(),
    ),
)
async def render_mesh(request: Request, st: RuntimeDep, owner: OwnerDep) -> Response:
    """A ray-cast image of the uploaded or stored mesh, each pixel's noise filtered with
    its footprint."""
    start = time.perf_counter()
    source = await meshes.mesh_request(request, st, owner, RenderParams, RENDER_FORMATS)
    upload_s = time.perf_counter() - start
    return await render_upload(
        source=source, upload_s=upload_s, st=st, owner=owner, request=request
    )

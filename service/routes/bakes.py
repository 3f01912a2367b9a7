"""`POST /v1/bake`: noise baked into an uploaded mesh's UV space."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response

from service import openapi
from service.answers import encoding
from service.bodies import meshes
from service.deps import OwnerDep, RuntimeDep
from service.schemas import BAKE_FORMATS, BakeParams
from service.work.bake import ATLAS_HEADER, bake_upload

router = APIRouter(prefix="/v1", tags=["bake"])


@router.post(
    "/bake",
    operation_id="bake_texture",
    summary="Bake noise into a mesh's UV space",
    description=BakeParams.__doc__,
    responses=openapi.mesh_work_responses(
        "The texture (PNG, EXR, TIFF; with map normal the normal map), or with Accept: "
        "model/gltf-binary (or format glb) the mesh as GLB with the texture as its base "
        "colour (and the normal map as its normalTexture, with TANGENT attributes). "
        "`X-Gabortex-Timings`: JSON seconds per stage.",
        encoding.BAKE_TYPES.values(),
        headers={
            ATLAS_HEADER: {
                "description": "Several objects: where each one's UVs went in the "
                'atlas, JSON [{"object", "offset": [u, v], "scale"}].',
                "schema": {"type": "string"},
            },
        },
    ),
    openapi_extra=openapi.mesh_body(BakeParams),
)
async def bake_texture(request: Request, st: RuntimeDep, owner: OwnerDep) -> Response:
    """A texture of the noise on the mesh's surface, padded across UV seams (xatlas UVs
    when the mesh has none)."""
    params, fmt, data = await meshes.mesh_upload(
        request, BakeParams, BAKE_FORMATS, max_json_bytes=st.settings.max_json_bytes
    )
    glb = encoding.wants(request.headers.get("accept"), encoding.GLB)
    return await bake_upload(
        params=params,
        fmt=fmt,
        data=data,
        out_format="glb" if glb else params.format,
        st=st,
        owner=owner,
        request=request,
    )

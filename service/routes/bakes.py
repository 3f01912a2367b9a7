"""`POST /v1/bake`: noise baked into an uploaded mesh's UV space."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response

from service import openapi
from service.answers import encoding
from service.bodies import meshes
from service.deps import OwnerDep, RuntimeDep
from service.problems import Problem
from service.schemas import BAKE_FORMATS, BakeParams
from service.work.bake import ATLAS_HEADER, bake_upload

router = APIRouter(prefix="/v1", tags=["bake"])


@router.post(
    "/bake",
    operation_id="bake_texture",
    summary="Bake noise into a mesh's UV space",
    **openapi.mesh_route(
        BakeParams,
        "The texture (PNG, EXR, TIFF; with map normal the normal map), or with Accept: "
        "model/gltf-binary (or format glb) the mesh as GLB with the texture as its base "
        "colour (and the normal map as its normalTexture, with TANGENT attributes); with "
        "Accept: model/vnd.usdz+zip a USDZ of the mesh (file vertices, atlas UVs as "
        "primvars:st) bound to a UsdPreviewSurface with the same textures (diffuseColor, "
        "normal); model/vnd.usda is a 406 (a text layer carries no images). "
        "`X-Gabortex-Timings`: JSON seconds per stage.",
        encoding.BAKE_TYPES.values(),
        headers={
            ATLAS_HEADER: {
                "description": "Several objects: where each one's UVs went in the "
                'atlas, JSON [{"object", "offset": [u, v], "scale"}] with ASCII escapes; '
                'over 1024 characters, the entries that fit, then {"cut": <entries left '
                "out>}.",
                "schema": {"type": "string"},
            },
        },
    ),
)
async def bake_texture(request: Request, st: RuntimeDep, owner: OwnerDep) -> Response:
    """A texture of the noise on the mesh's surface, padded across UV seams (xatlas UVs
    when the mesh has none)."""
    source = await meshes.mesh_request(request, st, owner, BakeParams, BAKE_FORMATS)
    params = source.params
    accept = request.headers.get("accept")
    out_format = "glb" if encoding.wants(accept, encoding.GLB) else params.format
    if out_format != "glb" and encoding.wants(accept, encoding.USDZ):
        out_format = "usdz"
    elif out_format not in ("glb", "usdz") and encoding.wants(accept, encoding.USDA):
        raise Problem(
            406,
            f"accept: a text USD layer cannot carry the baked textures; ask for {encoding.USDZ}"
            " (the same stage with its textures packaged)",
            field="accept",
            kind="not-acceptable",
        )
    return await bake_upload(
        params=params,
        fmt=source.fmt,
        data=await source.file(st.meshes, owner),
        out_format=out_format,
        st=st,
        owner=owner,
        request=request,
    )

"""`/v1/meshes`: a mesh uploaded once and named by id (`mesh_id`) in renders, bakes and
mesh evaluations, so that a tool orbiting one mesh (the designer, a turntable, a
look-development loop) sends the file once instead of with every frame.

The upload is decoded and checked as a render's would be (415, 413, 422 as there), so a
stored mesh is one every mesh route can take; its record says what the decoding found.
A render of it then skips the upload, the decoding and the BVH build: this process keeps
the last `mesh_cache_entries` stored meshes decoded on its device. Each key holds at most
`key_meshes` meshes and `key_mesh_bytes` bytes of files (429 with Retry-After beyond); a
mesh lives `ttl_s` after its upload and after each use.
"""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse

from service import openapi
from service.bodies import meshes
from service.deps import OwnerDep, RuntimeDep
from service.meshstore import no_such_mesh
from service.schemas import MeshInfo, MeshList, MeshUploadParams

router = APIRouter(prefix="/v1/meshes", tags=["meshes"])

_INFO = {"content": {"application/json": {"schema": openapi.schema_ref(MeshInfo)}}}


@router.post(
    "",
    operation_id="store_mesh",
    summary="Store a mesh for later requests",
    status_code=201,
    responses={
        201: {
            "description": "The stored mesh; `Location` is its URL, `id` what requests "
            "name as `mesh_id`.",
            **_INFO,
            "headers": {"Location": {"schema": {"type": "string"}}},
        }
    },
    openapi_extra=openapi.mesh_body(MeshUploadParams),
)
async def store_mesh(request: Request, st: RuntimeDep, owner: OwnerDep) -> Response:
    """Decode and check the uploaded mesh, then keep it for this key under a new id."""
    cfg = st.settings
    source = await meshes.mesh_upload(request, MeshUploadParams, max_json_bytes=cfg.max_json_bytes)
    data = source.data
    ttl_s = st.meshes.check_upload(len(data), source.params.ttl_s)
    await st.meshes.check_room(owner, len(data))

    def decode():
        # as a render decodes it, so that the first render of the default up axis finds
        # it decoded, checked, on the device and with its BVH
        mesh = meshes.read_within(cfg, data, source.fmt, up=None, device_normals=True)
        scene = mesh.scene
        found = {
            "format": source.fmt,
            "vertices": len(scene.points),
            "faces": sum(len(o.triangles) for o in scene.objects),
            "objects": len(scene.objects),
            "has_uvs": mesh.uvs is not None,
            "up": scene.up,
        }
        if mesh.faces is None:
            return found, None
        ray_mesh = meshes.ray_mesh(mesh, st.device)
        ray_mesh.build()
        return found, (mesh, ray_mesh)

    found, decoded = await st.decoder.run(decode, request=request)
    stored = await st.meshes.put(owner, data, found, ttl_s)
    if decoded is not None:
        st.decoded.put((stored.id, None), decoded)
    url = f"/v1/meshes/{stored.id}"
    return JSONResponse(stored.answer(), status_code=201, headers={"Location": url})


@router.get(
    "",
    operation_id="list_meshes",
    summary="This key's stored meshes",
    response_model=MeshList,
)
async def list_meshes(st: RuntimeDep, owner: OwnerDep) -> dict:
    """The key's stored meshes, the oldest first."""
    return {"meshes": [s.answer() for s in await st.meshes.list(owner)]}


@router.get(
    "/{mesh_id}",
    operation_id="get_mesh",
    summary="A stored mesh's record",
    response_model=MeshInfo,
    responses={404: {"description": "No such stored mesh for this key."}},
)
async def get_mesh(mesh_id: str, st: RuntimeDep, owner: OwnerDep) -> dict:
    """What the mesh's upload was, what its decoding found and when it expires (reading
    it is not a use: its life does not start again)."""
    stored = await st.meshes.get(owner, mesh_id)
    if stored is None:
        raise no_such_mesh(mesh_id)
    return stored.answer()


@router.delete(
    "/{mesh_id}",
    operation_id="delete_mesh",
    summary="Delete a stored mesh",
    status_code=204,
    responses={404: {"description": "No such stored mesh for this key."}},
)
async def delete_mesh(mesh_id: str, st: RuntimeDep, owner: OwnerDep) -> Response:
    """Free the mesh's share of this key's storage now; requests naming it then get a 422."""
    if not await st.meshes.delete(owner, mesh_id):
        raise no_such_mesh(mesh_id)
    st.decoded.forget(mesh_id)
    return Response(status_code=204)

"""Uploaded meshes: the multipart upload (`mesh` file, `params` JSON), the format
allowlisted, and one decoder, `read_mesh` (the file read by `service.meshio`, its counts
checked from the headers first), into an `UploadedMesh` the kernels take. Meshes are
parsed from memory with an allowlisted `file_type` (never the client's file name).
Failures are problem+json naming the field: 415 for a media type or format, 422 for
content, 413 for counts.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import numpy as np
from fastapi import Request
from pydantic import BaseModel

from service import meshio
from service.bodies.json_body import params_of, params_part, sized_json, unsupported_type
from service.bodies.multipart import read_body, split_multipart
from service.config import Settings
from service.meshstore import MeshStore, StoredMesh, no_such_mesh
from service.problems import Problem
from service.schemas import MAX_COORDINATE
from warp_kernels.args import ArgumentError
from warp_kernels.mesh import RayMesh, check_mesh, smooth_normals

MESH_FORMATS = meshio.MESH_FORMATS


# the most characters of a client's format or file name an error message repeats
MAX_ECHO = 40


def mesh_format(filename: str | None, override: str | None) -> str:
    """The mesh format: the `format` field, else the file extension; allowlisted (else 415)."""
    fmt = override
    if not fmt and filename and "." in filename:
        fmt = filename.rsplit(".", 1)[1]
    fmt = (fmt or "").lower().lstrip(".")
    if fmt not in MESH_FORMATS:
        # the client's text is echoed only as far as a format name goes: a part or file
        # name may be as long as the body
        shown = repr(fmt[:MAX_ECHO]) + ("..." if len(fmt) > MAX_ECHO else "") if fmt else "(none)"
        raise Problem(
            415,
            f"format: unsupported mesh format {shown}; use one of {', '.join(MESH_FORMATS)}",
            field="format",
        )
    return fmt


@dataclass
class MeshInput:
    """A mesh request's parameters and its mesh: a file uploaded with it (`data`), or a
    stored mesh it names by `mesh_id` (`stored`, its bytes read only when needed)."""

    params: BaseModel
    fmt: str
    data: bytes | None
    stored: StoredMesh | None = None

    async def file(self, store: MeshStore, owner: str) -> bytes:
        """The mesh file's bytes: the upload's, or the stored mesh's from `store`."""
        if self.data is None:
            data = await store.data(owner, self.stored.id)
            if data is None:  # expired or deleted since the request named it
                raise no_such_mesh(self.stored.id, "mesh_id")
            self.data = data
        return self.data


async def mesh_upload(
    request: Request,
    model: type[BaseModel],
    allowed_outputs=None,
    *,
    max_json_bytes: int,
    store: MeshStore | None = None,
    owner: str | None = None,
) -> MeshInput:
    """The parameters and the mesh of a mesh request.

    Either multipart/form-data with a `mesh` file part and a `params` JSON part, or, for
    a stored mesh, `params` naming it by `mesh_id`: multipart without a `mesh` part, or
    the parameters as the whole JSON body. The mesh format is the form's `format` field,
    else the file extension, allowlisted (415); a stored mesh keeps its upload's format.
    `params` is `model` as JSON (defaults when left out); an output `format` inside params
    outside `allowed_outputs` is a 415 too, before validation. The id is looked up in
    `store` for `owner` (422 naming `mesh_id` when this key has no such mesh) and its life
    renewed.

    The body is read once into one buffer and split in place (`multipart.split_multipart`:
    no spooled file written and read back, which cost a 25 MB mesh about twice the time);
    the mesh is one copy of its part.
    """
    ctype = request.headers.get("content-type", "")
    names_stored = "mesh_id" in model.model_fields
    if ctype.startswith("application/json") and names_stored:
        source = await _json_params(request, model, allowed_outputs, max_json_bytes)
    elif ctype.startswith("multipart/form-data"):
        body = await read_body(request)

        def parse():  # passes over the whole body: not on the event loop
            parts = split_multipart(body, ctype, 6)
            params = params_part(parts, model, max_json_bytes, allowed_outputs)
            filename, mesh = parts.get("mesh", (None, None))
            if getattr(params, "mesh_id", None) is not None:
                if filename is not None or mesh is not None:
                    raise Problem(
                        422,
                        "mesh_id: a request names a stored mesh or uploads a mesh file, not both",
                        field="mesh_id",
                    )
                return MeshInput(params, "", None)
            if filename is None:
                raise Problem(
                    422, "mesh: missing (a file part, or a stored mesh's mesh_id)", field="mesh"
                )
            override = parts.get("format")
            if override is not None:
                override = bytes(override[1]).decode("utf-8", "replace")
            fmt = mesh_format(filename.decode("utf-8", "replace"), override)
            return MeshInput(params, fmt, bytes(mesh))

        source = await asyncio.to_thread(parse)
    else:
        wanted = "use multipart/form-data"
        if names_stored:
            wanted += ", or application/json naming a stored mesh_id"
        raise unsupported_type(ctype, wanted)
    if source.data is None:
        if store is None:
            raise Problem(422, "mesh_id: this route takes an uploaded mesh file", field="mesh_id")
        source.stored = await store.use(owner, source.params.mesh_id)
        source.fmt = source.stored.format
    return source


async def mesh_request(request: Request, st, owner: str, model, allowed_outputs=None):
    """`mesh_upload` as every mesh route calls it: under the server's JSON limit, a
    `mesh_id` looked up in its stored meshes for `owner`. st : the route's `Runtime`."""
    return await mesh_upload(
        request,
        model,
        allowed_outputs,
        max_json_bytes=st.settings.max_json_bytes,
        store=st.meshes,
        owner=owner,
    )


async def _json_params(request: Request, model, allowed_outputs, max_bytes: int) -> MeshInput:
    """A JSON body of parameters naming a stored mesh (no file: nothing else to send)."""
    raw = await read_body(request)
    data = await asyncio.to_thread(sized_json, raw, "body", max_bytes)
    if isinstance(data, dict) and "mesh" in data:
        raise Problem(
            422,
            "mesh: a JSON body carries no mesh file; upload it as multipart/form-data, or "
            "name a stored mesh by mesh_id",
            field="mesh",
        )
    params = params_of(data, model, "body", allowed_outputs)
    if getattr(params, "mesh_id", None) is None:
        raise Problem(
            422,
            "mesh_id: required in a JSON body (or upload the mesh file as multipart/form-data)",
            field="mesh_id",
        )
    return MeshInput(params, "", None)


@dataclass
class UploadedMesh:
    """A parsed upload: vertices (S, 3) float64 world space, normals (S, 3) or None (the
    file's own, else area-weighted from the faces), faces (F, 3) int or None (a point
    cloud), uvs (S, 2) float64 or None; `scene` the file as `service.meshio` read it (file
    vertices, objects, up axis, changes) and `vertex` (S,) the file vertex of each row.

    The rows are the scene's split vertices (as the ray caster and the baker take them),
    or its file vertices in the file's order when `read_mesh` is asked for those."""

    vertices: np.ndarray
    normals: np.ndarray | None
    faces: np.ndarray | None
    uvs: np.ndarray | None
    scene: meshio.Scene
    vertex: np.ndarray
    # with `read_mesh(device_normals=True)`: normals None, and these (S,) groups for
    # `warp_kernels.mesh.smooth_normals`, which makes the smooth normals on the device
    normal_groups: np.ndarray | None = None


def read_mesh(
    data: bytes,
    fmt: str,
    max_vertices: int,
    max_faces: int,
    up: str | None = None,
    *,
    file_vertices: bool = False,
    device_normals: bool = False,
    bounds: dict | None = None,
) -> UploadedMesh:
    """The upload as an `UploadedMesh`, texture coordinates included when the file has them.

    The one mesh decoder of the service (every mesh route calls it); `service.meshio`
    reads the file and checks each count once (413: from the file's headers before
    decoding where the format states its counts, else as the reader goes). up : the
    file's up axis (default the format's); file_vertices : rows at the file's own vertices
    in its order (values per file vertex) rather than split vertices (renders, bakes);
    device_normals : leave the smooth normals of a mesh without its own to the device
    (`normals` None, `normal_groups` set); bounds : `meshio.read_mesh`'s other limits
    (max_corners, max_json_bytes, max_objects).
    """
    if not data:
        raise Problem(422, "mesh: empty upload", field="mesh")
    scene = meshio.read_mesh(
        data, fmt, max_vertices=max_vertices, max_faces=max_faces, up=up, **(bounds or {})
    )
    if np.abs(scene.points).max() > MAX_COORDINATE:
        raise Problem(
            422, f"mesh: vertex coordinates must be within +-{MAX_COORDINATE:g}", field="mesh"
        )
    every = np.arange(len(scene.points))
    if not scene.has_faces:
        return UploadedMesh(scene.points, None, None, None, scene, every)
    if file_vertices:
        faced = [_file_faces(o) for o in scene.objects if len(o.triangles)]
        faces = faced[0] if len(faced) == 1 else np.concatenate(faced)
        return UploadedMesh(scene.points, scene.point_normals(), faces, None, scene, every)
    groups = scene.normal_groups() if device_normals else None
    vertices, faces, normals, uvs, vertex = scene.render_mesh(normals=groups is None)
    return UploadedMesh(vertices, normals, faces, uvs, scene, vertex, groups)


def _file_faces(obj) -> np.ndarray:
    """(T, 3) triangles of `obj` over its file vertices (int32 when they fit)."""
    small = len(obj.vertex) == 0 or int(obj.vertex.max()) < 2**31
    return (obj.vertex.astype(np.int32) if small else obj.vertex)[obj.triangles]


def read_within(
    settings: Settings,
    data: bytes,
    fmt: str,
    *,
    up: str | None,
    file_vertices: bool = False,
    device_normals: bool = False,
) -> UploadedMesh:
    """`read_mesh` under the server's limits (`Settings.max_vertices`, `max_faces`,
    `max_polygon_corners`, `max_mesh_objects`, and `max_json_bytes` for a glTF's JSON):
    what every mesh route reads its upload with, in `Runtime.decoder`'s pool."""
    return read_mesh(
        data,
        fmt,
        max_vertices=settings.max_vertices,
        max_faces=settings.max_faces,
        up=up,
        file_vertices=file_vertices,
        device_normals=device_normals,
        bounds={
            "max_corners": settings.max_polygon_corners,
            "max_json_bytes": settings.max_json_bytes,
            "max_objects": settings.max_mesh_objects,
        },
    )


def checked_mesh(mesh: UploadedMesh, device: str | None = None):
    """(vertices, faces, normals, uvs) checked as the kernels will (422 naming `mesh`).

    With `normal_groups` (`read_mesh(device_normals=True)`) and a device, the normals are
    made there (`warp_kernels.mesh.smooth_normals`) and returned as a Warp array of vec3.
    """
    if mesh.faces is None:
        raise Problem(422, "mesh: a point cloud has no surface; upload faces", field="mesh")
    try:
        checked = check_mesh(mesh.vertices, mesh.faces, mesh.normals, mesh.uvs)
    except ArgumentError as exc:
        raise Problem(422, f"mesh: {exc}", field="mesh") from exc
    vertices, faces, normals, uvs = checked
    if normals is None and mesh.normal_groups is not None and device is not None:
        normals = smooth_normals(vertices, faces, mesh.normal_groups, device=device)
    return vertices, faces, normals, uvs


def ray_mesh(mesh: UploadedMesh, device: str) -> RayMesh:
    """The upload checked (422 naming `mesh`) and on `device` as the render's `RayMesh`,
    its BVH not yet built (`RayMesh.build`, in the worker that renders it).

    Checked and uploaded once: the smooth normals of `normal_groups` are made on the device
    from the same uploaded vertices and faces the ray kernels then read, and the estimate
    reads the mesh's checked host arrays (`vertices_np`, `uvs_np`) and its device normals.
    """
    if mesh.faces is None:
        raise Problem(422, "mesh: a point cloud has no surface; upload faces", field="mesh")
    try:
        return RayMesh(
            mesh.vertices,
            mesh.faces,
            mesh.normals,
            mesh.uvs,
            device=device,
            normal_groups=mesh.normal_groups if mesh.normals is None else None,
            build=False,
        )
    except ArgumentError as exc:
        raise Problem(422, f"mesh: {exc}", field="mesh") from exc

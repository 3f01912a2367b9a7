"""Decoding of uploads: JSON bodies and parts, .npy arrays and meshes, into checked arrays.

Every byte a client sends is turned into Python values here, and nowhere else: JSON (a
body or a multipart part) into a validated schema, .npy parts into numeric arrays read by
`np.load` straight from a view of their part of the body (no Python lists), meshes into an
`UploadedMesh` through one function, `read_mesh` (the file read by `service.meshio`, its
counts checked from the headers first). Meshes are parsed from memory with an
allowlisted `file_type` (never the client's file name). Failures are problem+json naming
the field: 415 for a media type or format, 422 for content, 413 for counts.
"""

from __future__ import annotations

import asyncio
import json
import struct
from dataclasses import dataclass

import numpy as np
from fastapi import Request
from pydantic import BaseModel
from starlette.datastructures import UploadFile

from warp_kernels import raycast
from warp_kernels.mesh import smooth_normals

from . import meshio
from .deps import state
from .limits import check_count
from .problems import Problem
from .schemas import MAX_COORDINATE, PointsParams, PointsRequest

MESH_FORMATS = meshio.MESH_FORMATS


# -- JSON ------------------------------------------------------------------------------------


def parse_json(raw: bytes | str, field: str):
    """JSON text -> Python value, 422 naming `field` when malformed."""
    try:
        return json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise Problem(422, f"{field}: not valid JSON ({exc})", field=field) from exc
    except RecursionError as exc:
        raise Problem(422, f"{field}: JSON nested too deeply", field=field) from exc


def validate(model: type[BaseModel], data, field: str = "body"):
    """model.model_validate(data); pydantic errors reach the problem handler with paths."""
    if not isinstance(data, dict):
        raise Problem(422, f"{field}: expected a JSON object", field=field)
    return model.model_validate(data)


def check_format(data, allowed) -> None:
    """An unknown output `format` is a 415 (unsupported media type), before validation."""
    fmt = data.get("format") if isinstance(data, dict) else None
    if isinstance(fmt, str) and fmt not in allowed:
        raise Problem(
            415, f"format: unsupported {fmt!r}; use one of {', '.join(allowed)}", field="format"
        )


async def json_body(request: Request):
    """The request's JSON body as Python values (415 unless the content type is JSON)."""
    ctype = request.headers.get("content-type", "")
    if not ctype.startswith("application/json"):
        raise Problem(
            415,
            f"content-type: expected application/json, got {ctype or '(none)'!r}",
            field="content-type",
        )
    raw = await request.body()
    return await asyncio.to_thread(parse_json, raw, "body")


# -- arrays ----------------------------------------------------------------------------------


def as_array(value, field: str, dtype=np.float64) -> np.ndarray:
    """Nested lists (or an array) as a numeric array; ragged input is a 422."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise Problem(422, f"{field}: not a rectangular numeric array", field=field) from exc
    return arr


def records_within(field: np.ndarray, bound: float) -> bool:
    """True when `field` is a field of a structured (N,) array (`npy_body`'s structured
    points body) whose records hold one float dtype throughout, and every value in them is
    finite and within +-bound: then one contiguous min and max over the records stand for
    every field's value test (on strided fields numpy's reductions are several times
    slower). False says nothing: the fields are then tested one by one."""
    rec = field.base
    if not isinstance(rec, np.ndarray) or rec.dtype.names is None or rec.ndim != 1:
        return False
    if not rec.flags.c_contiguous or not rec.size:
        return False
    parts = [rec.dtype.fields[k] for k in rec.dtype.names]
    base = parts[0][0].base
    if base.kind != "f" or rec.dtype.itemsize % base.itemsize:
        return False
    if any(d.base != base or offset % base.itemsize for d, offset, *_ in parts):
        return False
    flat = rec.view(base)  # every value of every record, the gaps' bytes included
    lo, hi = float(flat.min()), float(flat.max())
    return bool(np.isfinite(lo) and np.isfinite(hi) and max(hi, -lo) <= bound)


def check_array(
    arr: np.ndarray,
    field: str,
    tail: tuple[int, ...],
    n: int | None,
    bound: float | None = None,
    values: bool = True,
) -> None:
    """Shape (n, *tail), finite values within +-bound (when given), else 422 naming `field`.

    Coordinates are bounded by the range renders use (`schemas.MAX_COORDINATE`): beyond it
    float32 kernels overflow (1e39 is finite in float64, not in float32). values False
    checks the shape only (the values were tested already: `records_within`).
    """
    if arr.ndim != 1 + len(tail) or arr.shape[1:] != tail:
        want = "(N, " + ", ".join(map(str, tail)) + ")"
        raise Problem(422, f"{field}: expected shape {want}, got {arr.shape}", field=field)
    if n is not None and arr.shape[0] != n:
        raise Problem(
            422, f"{field}: expected {n} rows to match points, got {arr.shape[0]}", field=field
        )
    if not arr.size or not values:
        return
    # min and max: NaN and inf reach them, and neither makes an array-sized temporary
    lo, hi = float(arr.min()), float(arr.max())
    if arr.dtype.kind == "f" and not (np.isfinite(lo) and np.isfinite(hi)):
        raise Problem(422, f"{field}: contains NaN or infinite values", field=field)
    if bound is not None and max(hi, -lo) > bound:
        raise Problem(422, f"{field}: values must be within +-{bound:g}", field=field)


def read_npy(file, field: str) -> np.ndarray:
    """A numeric array from an .npy stream (no pickles, no object arrays)."""
    try:
        arr = np.load(file, allow_pickle=False)
    except Exception as exc:
        raise Problem(422, f"{field}: not a readable .npy array ({exc})", field=field) from exc
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        raise Problem(422, f"{field}: expected a numeric .npy array", field=field)
    return arr


async def json_part(part, field: str, max_bytes: int) -> bytes | str:
    """A JSON form field or file part's text, 413 above `max_bytes` (the JSON limit applies
    to every JSON part, whichever way it is sent)."""
    if isinstance(part, UploadFile):
        if part.size is not None and part.size > max_bytes:
            raise Problem(
                413, f"{field}: {part.size} bytes of JSON, more than {max_bytes}", field=field
            )
        return await part.read()
    if len(part) > max_bytes:
        raise Problem(
            413, f"{field}: {len(part)} bytes of JSON, more than {max_bytes}", field=field
        )
    return part


async def read_points(request: Request):
    """(PointsParams, points, normals, footprint) from a JSON or multipart request."""
    ctype = request.headers.get("content-type", "")
    st = state(request)
    if ctype.startswith("application/json"):
        raw = await request.body()

        def parse():  # a big JSON body takes a while to parse: not on the event loop
            req = validate(PointsRequest, parse_json(raw, "body"))
            check_count(len(req.points), st.settings.max_points, "points", "points")
            points = as_array(req.points, "points")
            normals = None if req.normals is None else as_array(req.normals, "normals")
            footprint = None if req.footprint is None else as_array(req.footprint, "footprint")
            params = PointsParams(noise=req.noise, mode=req.mode, output=req.output)
            return params, points, normals, footprint

        return await asyncio.to_thread(parse)
    if ctype.startswith("application/x-npy"):  # one raw .npy array: service/npy_body.py
        from .npy_body import read_points_npy

        return await read_points_npy(request, st.settings.max_points)
    if ctype.startswith("multipart/form-data"):  # parsed in memory: service/npy_body.py
        from .npy_body import read_points_multipart

        cfg = st.settings
        return await read_points_multipart(request, cfg.max_points, cfg.max_json_bytes)
    raise Problem(
        415,
        "content-type: use application/json, multipart/form-data or application/x-npy, "
        f"got {ctype or '(none)'!r}",
        field="content-type",
    )


# -- meshes ----------------------------------------------------------------------------------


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


async def mesh_upload(request: Request, model: type[BaseModel], allowed_outputs=None):
    """(params, mesh format, mesh bytes) from a multipart `mesh` + `params` request.

    The mesh format is the form's `format` field, else the file extension, allowlisted
    (415); `params` is `model` as JSON (defaults when left out). An output `format` inside
    params outside `allowed_outputs` is a 415 too, before validation.

    The body is read once into one buffer and split in place (`npy_body.split_multipart`:
    no spooled file written and read back, which cost a 25 MB mesh about twice the time);
    the mesh is one copy of its part.
    """
    from .npy_body import read_body, split_multipart

    ctype = request.headers.get("content-type", "")
    if not ctype.startswith("multipart/form-data"):
        raise Problem(
            415,
            f"content-type: use multipart/form-data, got {ctype or '(none)'!r}",
            field="content-type",
        )
    body = await read_body(request)
    max_json = state(request).settings.max_json_bytes

    def parse():  # passes over the whole body: not on the event loop
        parts = split_multipart(body, ctype, 6)
        filename, mesh = parts.get("mesh", (None, None))
        if filename is None:
            raise Problem(422, "mesh: missing (a file part)", field="mesh")
        override = parts.get("format")
        if override is not None:
            override = bytes(override[1]).decode("utf-8", "replace")
        fmt = mesh_format(filename.decode("utf-8", "replace"), override)
        params = model()
        if "params" in parts:
            raw = parts["params"][1]
            if len(raw) > max_json:
                raise Problem(
                    413, f"params: {len(raw)} bytes of JSON, more than {max_json}", field="params"
                )
            data = parse_json(bytes(raw), "params")
            if allowed_outputs is not None:
                check_format(data, allowed_outputs)
            params = validate(model, data, "params")
        return params, fmt, bytes(mesh)

    return await asyncio.to_thread(parse)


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


def _ply_counts(data: bytes) -> tuple[int, int]:
    end = data.find(b"end_header", 0, 1 << 16)
    if end < 0:
        raise ValueError("no end_header in the first 64 KiB")
    counts = {}
    for line in data[:end].decode("latin-1").splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element":
            counts[parts[1]] = int(parts[2])
    return counts.get("vertex", 0), counts.get("face", 0)


def _off_counts(data: bytes) -> tuple[int, int]:
    tokens = []
    for line in data[: 1 << 16].decode("latin-1").splitlines():
        line = line.split("#", 1)[0].split()
        tokens += line
        if len(tokens) >= 3 and tokens[0].upper().endswith("OFF") and len(tokens) >= 4:
            return int(tokens[1]), int(tokens[2])
        if len(tokens) >= 3 and not tokens[0].upper().endswith("OFF"):
            return int(tokens[0]), int(tokens[1])
    raise ValueError("no counts line")


def _stl_counts(data: bytes) -> tuple[int, int]:
    """Three corners per triangle: what the reader decodes before it welds them."""
    if len(data) >= 84:
        (n,) = struct.unpack_from("<I", data, 80)
        if 84 + 50 * n == len(data):  # binary: a header, then 50 bytes per triangle
            return 3 * n, n
    n = data.count(b"facet normal") or data.count(b"facet")
    return 3 * n, n


def _obj_counts(data: bytes) -> tuple[int, int]:
    lines = b"\n" + data
    vertices = lines.count(b"\nv ") + lines.count(b"\nv\t")
    # each polygon line is at least one triangle (more after triangulation)
    faces = lines.count(b"\nf ") + lines.count(b"\nf\t")
    return vertices, faces


def _glb_counts(data: bytes) -> tuple[int, int]:
    import pygltflib

    return _gltf_scene_counts(pygltflib.GLTF2.load_from_bytes(data))


def _gltf_counts(data: bytes) -> tuple[int, int]:
    """A .gltf's JSON (its buffers are data URIs, left encoded: only accessors are read)."""
    import pygltflib

    if data[:4] == b"glTF":  # a binary file named .gltf reads as GLB (as `meshio.gltf` does)
        return _glb_counts(data)
    return _gltf_scene_counts(pygltflib.GLTF2.gltf_from_json(data.decode("utf-8")))


def _gltf_triangles(mode: int | None, count: int) -> int:
    """Triangles of a primitive of `count` indices, as `meshio.gltf` assembles them."""
    if mode in (None, 4):
        return count // 3
    if mode in (5, 6):  # strips and fans
        return max(count - 2, 0)
    return 0  # points and lines


def _gltf_scene_counts(gltf) -> tuple[int, int]:
    """Vertices and faces of every mesh instance the default scene places (nodes that
    share a mesh, or share a parent placed many times, count once per placement), which
    is what `meshio.gltf` reads: one object per placement."""
    per_mesh = []
    for mesh in gltf.meshes or []:
        v = f = 0
        for prim in mesh.primitives or []:
            position = prim.attributes.POSITION if prim.attributes is not None else None
            count = gltf.accessors[position].count if position is not None else 0
            v += count
            if prim.indices is not None:
                f += _gltf_triangles(prim.mode, gltf.accessors[prim.indices].count)
            else:
                f += _gltf_triangles(prim.mode, count)
        per_mesh.append((v, f))
    scene = gltf.scene if gltf.scene is not None else 0
    if gltf.scenes:
        roots = list(gltf.scenes[scene].nodes or []) if 0 <= scene < len(gltf.scenes) else []
    else:
        roots = list(range(len(gltf.nodes or [])))
    vertices = faces = visits = 0
    stack = list(roots)
    while stack:
        visits += 1
        if visits > 1_000_000:
            raise ValueError("scene graph too large (or cyclic)")
        node = gltf.nodes[stack.pop()]
        if node.mesh is not None:
            vertices += per_mesh[node.mesh][0]
            faces += per_mesh[node.mesh][1]
        stack.extend(node.children or [])
    return vertices, faces


_COUNTS = {"ply": _ply_counts, "off": _off_counts, "stl": _stl_counts, "obj": _obj_counts}
_COUNTS["glb"] = _glb_counts
_COUNTS["gltf"] = _gltf_counts


def mesh_counts(data: bytes, fmt: str) -> tuple[int, int]:
    """(vertices, faces) as the file's headers state them, instances included, read
    without decoding the mesh: what the limits are checked against before decoding.

    A header that cannot be read gives (0, 0); the decoder then says what is wrong.
    """
    try:
        return _COUNTS[fmt](data)
    except Exception:
        return 0, 0


def read_mesh(
    data: bytes,
    fmt: str,
    max_vertices: int,
    max_faces: int,
    up: str | None = None,
    file_vertices: bool = False,
    device_normals: bool = False,
) -> UploadedMesh:
    """The upload as an `UploadedMesh`, texture coordinates included when the file has them.

    The one mesh decoder of the service (every mesh route calls it); `service.meshio`
    reads the file. Counts are checked (413) from the file's headers before decoding, and
    again on the decoded mesh. up : the file's up axis (default the format's);
    file_vertices : rows at the file's own vertices in its order (values per file vertex)
    rather than split vertices (renders, bakes); device_normals : leave the smooth normals
    of a mesh without its own to the device (`normals` None, `normal_groups` set).
    """
    if not data:
        raise Problem(422, "mesh: empty upload", field="mesh")
    n_vertices, n_faces = mesh_counts(data, fmt)
    for count, limit, what in (
        (n_vertices, max_vertices, "vertices"),
        (n_faces, max_faces, "faces"),
    ):
        if count > limit:
            raise Problem(
                413,
                f"mesh: the file declares {count} {what} (instances included), more than "
                f"the limit of {limit}",
                field="mesh",
            )
    scene = meshio.read_mesh(data, fmt, max_vertices, max_faces, up)
    if np.abs(scene.points).max() > MAX_COORDINATE:
        raise Problem(
            422, f"mesh: vertex coordinates must be within +-{MAX_COORDINATE:g}", field="mesh"
        )
    every = np.arange(len(scene.points))
    if not scene.has_faces:
        return UploadedMesh(scene.points, None, None, None, scene, every)
    if file_vertices:
        faced = [o.vertex[o.triangles] for o in scene.objects if len(o.triangles)]
        faces = faced[0] if len(faced) == 1 else np.concatenate(faced)
        return UploadedMesh(scene.points, scene.point_normals(), faces, None, scene, every)
    groups = scene.normal_groups() if device_normals else None
    vertices, faces, normals, uvs, vertex = scene.render_mesh(normals=groups is None)
    return UploadedMesh(vertices, normals, faces, uvs, scene, vertex, groups)


def checked_mesh(mesh: UploadedMesh, device: str | None = None):
    """(vertices, faces, normals, uvs) checked as the kernels will (422 naming `mesh`).

    With `normal_groups` (`read_mesh(device_normals=True)`) and a device, the normals are
    made there (`warp_kernels.mesh.smooth_normals`) and returned as a Warp array of vec3.
    """
    if mesh.faces is None:
        raise Problem(422, "mesh: a point cloud has no surface; upload faces", field="mesh")
    try:
        checked = raycast.check_mesh(mesh.vertices, mesh.faces, mesh.normals, mesh.uvs)
    except ValueError as exc:
        raise Problem(422, f"mesh: {exc}", field="mesh") from exc
    vertices, faces, normals, uvs = checked
    if normals is None and mesh.normal_groups is not None and device is not None:
        normals = smooth_normals(vertices, faces, mesh.normal_groups, device=device)
    return vertices, faces, normals, uvs


def ray_mesh(mesh: UploadedMesh, device: str) -> raycast.RayMesh:
    """The upload checked (422 naming `mesh`) and on `device` as the render's `RayMesh`,
    its BVH not yet built (`RayMesh.build`, in the worker that renders it).

    Checked and uploaded once: the smooth normals of `normal_groups` are made on the device
    from the same uploaded vertices and faces the ray kernels then read, and the estimate
    reads the mesh's checked host arrays (`vertices_np`, `uvs_np`) and its device normals.
    """
    if mesh.faces is None:
        raise Problem(422, "mesh: a point cloud has no surface; upload faces", field="mesh")
    try:
        return raycast.RayMesh(
            mesh.vertices,
            mesh.faces,
            mesh.normals,
            mesh.uvs,
            device=device,
            normal_groups=mesh.normal_groups if mesh.normals is None else None,
            build=False,
        )
    except ValueError as exc:
        raise Problem(422, f"mesh: {exc}", field="mesh") from exc

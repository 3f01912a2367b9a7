"""Decoding of uploads: JSON bodies and parts, .npy arrays and meshes, into checked arrays.

Every byte a client sends is turned into Python values here, and nowhere else: JSON (a
body or a multipart part) into a validated schema, .npy parts into numeric arrays read by
`np.load` straight from their spooled files (no Python lists), meshes into an
`UploadedMesh` through one function, `read_mesh`. Meshes are parsed from memory with an
allowlisted `file_type` (never the client's file name). Failures are problem+json naming
the field: 415 for a media type or format, 422 for content, 413 for counts.
"""

from __future__ import annotations

import asyncio
import io
import json
import struct
from dataclasses import dataclass

import numpy as np
from fastapi import Request
from pydantic import BaseModel
from starlette.datastructures import UploadFile

from warp_kernels import raycast

from . import multipart
from .deps import state
from .geometry import vertex_normals
from .limits import check_count
from .problems import Problem
from .schemas import MAX_COORDINATE, PointsParams, PointsRequest

MESH_FORMATS = ("obj", "ply", "stl", "off", "glb")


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


def check_array(
    arr: np.ndarray, field: str, tail: tuple[int, ...], n: int | None, bound: float | None = None
) -> None:
    """Shape (n, *tail), finite values within +-bound (when given), else 422 naming `field`.

    Coordinates are bounded by the range renders use (`schemas.MAX_COORDINATE`): beyond it
    float32 kernels overflow (1e39 is finite in float64, not in float32).
    """
    if arr.ndim != 1 + len(tail) or arr.shape[1:] != tail:
        want = "(N, " + ", ".join(map(str, tail)) + ")"
        raise Problem(422, f"{field}: expected shape {want}, got {arr.shape}", field=field)
    if n is not None and arr.shape[0] != n:
        raise Problem(
            422, f"{field}: expected {n} rows to match points, got {arr.shape[0]}", field=field
        )
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise Problem(422, f"{field}: contains NaN or infinite values", field=field)
    if bound is not None and arr.size and np.abs(arr).max() > bound:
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
            return PointsParams(noise=req.noise, mode=req.mode), points, normals, footprint

        return await asyncio.to_thread(parse)
    if ctype.startswith("multipart/form-data"):
        form = await multipart.read_form(request, max_files=3, max_fields=4)
        try:
            raw = form.get("params")
            if raw is None:
                params = PointsParams()
            else:
                raw = await json_part(raw, "params", st.settings.max_json_bytes)
                params = await asyncio.to_thread(
                    lambda: validate(PointsParams, parse_json(raw, "params"), "params")
                )
            arrays = {}
            for name in ("points", "normals", "footprint"):
                part = form.get(name)
                if part is None:
                    continue
                if not isinstance(part, UploadFile):
                    raise Problem(422, f"{name}: expected an .npy file part", field=name)
                arrays[name] = await asyncio.to_thread(read_npy, part.file, name)
                if name == "points" and arrays[name].ndim:
                    check_count(arrays[name].shape[0], st.settings.max_points, "points", "points")
            if "points" not in arrays:
                raise Problem(422, "points: missing (an .npy file part)", field="points")
        finally:
            await form.close()
        return params, arrays["points"], arrays.get("normals"), arrays.get("footprint")
    raise Problem(
        415,
        f"content-type: use application/json or multipart/form-data, got {ctype or '(none)'!r}",
        field="content-type",
    )


# -- meshes ----------------------------------------------------------------------------------


def mesh_format(filename: str | None, override: str | None) -> str:
    """The mesh format: the `format` field, else the file extension; allowlisted (else 415)."""
    fmt = override
    if not fmt and filename and "." in filename:
        fmt = filename.rsplit(".", 1)[1]
    fmt = (fmt or "").lower().lstrip(".")
    if fmt not in MESH_FORMATS:
        raise Problem(
            415,
            f"format: unsupported mesh format {fmt or '(none)'!r}; use one of "
            f"{', '.join(MESH_FORMATS)}",
            field="format",
        )
    return fmt


async def mesh_upload(request: Request, model: type[BaseModel], allowed_outputs=None):
    """(params, mesh format, mesh bytes) from a multipart `mesh` + `params` request.

    The mesh format is the form's `format` field, else the file extension, allowlisted
    (415); `params` is `model` as JSON (defaults when left out). An output `format` inside
    params outside `allowed_outputs` is a 415 too, before validation.
    """
    ctype = request.headers.get("content-type", "")
    if not ctype.startswith("multipart/form-data"):
        raise Problem(
            415,
            f"content-type: use multipart/form-data, got {ctype or '(none)'!r}",
            field="content-type",
        )
    form = await multipart.read_form(request, max_files=2, max_fields=4)
    try:
        part = form.get("mesh")
        if not isinstance(part, UploadFile):
            raise Problem(422, "mesh: missing (a file part)", field="mesh")
        override = form.get("format")
        fmt = mesh_format(part.filename, override if isinstance(override, str) else None)
        raw = form.get("params")
        if raw is None:
            params = model()
        else:
            raw = await json_part(raw, "params", state(request).settings.max_json_bytes)

            def parse():  # off the event loop, like every parse
                data = parse_json(raw, "params")
                if allowed_outputs is not None:
                    check_format(data, allowed_outputs)
                return validate(model, data, "params")

            params = await asyncio.to_thread(parse)
        data = await part.read()
    finally:
        await form.close()
    return params, fmt, data


@dataclass
class UploadedMesh:
    """A parsed upload: vertices (V, 3) float64, normals (V, 3) or None (area-weighted, from
    the faces), faces (F, 3) int or None (a point cloud), uvs (V, 2) float64 or None."""

    vertices: np.ndarray
    normals: np.ndarray | None
    faces: np.ndarray | None
    uvs: np.ndarray | None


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
    """Vertices and faces of every mesh instance the scenes place (nodes that share a mesh,
    or share a parent placed many times, count once per placement)."""
    import pygltflib

    gltf = pygltflib.GLTF2.load_from_bytes(data)
    per_mesh = []
    for mesh in gltf.meshes:
        v = f = 0
        for prim in mesh.primitives:
            position = prim.attributes.POSITION
            count = gltf.accessors[position].count if position is not None else 0
            v += count
            if prim.mode in (None, 4):  # triangles
                f += (
                    gltf.accessors[prim.indices].count if prim.indices is not None else count
                ) // 3
        per_mesh.append((v, f))
    roots = [n for scene in gltf.scenes for n in scene.nodes] if gltf.scenes else []
    if not roots:
        roots = list(range(len(gltf.nodes)))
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


def mesh_counts(data: bytes, fmt: str) -> tuple[int, int]:
    """(vertices, faces) as the file's headers state them, instances included, read
    without decoding the mesh: what the limits are checked against before decoding.

    A header that cannot be read gives (0, 0); the decoder then says what is wrong.
    """
    try:
        return _COUNTS[fmt](data)
    except Exception:
        return 0, 0


def read_mesh(data: bytes, fmt: str, max_vertices: int, max_faces: int) -> UploadedMesh:
    """The upload as an `UploadedMesh`, texture coordinates included when the file has them.

    The one mesh decoder of the service (every mesh route calls it). Counts are checked
    (413) from the file's headers before decoding, and again on the decoded mesh.
    """
    import trimesh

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
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=fmt, process=False)
        if isinstance(loaded, trimesh.Scene):
            geoms = list(loaded.dump()) if loaded.geometry else []
            meshes = [g for g in geoms if isinstance(g, trimesh.Trimesh)]
            if meshes:
                loaded = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
            elif geoms:
                loaded = geoms[0]
            else:
                raise ValueError("no geometry in the file")
    except Problem:
        raise
    except Exception as exc:
        raise Problem(422, f"mesh: could not read the {fmt} file ({exc})", field="mesh") from exc
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise Problem(422, "mesh: the file holds no vertices", field="mesh")
    if len(vertices) > max_vertices:
        raise Problem(
            413,
            f"mesh: {len(vertices)} vertices, more than the limit of {max_vertices}",
            field="mesh",
        )
    if not np.all(np.isfinite(vertices)):
        raise Problem(422, "mesh: vertices contain NaN or infinite values", field="mesh")
    if np.abs(vertices).max() > MAX_COORDINATE:
        raise Problem(
            422, f"mesh: vertex coordinates must be within +-{MAX_COORDINATE:g}", field="mesh"
        )
    faces = None
    normals = None
    uvs = None
    if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
        faces = np.asarray(loaded.faces)
        if len(faces) > max_faces:
            raise Problem(
                413, f"mesh: {len(faces)} faces, more than the limit of {max_faces}", field="mesh"
            )
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise Problem(422, "mesh: face indices out of range", field="mesh")
        normals = vertex_normals(vertices, faces)
        visual = getattr(loaded, "visual", None)
        uv = getattr(visual, "uv", None) if getattr(visual, "kind", None) == "texture" else None
        if uv is not None and np.shape(uv) == (len(vertices), 2) and np.isfinite(uv).all():
            uvs = np.asarray(uv, dtype=np.float64)
    return UploadedMesh(vertices, normals, faces, uvs)


def checked_mesh(mesh: UploadedMesh):
    """(vertices, faces, normals, uvs) checked as the kernels will (422 naming `mesh`)."""
    if mesh.faces is None:
        raise Problem(422, "mesh: a point cloud has no surface; upload faces", field="mesh")
    try:
        return raycast.check_mesh(mesh.vertices, mesh.faces, mesh.normals, mesh.uvs)
    except ValueError as exc:
        raise Problem(422, f"mesh: {exc}", field="mesh") from exc

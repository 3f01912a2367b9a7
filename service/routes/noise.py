"""Noise values at points and at mesh vertices."""

from __future__ import annotations

import asyncio

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import Response
from starlette.datastructures import UploadFile

from .. import evaluate, formats, meshio
from ..problems import Problem
from ..schemas import MeshParams, PointsParams, PointsRequest, ValuesResponse
from ._common import (
    as_array,
    check_array,
    check_count,
    mesh_upload,
    parse_json,
    schema_ref,
    state,
    validate,
    values_response,
)

router = APIRouter(prefix="/v1/noise", tags=["noise"])

_VALUES = {
    200: {
        "description": "Values, one per point: JSON, or .npy (float32) when Accept asks.",
        "content": {
            "application/json": {"schema": schema_ref(ValuesResponse)},
            formats.NPY: {"schema": {"type": "string", "format": "binary"}},
        },
    }
}


def _multipart_schema(fields: dict) -> dict:
    return {
        "schema": {
            "type": "object",
            "properties": fields,
            "required": [k for k in fields if k in ("params", "points", "mesh")],
        }
    }


_POINTS_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": schema_ref(PointsRequest)},
            "multipart/form-data": _multipart_schema(
                {
                    "params": {"type": "string", "description": "PointsParams as JSON."},
                    "points": {"type": "string", "format": "binary", "description": ".npy"},
                    "normals": {"type": "string", "format": "binary", "description": ".npy"},
                    "footprint": {"type": "string", "format": "binary", "description": ".npy"},
                }
            ),
        },
    }
}

_MESH_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": _multipart_schema(
                {
                    "mesh": {
                        "type": "string",
                        "format": "binary",
                        "description": "OBJ, PLY, STL, OFF, GLB or glTF (embedded buffers).",
                    },
                    "params": {"type": "string", "description": "MeshParams as JSON."},
                    "format": {
                        "type": "string",
                        "enum": list(formats.MESH_FORMATS),
                        "description": "Overrides the file extension.",
                    },
                }
            )
        },
    }
}


def _counted(request: Request, endpoint: str, n: int) -> None:
    state(request).metrics.samples.labels(endpoint).inc(n)


async def _read_points(request: Request):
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
        form = await request.form(max_files=3, max_fields=4)
        try:
            raw = form.get("params")
            if raw is None:
                params = PointsParams()
            else:
                if isinstance(raw, UploadFile):
                    raw = await raw.read()
                params = validate(PointsParams, parse_json(raw, "params"), "params")
            arrays = {}
            for name in ("points", "normals", "footprint"):
                part = form.get(name)
                if part is None:
                    continue
                if not isinstance(part, UploadFile):
                    raise Problem(422, f"{name}: expected an .npy file part", field=name)
                arrays[name] = await asyncio.to_thread(formats.read_npy, part.file, name)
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


@router.post(
    "/points",
    operation_id="evaluate_points",
    summary="Noise at points",
    responses=_VALUES,
    openapi_extra=_POINTS_BODY,
)
async def evaluate_points(request: Request) -> Response:
    """Noise values at points (JSON, or multipart with .npy parts); exact core values."""
    st = state(request)
    params, points, normals, footprint = await _read_points(request)
    mode = params.mode
    dim = 2 if mode == "planar" else 3
    if points.shape == (0,):  # JSON [] : no points, no values
        points = points.reshape(0, dim)
    check_array(points, "points", (dim,), None)
    n = len(points)
    if normals is not None:
        check_array(normals, "normals", (3,), n)
    elif mode == "surface":
        raise Problem(422, "normals: required in surface mode", field="normals")
    if footprint is not None:
        check_array(footprint, "footprint", (dim, 2), n)
    noise = evaluate.build(
        params.noise,
        dim,
        max_octaves=st.settings.max_octaves,
        max_impulses=st.settings.max_impulses,
    )

    def work(cancel):
        return evaluate.evaluate(
            noise,
            n,
            evaluate.array_source(points, normals, footprint),
            mode,
            st.device,
            st.chunk,
            cancel,
        )

    values = await st.scheduler.submit(work)
    _counted(request, "points", n * params.noise.octaves)
    return await values_response(values, request.headers.get("accept"))


@router.post(
    "/mesh",
    operation_id="evaluate_mesh",
    summary="Noise at mesh vertices",
    responses={
        200: {
            "description": "Per-vertex values (JSON or .npy), or the mesh with values and "
            "grey colours (PLY property `noise`, GLB attribute `_NOISE`).",
            "content": {
                "application/json": {"schema": schema_ref(ValuesResponse)},
                formats.NPY: {"schema": {"type": "string", "format": "binary"}},
                formats.PLY: {"schema": {"type": "string", "format": "binary"}},
                formats.GLB: {"schema": {"type": "string", "format": "binary"}},
            },
            "headers": {meshio.CHANGES_HEADER: meshio.CHANGES_DOC},
        }
    },
    openapi_extra=_MESH_BODY,
)
async def evaluate_mesh(request: Request) -> Response:
    """Noise at a mesh's vertices (with their normals in surface mode), values or mesh back."""
    st = state(request)
    params, fmt, data = await mesh_upload(request, MeshParams)
    noise = evaluate.build(
        params.noise, 3, max_octaves=st.settings.max_octaves, max_impulses=st.settings.max_impulses
    )
    scene, vertices, normals, faces = await asyncio.to_thread(
        formats.load_mesh, data, fmt, st.settings.max_vertices, st.settings.max_faces, params.up
    )
    if params.mode == "surface" and normals is None:
        raise Problem(
            422,
            "mode: a point cloud has no normals; use solid mode",
            field="mode",
        )
    use_normals = normals if params.mode == "surface" else None
    n = len(vertices)
    footprint = None
    if params.footprint is not None:
        if faces is None:
            raise Problem(
                422, "footprint: a point cloud has no surface to filter over", field="footprint"
            )
        radius = (
            0.5 * formats.mean_edge_lengths(vertices, faces)
            if params.footprint == "edges"
            else np.full(n, float(params.footprint))
        )
        footprint = formats.surface_footprints(normals, radius)

    def work(cancel):
        return evaluate.evaluate(
            noise,
            n,
            evaluate.array_source(vertices, use_normals, footprint),
            params.mode,
            st.device,
            st.chunk,
            cancel,
        )

    values = await st.scheduler.submit(work)
    _counted(request, "mesh", n * params.noise.octaves)
    accept = request.headers.get("accept")
    if formats.wants(accept, formats.PLY) or formats.wants(accept, formats.GLB):
        sigma = _sigma(noise, params.mode, values)
        ply = formats.wants(accept, formats.PLY)
        encoder = formats.ply_bytes if ply else formats.glb_bytes
        body, written = await asyncio.to_thread(encoder, scene, values, sigma)
        headers = meshio.changes_header(scene, written)
        return Response(body, media_type=formats.PLY if ply else formats.GLB, headers=headers)
    response = await values_response(values, accept)
    response.headers.update(meshio.changes_header(scene))
    return response


def _sigma(noise, mode: str, values: np.ndarray) -> float:
    """The analytic standard deviation of the unfiltered noise (else the values' own)."""
    var = noise.variance(mode)
    if not var > 0:
        var = float(np.var(values)) or 1.0
    return float(np.sqrt(var))

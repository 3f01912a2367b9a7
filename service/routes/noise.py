"""Noise values at points and at mesh vertices."""

from __future__ import annotations

import asyncio

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import Response

from .. import budget, decoding, encoding, evaluate, geometry, meshio, noise_build, openapi
from ..deps import state
from ..problems import Problem
from ..schemas import MAX_COORDINATE, MeshParams

router = APIRouter(prefix="/v1/noise", tags=["noise"])


def _counted(request: Request, endpoint: str, n: int) -> None:
    state(request).metrics.samples.labels(endpoint).inc(n)


@router.post(
    "/points",
    operation_id="evaluate_points",
    summary="Noise at points",
    responses={
        200: {
            "description": "The output at each point: (N,) for scalar outputs, (N, k) for "
            "the gradient (k = 3 solid, 2 planar and surface); JSON (a list of lists for "
            "(N, k)), or .npy (float32) when Accept asks.",
            "content": openapi.values_content(),
        }
    },
    openapi_extra=openapi.points_body(),
)
async def evaluate_points(request: Request) -> Response:
    """Noise outputs at points (JSON, multipart with .npy parts, or one raw .npy of points)."""
    st = state(request)
    params, points, normals, footprint = await decoding.read_points(request)
    mode = params.mode
    dim = 2 if mode == "planar" else 3
    if points.shape == (0,):  # JSON [] : no points, no values
        points = points.reshape(0, dim)

    def check() -> int:  # passes over up to gigabytes of arrays: not on the event loop
        # a structured body's records in one pass when they pass (else field by field)
        each = not decoding.records_within(points, MAX_COORDINATE)
        decoding.check_array(points, "points", (dim,), None, MAX_COORDINATE, each)
        n = len(points)
        if normals is not None:
            decoding.check_array(normals, "normals", (3,), n, None, each)
        elif mode == "surface":
            raise Problem(422, "normals: required in surface mode", field="normals")
        if footprint is not None:
            decoding.check_array(footprint, "footprint", (dim, 2), n, MAX_COORDINATE, each)
        return n

    n = await asyncio.to_thread(check)
    noise = noise_build.build(
        params.noise,
        dim,
        max_octaves=st.settings.max_octaves,
        max_impulses=st.settings.max_impulses,
    )
    output = params.output
    noise_build.check_output(noise, output, mode, params.noise.type)

    def work(cancel):
        source = evaluate.array_source(points, normals, footprint)
        budget_s = st.settings.budget_s()
        chunk = budget.plan_chunks(
            noise,
            n,
            source,
            mode,
            st.device,
            st.chunk,
            budget_s,
            "points",
            "points",
            cancel,
            output=output,
        )
        return evaluate.evaluate(noise, n, source, mode, st.device, chunk, cancel, output)

    values = await st.scheduler.submit(work)
    encoding.check_finite(values, "points")
    _counted(request, "points", n * params.noise.octaves)
    return await encoding.values_response(values, request.headers.get("accept"))


@router.post(
    "/mesh",
    operation_id="evaluate_mesh",
    summary="Noise at mesh vertices",
    responses={
        200: {
            "description": "Per-vertex outputs (JSON or .npy: (V,), or (V, k) for the "
            "gradient), or the mesh with them and colours (PLY property `noise` for the "
            "value, else named after the output; GLB attribute `_NOISE`, else `_PHASE`, "
            "`_GRADIENT`, ...; the gradient as a world-space vector: see MeshParams).",
            "content": {
                **openapi.values_content(),
                **openapi.binary((encoding.PLY, encoding.GLB)),
            },
            "headers": {meshio.CHANGES_HEADER: meshio.CHANGES_DOC},
        }
    },
    openapi_extra=openapi.mesh_body(MeshParams),
)
async def evaluate_mesh(request: Request) -> Response:
    """Noise outputs at a mesh's vertices (their normals in surface mode), values or mesh back."""
    st = state(request)
    cfg = st.settings
    params, fmt, data = await decoding.mesh_upload(request, MeshParams)
    noise = noise_build.build(
        params.noise, 3, max_octaves=cfg.max_octaves, max_impulses=cfg.max_impulses
    )
    output = params.output
    noise_build.check_output(noise, output, params.mode, params.noise.type)
    mesh = await asyncio.to_thread(
        decoding.read_mesh, data, fmt, cfg.max_vertices, cfg.max_faces, params.up, True
    )  # one value per file vertex, in the file's order
    vertices, normals, faces = mesh.vertices, mesh.normals, mesh.faces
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

        def footprints():  # geometry of up to millions of faces: not on the event loop
            radius = (
                0.5 * geometry.mean_edge_lengths(vertices, faces)
                if params.footprint == "edges"
                else np.full(n, float(params.footprint))
            )
            return geometry.surface_footprints(normals, radius)

        footprint = await asyncio.to_thread(footprints)

    def work(cancel):
        source = evaluate.array_source(vertices, use_normals, footprint)
        chunk = budget.plan_chunks(
            noise,
            n,
            source,
            params.mode,
            st.device,
            st.chunk,
            cfg.budget_s(),
            "mesh",
            "vertices",
            cancel,
            output=output,
        )
        return evaluate.evaluate(noise, n, source, params.mode, st.device, chunk, cancel, output)

    values = await st.scheduler.submit(work)
    encoding.check_finite(values, "mesh")
    _counted(request, "mesh", n * params.noise.octaves)
    accept = request.headers.get("accept")
    writers = ((encoding.PLY, encoding.ply_bytes), (encoding.GLB, encoding.glb_bytes))
    for media_type, write in writers:
        if encoding.wants(accept, media_type):

            def encode(write=write):  # per-vertex arithmetic and the file: off the loop
                attr = values
                if values.ndim == 2 and params.mode == "surface":  # (t1, t2) -> world
                    attr = geometry.tangent_vectors(use_normals, values)
                colors = encoding.vertex_colors(attr, output, noise, params.mode)
                return write(mesh.scene, attr, colors, output)

            body, written = await asyncio.to_thread(encode)
            headers = meshio.changes_header(mesh.scene, written)
            return Response(body, media_type=media_type, headers=headers)
    response = await encoding.values_response(values, accept)
    response.headers.update(meshio.changes_header(mesh.scene))
    return response

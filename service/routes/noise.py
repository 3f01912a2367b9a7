"""Noise values at points and at mesh vertices."""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import Response

from service import meshio, openapi
from service.answers import encoding
from service.bodies import arrays, meshes
from service.bodies.points import ArrivingPoints, read_points
from service.deps import OwnerDep, Runtime, RuntimeDep
from service.jobs.runner import TIMINGS_HEADER, timings_header
from service.problems import Problem
from service.schemas import MAX_COORDINATE, MeshParams
from service.work import evaluate, geometry, noise_build

router = APIRouter(prefix="/v1/noise", tags=["noise"])


def _counted(st: Runtime, endpoint: str, n: int) -> None:
    st.metrics.samples.labels(endpoint).inc(n)


@router.post(
    "/points",
    operation_id="evaluate_points",
    summary="Noise at points",
    responses={
        200: {
            "description": "The output at each point: (N,) for scalar outputs, (N, k) for "
            "the gradient (k = 3 solid, 2 planar and surface); JSON (a list of lists for "
            "(N, k)), or .npy (float32) when Accept asks. `X-Gabortex-Timings`: JSON "
            "seconds per stage (upload, parse, check, evaluate, encode, request).",
            "content": openapi.values_content(),
            "headers": {TIMINGS_HEADER: {"schema": {"type": "string"}}},
        }
    },
    openapi_extra=openapi.points_body(),
)
async def evaluate_points(request: Request, st: RuntimeDep) -> Response:
    """Noise outputs at points (JSON, multipart with .npy parts, or one raw .npy of points)."""
    try:
        return await _points_answer(request, st)
    finally:  # the body's buffer is kept for the next request (`BodyBuffers`)
        st.body_buffers.give_back(request.scope)


async def _points_answer(request: Request, st: Runtime) -> Response:
    start = time.perf_counter()
    timings: dict[str, float] = {}  # upload and parse from read_points, then the route's
    params, points, normals, footprint = await read_points(
        request,
        max_points=st.settings.max_points,
        max_json_bytes=st.settings.max_json_bytes,
        timings=timings,
        part_points=st.settings.part_points,
        buffers=st.body_buffers,
    )
    t = time.perf_counter()
    mode = params.mode
    dim = 2 if mode == "planar" else 3
    arriving = points if isinstance(points, ArrivingPoints) else None
    if arriving is not None:  # the shapes now; each part's values as it comes
        points, normals, footprint = arriving.fields
        n = _checked_count(points, normals, footprint, mode=mode, dim=dim, values=False)
    else:
        if points.shape == (0,):  # JSON [] : no points, no values
            points = points.reshape(0, dim)
        # passes over up to gigabytes of arrays: not on the event loop
        n = await asyncio.to_thread(_checked_count, points, normals, footprint, mode=mode, dim=dim)
    noise = noise_build.build(
        params.noise,
        dim,
        max_octaves=st.settings.max_octaves,
        max_impulses=st.settings.max_impulses,
    )
    output = params.output
    noise_build.check_output(noise, output, mode, kind=params.noise.type)
    timings["check"] = time.perf_counter() - t  # the arrays' values and the noise

    def work(cancel):
        source = evaluate.array_source(points, normals, footprint)
        return st.evaluate(
            noise, n, source, mode=mode, output=output, cancel=cancel, field="points", what="points"
        )

    t = time.perf_counter()
    if arriving is None:
        values = await st.scheduler.submit(work)  # its wait for a worker included
    else:
        values = await _evaluate_arriving(st, arriving, noise, mode, output, timings)
    timings["evaluate"] = time.perf_counter() - t
    t = time.perf_counter()
    encoding.check_finite(values, "points")
    _counted(st, "points", n * params.noise.octaves)
    response = await encoding.values_response(values, request.headers.get("accept"))
    timings["encode"] = time.perf_counter() - t  # .npy: its header (the values go as views)
    timings["request"] = time.perf_counter() - start
    response.headers.update(timings_header(timings))
    return response


async def _evaluate_arriving(
    st: Runtime, arriving: ArrivingPoints, noise, mode: str, output: str, timings: dict
) -> np.ndarray:
    """The output at the points of a body still arriving, each part of `part_points`
    rows evaluated in the worker as soon as it is in, while the event loop reads the next.

    The first part is probed for the whole body's cost (`Runtime.plan` over the rows in:
    a 413 before the rest is read) and every part waits for that plan. Each part's values
    are tested in its worker before it is evaluated (422 naming the array; with a
    structured body, a part's records in one test). A failed part, a 413 or a body that
    stops (408, 400, the client gone) ends the reading and every part not yet evaluated.
    Sets `upload` in `timings`: the seconds until the body's last byte was in.
    """
    start = time.perf_counter()
    points, normals, footprint = arriving.fields  # views of the body's buffer, shapes checked
    n = arriving.n
    values = np.empty(evaluate.output_shape(n, output, mode), dtype=np.float32)
    stop_all = threading.Event()  # a part failed, or the body did: the rest stop
    planned: list[int] = []

    def part(a: int, b: int, cancel):
        stop = _Either(cancel, stop_all)  # a part running when another fails stops too
        if stop.is_set():
            raise evaluate.Cancelled()
        _checked_values(arriving.arr, points, normals, footprint, a, b)

        def fetch(i: int, j: int):
            return (
                points[a + i : a + j],
                None if normals is None else normals[a + i : a + j],
                None if footprint is None else footprint[a + i : a + j],
            )

        kw = {"mode": mode, "output": output, "cancel": stop, "field": "points", "what": "points"}
        if not planned:  # the first part: the plan for all n, drawn from its rows
            planned.append(st.plan(noise, n, fetch, rows=b - a, **kw))
        values[a:b] = st.evaluate(noise, b - a, fetch, chunk=planned[0], **kw)

    async def after(first: asyncio.Task | None, a: int, b: int):
        if first is not None:
            await first  # its plan (or its error) first
        await st.scheduler.submit(part, a, b)

    loop = asyncio.get_running_loop()
    failed = loop.create_future()  # the first part's error: it ends the reading at once

    def note_failure(task: asyncio.Task) -> None:
        if not failed.done() and not task.cancelled() and task.exception() is not None:
            failed.set_exception(task.exception())

    tasks: list[asyncio.Task] = []
    reading: asyncio.Task | None = None
    size = st.settings.part_points
    try:
        for a in range(0, n, size):
            b = min(n, a + size)
            reading = asyncio.ensure_future(arriving.arrive(b))
            await asyncio.wait({reading, failed}, return_when=asyncio.FIRST_COMPLETED)
            if failed.done():
                failed.result()  # raises the part's error (the reading is cancelled below)
            reading.result()  # the body's own error: 408, 400, the client gone
            task = asyncio.ensure_future(after(tasks[0] if tasks else None, a, b))
            task.add_done_callback(note_failure)
            tasks.append(task)
        timings["upload"] = time.perf_counter() - start
        for task in tasks:
            await task
    except BaseException:
        stop_all.set()
        for pending in [*tasks, reading]:
            if pending is not None:
                pending.cancel()
        await asyncio.gather(*tasks, *([reading] if reading else []), return_exceptions=True)
        raise
    finally:
        if failed.done():
            failed.exception()  # retrieved (it was raised, or a later part's is moot)
        else:
            failed.cancel()
    return values


class _Either:
    """A cancel flag set when either of two events is (`threading.Event.is_set`)."""

    def __init__(self, first: threading.Event, second: threading.Event):
        self._events = (first, second)

    def is_set(self) -> bool:
        return any(e.is_set() for e in self._events)


def _checked_count(points, normals, footprint, *, mode: str, dim: int, values: bool = True) -> int:
    """The count of points, once points (N, dim), normals and footprint are checked (422
    naming the array); normals are required in surface mode. values False: the shapes only
    (the values are tested part by part: `_checked_values`)."""
    # a structured body's records in one pass when they pass (else field by field)
    each = values and not arrays.records_within(points, MAX_COORDINATE)
    arrays.check_array(points, "points", (dim,), None, bound=MAX_COORDINATE, values=each)
    n = len(points)
    if normals is not None:
        arrays.check_array(normals, "normals", (3,), n, values=each)
    elif mode == "surface":
        raise Problem(422, "normals: required in surface mode", field="normals")
    if footprint is not None:
        arrays.check_array(footprint, "footprint", (dim, 2), n, bound=MAX_COORDINATE, values=each)
    return n


def _checked_values(arr, points, normals, footprint, a: int, b: int) -> None:
    """The values of rows [a, b) of a points body whose shapes are checked (422 naming the
    array): a structured body's records in one test when they pass it, else array by array."""
    if arrays.records_pass(arr[a:b], MAX_COORDINATE):
        return
    for name, field, bound in (
        ("points", points, MAX_COORDINATE),
        ("normals", normals, None),
        ("footprint", footprint, MAX_COORDINATE),
    ):
        if field is not None:
            arrays.check_array(field[a:b], name, field.shape[1:], None, bound=bound)


@router.post(
    "/mesh",
    operation_id="evaluate_mesh",
    summary="Noise at mesh vertices",
    responses={
        200: {
            "description": "Per-vertex outputs (JSON or .npy: (V,), or (V, k) for the "
            "gradient), or the mesh with them and colours (PLY property `noise` for the "
            "value, else named after the output; GLB attribute `_NOISE`, else `_PHASE`, "
            "`_GRADIENT`, ...; the gradient as a world-space vector: see MeshParams), or as USD "
            "(USDZ, or usda text): one UsdGeom Mesh per object over its file vertices (Points "
            "for a point cloud), st and normals face-varying, displayColor and the output as "
            "vertex primvars named as PLY's properties (`primvars:noise`, ...).",
            "content": {
                **openapi.values_content(),
                **openapi.binary((encoding.PLY, encoding.GLB, encoding.USDZ, encoding.USDA)),
            },
            "headers": {meshio.CHANGES_HEADER: meshio.CHANGES_DOC},
        }
    },
    openapi_extra=openapi.mesh_body(MeshParams),
)
async def evaluate_mesh(request: Request, st: RuntimeDep, owner: OwnerDep) -> Response:
    """Noise outputs at a mesh's vertices (their normals in surface mode), values or mesh back."""
    cfg = st.settings
    source = await meshes.mesh_request(request, st, owner, MeshParams)
    params, fmt = source.params, source.fmt
    data = await source.file(st.meshes, owner)
    noise = noise_build.build(
        params.noise, 3, max_octaves=cfg.max_octaves, max_impulses=cfg.max_impulses
    )
    output = params.output
    noise_build.check_output(noise, output, params.mode, kind=params.noise.type)
    mesh = await st.decoder.run(
        meshes.read_within,
        cfg,
        data,
        fmt,
        up=params.up,
        file_vertices=True,  # one value per file vertex, in the file's order
        request=request,
    )
    if params.mode == "surface" and mesh.normals is None:
        raise Problem(422, "mode: a point cloud has no normals; use solid mode", field="mode")
    encoding.check_usda_size(request.headers.get("accept"), mesh.scene)
    use_normals = mesh.normals if params.mode == "surface" else None
    n = len(mesh.vertices)
    footprint = None
    if params.footprint is not None:  # geometry of up to millions of faces: off the loop
        footprint = await asyncio.to_thread(_vertex_footprints, params, mesh)

    def work(cancel):
        source = evaluate.array_source(mesh.vertices, use_normals, footprint)
        return st.evaluate(
            noise,
            n,
            source,
            mode=params.mode,
            output=output,
            cancel=cancel,
            field="mesh",
            what="vertices",
        )

    values = await st.scheduler.submit(work)
    encoding.check_finite(values, "mesh")
    _counted(st, "mesh", n * params.noise.octaves)
    return await _vertex_answer(
        request.headers.get("accept"), mesh, values, params=params, noise=noise, normals=use_normals
    )


def _vertex_footprints(params: MeshParams, mesh: meshes.UploadedMesh) -> np.ndarray:
    """The footprint at each vertex that `params.footprint` asks for; 422 naming
    `footprint` for a point cloud, which has no surface to filter over."""
    if mesh.faces is None:
        raise Problem(
            422, "footprint: a point cloud has no surface to filter over", field="footprint"
        )
    radius = (
        0.5 * geometry.mean_edge_lengths(mesh.vertices, mesh.faces)
        if params.footprint == "edges"
        else np.full(len(mesh.vertices), float(params.footprint))
    )
    return geometry.surface_footprints(mesh.normals, radius)


async def _vertex_answer(
    accept: str | None, mesh: meshes.UploadedMesh, values, *, params: MeshParams, noise, normals
) -> Response:
    """The values as Accept asks: the mesh with them (PLY, GLB, USDZ, usda: per-vertex
    arithmetic and the file made off the event loop), else JSON or .npy; the mesh changes
    in a header."""
    output = params.output
    writers = (
        (encoding.PLY, encoding.ply_bytes),
        (encoding.GLB, encoding.glb_bytes),
        (encoding.USDZ, encoding.usdz_bytes),
        (encoding.USDA, encoding.usda_bytes),
    )
    for media_type, write in writers:
        if encoding.wants(accept, media_type):

            def encode(write=write):
                attr = values
                if values.ndim == 2 and params.mode == "surface":  # (t1, t2) -> world
                    attr = geometry.tangent_vectors(normals, values)
                colors = encoding.vertex_colors(attr, output, noise, params.mode)
                return write(mesh.scene, attr, colors, output)

            body, written = await asyncio.to_thread(encode)
            headers = meshio.changes_header(mesh.scene, written)
            return Response(body, media_type=media_type, headers=headers)
    response = await encoding.values_response(values, accept)
    response.headers.update(meshio.changes_header(mesh.scene))
    return response

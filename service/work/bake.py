"""Baked noise textures in a mesh's UV space, or the mesh back as a textured GLB: the
atlas of its objects, the cost estimate and the work a bake job runs."""

from __future__ import annotations

import json
import time

from fastapi.responses import Response

from service import meshio
from service.answers import encoding
from service.bodies import meshes
from service.deps import Runtime
from service.edge.limits import check_count
from service.jobs.runner import Outcome, run_or_start
from service.meshio import atlas
from service.problems import Problem
from service.schemas import BakeParams
from service.work import cost, evaluate, noise_build
from service.work.noise_build import check_gradient
from warp_kernels import bake as baking
from warp_kernels.args import ArgumentError

# where each object's UVs went in a several-object atlas: JSON [{object, offset, scale}]
ATLAS_HEADER = "X-Gabortex-Atlas"


async def bake_upload(
    *,
    params: BakeParams,
    fmt: str,
    data: bytes,
    out_format: str,
    st: Runtime,
    owner: str,
    request=None,
) -> Response:
    """The bake of an uploaded mesh: the answer now, or a job's 202.

    The mesh is decoded and checked, its faced objects laid out in one atlas, the noise
    work's cost estimated (413 above the limit), then `work` (each object baked, the atlas
    encoded as `out_format`) runs through `run_or_start`. request : the HTTP request,
    whose client's leaving stops the decoding.
    """
    cfg = st.settings
    noise = noise_build.build_for_mesh(
        params.noise, params.mode, max_octaves=cfg.max_octaves, max_impulses=cfg.max_impulses
    )
    strength = params.normal_map.strength if params.normal_map is not None else None
    if strength is not None:
        check_gradient(noise, params.mode, "normal_map")
    res = params.resolution
    texels = res * res
    check_count(texels, cfg.max_image_pixels, "resolution", "texels")
    t0 = time.perf_counter()

    def decode_mesh():
        mesh = meshes.read_within(cfg, data, fmt, up=params.up)
        return mesh, meshes.checked_mesh(mesh)

    mesh, (vertices, faces, normals, _) = await st.decoder.run(decode_mesh, request=request)
    scene = mesh.scene
    decode = time.perf_counter() - t0
    faced = [k for k, o in enumerate(scene.objects) if len(o.triangles)]
    atlas.grid_for(len(faced), res)  # an argument error naming mesh or resolution
    changes = []
    unwrapped = [scene.objects[k].name for k in faced if scene.objects[k].uvs is None]
    if unwrapped:
        changes.append("uvs generated (xatlas): " + ", ".join(unwrapped))
    if len(faced) > 1:
        g, _ = atlas.grid_for(len(faced), res)
        changes.append(f"uvs of {len(faced)} objects laid out in a {g} x {g} atlas")
    faces_limit = cfg.async_faces_for(st.device, "bake")
    as_job = (
        params.run_async
        or texels > cfg.async_texels
        or (faces_limit is not None and len(mesh.faces) > faces_limit)
    )
    as_job = await cost.becomes_job(  # long noise work: a job, as above
        st.scheduler,
        cfg,
        as_job,
        cost.check_bake,
        noise=noise if strength is None else cost.with_gradient(noise),
        mode=params.mode,
        vertices=vertices,
        faces=faces,
        normals=normals,
        resolution=res,
        device=st.device,
    )
    unwrap_timeout = cfg.job_timeout_s if as_job else cfg.request_timeout_s

    def bake_one(k: int, cell: int, should_stop) -> baking.BakeResult:
        obj = scene.objects[k]

        def stop_point() -> None:  # xatlas and the bake's stages stop here when cancelled
            if should_stop():
                raise evaluate.Cancelled()

        try:
            return baking.bake(
                obj.world_positions(),
                obj.triangles,
                cost.Stoppable(noise, should_stop, st.chunk),
                cell,
                params.mode,
                uvs=obj.uvs,
                vertex_normals=scene.split_normals(obj),
                padding=params.padding,
                filtered=noise.filter,
                device=st.device,
                unwrap_timeout=unwrap_timeout,
                checkpoint=stop_point,
                normal_strength=strength,
            )
        except TimeoutError as exc:
            raise Problem(503, f"mesh: {exc}; upload a mesh with UVs", kind="timeout") from exc
        except ArgumentError as exc:
            raise Problem(422, f"mesh: {obj.name}: {exc}", field="mesh") from exc

    def work(should_stop, progress) -> Outcome:
        progress(0, 1)
        result = atlas.bake_objects(
            faced, lambda k, cell: bake_one(k, cell, should_stop), res, should_stop
        )
        if should_stop():
            raise evaluate.Cancelled()
        stages = ("unwrap", "rasterize", "noise", "padding")
        stages += ("normal_map",) if strength is not None else ()
        t = {k: result.timings.get(k, 0.0) for k in stages}
        start = time.perf_counter()
        body = encoding.bake_bytes(
            result,
            scene,
            noise,
            mode=params.mode,
            fmt=out_format,
            bit_depth=params.bit_depth,
            which=params.map,
        )
        t["encode"] = time.perf_counter() - start
        return Outcome(body, encoding.BAKE_TYPES[out_format], t, headers)

    headers = meshio.changes_header(scene, changes)
    if len(faced) > 1:
        layout = atlas.layout([scene.objects[k].name for k in faced], res)
        headers[ATLAS_HEADER] = json.dumps(layout, separators=(",", ":"))
    timings = {"decode": decode}
    response = await run_or_start(st, owner, kind="bake", work=work, as_job=as_job, timings=timings)
    response.headers.update(headers)  # the 202 of a job too
    st.metrics.samples.labels("bake").inc(texels)
    return response

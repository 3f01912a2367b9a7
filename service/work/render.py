"""Renders of an uploaded mesh wearing filtered Gabor noise (`warp_kernels.render`):
the camera, the light, the cost estimate and the work a render job runs."""

from __future__ import annotations

import asyncio
import time

import numpy as np
from fastapi.responses import Response

from service import meshio
from service.answers import encoding
from service.bodies import meshes
from service.deps import Runtime
from service.edge.limits import check_count
from service.jobs.runner import Outcome, run_or_start
from service.problems import Problem
from service.schemas import CameraParams, LightParams, RenderParams
from service.work import cost, noise_build
from warp_kernels import render, shading
from warp_kernels.camera import THREE_QUARTER, Camera, bounding_box, frame_mesh


def make_camera(cam: CameraParams, vertices, up_axis: str = "+y") -> Camera:
    """The request's camera; without a position the mesh is framed from a three-quarter view
    about the mesh's `up_axis` (which is also the camera's up unless the request gives one).

    A degenerate camera raises ValueError("camera.<field>: ..."), a 422 naming the field.
    """
    turn = meshio.rotation_between_up("+y", up_axis)
    up = cam.up if "up" in cam.model_fields_set else (turn @ [0.0, 1.0, 0.0]).tolist()
    if cam.position is None:
        view = tuple(turn @ np.asarray(THREE_QUARTER))
        return frame_mesh(vertices, cam.width, cam.height, cam.fov_deg, view=view, up=up)
    look_at = cam.look_at
    if look_at is None:
        lo, hi = bounding_box(vertices)
        look_at = (0.5 * (lo + hi)).tolist()
    return Camera(cam.position, look_at, up, cam.fov_deg, cam.width, cam.height)


def make_light(light: LightParams, up_axis: str = "+y") -> shading.Light:
    """The request's light; its default direction (given for +y up) turns with the mesh."""
    direction = np.asarray(light.direction, dtype=np.float64)
    if "direction" not in light.model_fields_set:
        direction = meshio.rotation_between_up("+y", up_axis) @ direction
    return shading.Light(tuple(direction.tolist()), light.intensity, light.ambient)


async def decoded_mesh(source: meshes.MeshInput, st: Runtime, owner: str, request=None):
    """(UploadedMesh, RayMesh) of a render's mesh, decoded and checked in the decode pool.

    An upload's is made for this render: uploaded to the device once, its smooth normals
    made there, its BVH left to the worker. A stored mesh's is taken from this process's
    decoded meshes (`Runtime.decoded`, by id and up axis), else decoded from the stored
    file with its BVH built and kept there for the next render.
    """
    params = source.params
    key = (source.stored.id, params.up) if source.stored is not None else None
    held = st.decoded.get(key) if key is not None else None
    if held is not None:
        return held
    data = await source.file(st.meshes, owner)

    def decode_mesh():
        mesh = meshes.read_within(st.settings, data, source.fmt, up=params.up, device_normals=True)
        ray_mesh = meshes.ray_mesh(mesh, st.device)
        if key is not None:
            ray_mesh.build()
        return mesh, ray_mesh

    made = await st.decoder.run(decode_mesh, request=request)
    if key is not None:
        st.decoded.put(key, made)
    return made


async def render_upload(
    *,
    source: meshes.MeshInput,
    upload_s: float,
    st: Runtime,
    owner: str,
    request=None,
) -> Response:
    """The render of an uploaded or stored mesh: the answer now, or a job's 202.

    The mesh is decoded and checked (a stored one this process holds decoded is taken as
    it is, its BVH built), the camera and light made, the noise work's cost estimated
    (413 above the limit), then `work` (ray cast, noise, shade, encode) runs through
    `run_or_start`. upload_s : seconds the body's reading took (a timing stage); request :
    the HTTP request, whose client's leaving stops the decoding.
    """
    params: RenderParams = source.params
    cfg = st.settings
    noise = noise_build.build_for_mesh(
        params.noise, params.mode, max_octaves=cfg.max_octaves, max_impulses=cfg.max_impulses
    )
    if params.bump:
        noise_mode = render.NOISE_MODE[params.mode]
        noise_build.check_gradient(noise, noise_mode, "bump")
    cam = params.camera
    check_count(cam.width * cam.height, cfg.max_image_pixels, "camera.width", "pixels")
    samples = cam.width * cam.height * params.spp
    check_count(samples, cfg.max_render_samples, "spp", "samples (pixels x spp)")

    t0 = time.perf_counter()
    mesh, ray_mesh = await decoded_mesh(source, st, owner, request)
    decode = time.perf_counter() - t0
    built = ray_mesh.mesh is not None  # a stored mesh held decoded: no BVH to build
    vertices, normals, uvs = ray_mesh.vertices_np, ray_mesh.normals, ray_mesh.uvs_np
    if params.mode == "uv" and uvs is None:
        raise Problem(422, "mode: uv needs a mesh with texture coordinates", field="mode")
    up_axis = mesh.scene.up
    changes = meshio.changes_header(mesh.scene)
    camera = await asyncio.to_thread(make_camera, cam, vertices, up_axis)
    colormap = shading.Colormap(
        tuple((s.x, tuple(s.color)) for s in params.colormap.stops), params.colormap.scale
    )
    light = make_light(params.light, up_axis)
    tile = cfg.tile_for(st.device)

    def work(should_stop, progress) -> Outcome:
        result = render.render_mesh(
            ray_mesh,
            cost.Stoppable(noise, should_stop, st.chunk),
            camera=camera,
            mode=params.mode,
            spp=params.spp,
            colormap=colormap,
            light=light,
            background=tuple(params.background),
            filtered=noise.filter,
            progress=progress,
            tile_pixels=tile,
            bump=params.bump,
        )
        t = {k: result.timings[k] for k in ("ray_cast", "noise", "shade")}
        t["bvh_build"] = 0.0 if built else ray_mesh.build_seconds
        start = time.perf_counter()
        body = encoding.render_bytes(result, params.format, params.quality)
        t["encode"] = time.perf_counter() - start
        return Outcome(body, encoding.RENDER_TYPES[params.format], t, changes)

    # a job when asked for, when its size is long work on this device (on CUDA no face
    # count is), or when the cost probe estimates long noise work; else answered at once
    faces_limit = cfg.async_faces_for(st.device)
    as_job = (
        params.run_async
        or samples > cfg.async_samples_for(st.device)
        or (faces_limit is not None and len(ray_mesh.faces_np) > faces_limit)
    )
    pixels = cam.width * cam.height
    rows = pixels if tile is None else max(cam.width, tile // cam.width * cam.width)
    tiles = -(-pixels // rows) * params.spp  # render_mesh's whole-row tiles, per sample
    t_estimate = time.perf_counter()
    as_job = await cost.becomes_job(
        st.scheduler,
        cfg,
        as_job,
        cost.check_render,
        noise=cost.with_gradient(noise) if params.bump else noise,
        mode=params.mode,
        vertices=vertices,
        normals=normals,
        uvs=uvs,
        camera=camera,
        samples=samples,
        field="spp" if params.spp > 1 else "camera.width",
        device=st.device,
    )
    if as_job and source.stored is None:
        # a job may wait in the queue: its mesh waits on the host, not in device memory
        # (a stored mesh's stays: other renders share it)
        normals = None
        ray_mesh.park()
    before = {
        "upload": upload_s,  # the body read and its multipart parsed
        "decode": decode,
        "estimate": time.perf_counter() - t_estimate,  # the cost probe
    }
    response = await run_or_start(
        st,
        owner,
        kind="render",
        work=work,
        as_job=as_job,
        timings=before,
        tiles=tiles,
        headers=changes,
    )
    st.metrics.samples.labels("render").inc(samples)
    return response

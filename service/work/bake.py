"""Baked noise textures in a mesh's UV space, or the mesh back as a textured GLB: the
atlas of its objects, the cost estimate and the work a bake job runs."""

from __future__ import annotations

import time

from fastapi.responses import Response

from service import meshio
from service.answers import encoding
from service.answers import material as pbr
from service.answers.headers import header_json
from service.bodies import meshes
from service.deps import Runtime
from service.edge.limits import check_count
from service.jobs.runner import Outcome, run_or_start
from service.meshio import atlas, udim, usd
from service.problems import Problem
from service.schemas import BakeParams
from service.work import cost, evaluate, noise_build
from service.work.noise_build import check_gradient
from warp_kernels import bake as baking
from warp_kernels.args import ArgumentError
from warp_kernels.noise import ForwardingNoise

# where each object's UVs went in a several-object atlas: JSON [{object, offset, scale}]
ATLAS_HEADER = "X-Gabortex-Atlas"


GLB_OPTIONS = ("material", "texture_transform", "compress")


def check_glb_options(params: BakeParams, out_format: str) -> None:
    """The glTF-only options need a GLB answer (format glb or Accept model/gltf-binary)."""
    if out_format == "glb":
        return
    for name in GLB_OPTIONS:
        if getattr(params, name) is not None:
            raise Problem(
                422,
                f'{name}: a glTF option; needs "format": "glb" (or Accept: model/gltf-binary)',
                field=name,
            )


def channel_noises(params: BakeParams, cfg) -> dict[str, tuple[object, str]]:
    """The material channels' own noises, built (a bad one a 422 naming its channel's
    field, `material.roughness.noise.octaves`), one per distinct noise: {key: (noise,
    field)}."""
    out = {}
    channels = params.material.channels() if params.material is not None else {}
    for name, ramp in channels.items():
        key = pbr.noise_key(ramp.noise)
        if not key or key in out:
            continue
        field = f"material.{name}.noise"
        try:
            built = noise_build.build_for_mesh(
                ramp.noise, params.mode, max_octaves=cfg.max_octaves,
                max_impulses=cfg.max_impulses,
            )  # fmt: skip
        except Problem as exc:  # its field noise.X: the channel's noise.X
            sub = (exc.field or "noise").removeprefix("noise")
            raise Problem(exc.status, f"{field}.{exc.detail}", field=field + sub) from exc
        out[key] = (built, field)
    return out


class together(ForwardingNoise):  # noqa: N801 (reads as the function it stands for)
    """`noise` for the probe of a bake that also bakes `others` (material channels' own
    noises) over the same texels: each probed evaluation evaluates every one of them."""

    def __init__(self, noise, others: dict):
        super().__init__(noise)
        self.filter = noise.filter
        self.others = [n for n, _ in others.values()]

    def evaluate(
        self, points, normals=None, footprint=None, mode="solid", device=None, output="value"
    ):
        kw = {"mode": mode, "device": device}
        for other in self.others:
            other.evaluate(points, normals, footprint, output="value", **kw)
        return self.noise.evaluate(points, normals, footprint, output=output, **kw)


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
    check_count(res * res, cfg.max_image_pixels, "resolution", "texels")
    if out_format == "glb" and (params.mipmaps or params.udim):
        field = "udim" if params.udim else "mipmaps"
        detail = "glTF has no UDIM tiles" if params.udim else "a GLB's texture holds one level"
        raise Problem(422, f"{field}: {detail}; use png, exr or tiff", field=field)
    if out_format == "usdz" and (params.mipmaps or params.udim):
        field = "udim" if params.udim else "mipmaps"
        detail = "a USDZ bake holds one texture of one level (no UDIM tiles, no MIP chain)"
        raise Problem(422, f"{field}: {detail}; use png, exr or tiff", field=field)
    check_glb_options(params, out_format)
    others = channel_noises(params, cfg)  # {noise key: (built noise, field)}
    resolutions = [r for r, _ in encoding.mip_sizes(res, res, params.mipmaps)]
    texels = sum(r * r for r in resolutions)
    check_count(texels, cfg.max_image_pixels, "mipmaps", "texels, every level")
    t0 = time.perf_counter()

    def decode_mesh():
        mesh = meshes.read_within(cfg, data, fmt, up=params.up)
        return mesh, meshes.checked_mesh(mesh)

    mesh, (vertices, faces, normals, _) = await st.decoder.run(decode_mesh, request=request)
    scene = mesh.scene
    decode = time.perf_counter() - t0
    faced = [k for k, o in enumerate(scene.objects) if len(o.triangles)]
    changes = []
    tiles: list[udim.Tile] = []
    if params.udim:
        tiles = udim.split(scene, faced)  # argument errors naming udim or uv
        texels *= len(tiles)
        changes.append("uvs as UDIM tiles: " + ", ".join(str(t.udim) for t in tiles))
    else:
        grid, _ = atlas.grid_for(len(faced), res)  # an argument error naming mesh or resolution
        unwrapped = [scene.objects[k].name for k in faced if scene.objects[k].uvs is None]
        if unwrapped:
            changes.append("uvs generated (xatlas): " + ", ".join(unwrapped))
        if len(faced) > 1:
            changes.append(f"uvs of {len(faced)} objects laid out in a {grid} x {grid} atlas")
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
        noise=together(noise if strength is None else cost.with_gradient(noise), others),
        mode=params.mode,
        vertices=vertices,
        faces=faces,
        normals=normals,
        resolution=res,
        device=st.device,
        texels=texels,
    )
    unwrap_timeout = cfg.job_timeout_s if as_job else cfg.request_timeout_s

    firsts: dict[int, baking.BakeResult] = {}  # each object's level-0 bake

    def bake_geometry(name, positions, triangles, uvs, normals, r, should_stop, of=None):
        this = noise if of is None else of  # `of`: a material channel's own noise

        def stop_point() -> None:  # xatlas and the bake's stages stop here when cancelled
            if should_stop():
                raise evaluate.Cancelled()

        try:
            return baking.bake(
                positions,
                triangles,
                cost.Stoppable(this, should_stop, st.chunk),
                r,
                params.mode,
                uvs=uvs,
                vertex_normals=normals,
                padding=params.padding,
                filtered=this.filter,
                device=st.device,
                unwrap_timeout=unwrap_timeout,
                checkpoint=stop_point,
                normal_strength=strength if of is None else None,
            )
        except TimeoutError as exc:
            raise Problem(503, f"mesh: {exc}; upload a mesh with UVs", kind="timeout") from exc
        except ArgumentError as exc:
            raise Problem(422, f"mesh: {name}: {exc}", field="mesh") from exc

    def bake_one(k: int, cell: int, should_stop) -> baking.BakeResult:
        obj = scene.objects[k]
        first = firsts.get(k)
        if first is None:
            result = bake_geometry(
                obj.name, obj.world_positions(), obj.triangles, obj.uvs,
                scene.split_normals(obj), cell, should_stop,
            )  # fmt: skip
            firsts[k] = result
            return result
        # coarser levels bake the level-0 mesh over its UVs (xatlas' when it unwrapped)
        return bake_geometry(
            obj.name, first.vertices, first.faces, first.uvs, first.vertex_normals, cell,
            should_stop,
        )  # fmt: skip

    def other_atlases(should_stop, step) -> dict[str, tuple[atlas.Atlas, object]]:
        """Each channel's own noise baked over the level-0 mesh and UVs of every object,
        so that every texture of the material shares the first bake's atlas."""
        out = {}
        for key, (other, _) in others.items():

            def bake_other(k, cell, other=other):
                first = firsts[k]
                return bake_geometry(
                    scene.objects[k].name, first.vertices, first.faces, first.uvs,
                    first.vertex_normals, cell, should_stop, of=other,
                )  # fmt: skip

            out[key] = (atlas.bake_objects(faced, bake_other, res, should_stop), other)
            step()
        return out

    def atlas_levels(should_stop, step) -> list[atlas.Atlas]:
        levels = []
        for level, r in enumerate(resolutions):
            if level and grid > r:  # a texel less than an object: average the level above
                levels.append(atlas.averaged(levels[-1], r))
            else:
                levels.append(
                    atlas.bake_objects(
                        faced, lambda k, cell: bake_one(k, cell, should_stop), r, should_stop
                    )
                )
            step()
        return levels

    def tile_levels(should_stop, step) -> dict[int, list[baking.BakeResult]]:
        out = {}
        for tile in tiles:
            out[tile.udim] = []
            for r in resolutions:
                out[tile.udim].append(
                    bake_geometry(
                        f"UDIM {tile.udim}",
                        tile.positions,
                        tile.triangles,
                        tile.uvs,
                        tile.normals,
                        r,
                        should_stop,
                    )  # fmt: skip
                )
                step()
        return out

    def work(should_stop, progress) -> Outcome:
        steps = len(resolutions) * (len(tiles) if tiles else 1) + len(others)
        done = [0]
        progress(0, steps)

        def step() -> None:
            if should_stop():
                raise evaluate.Cancelled()
            done[0] += 1
            progress(done[0], steps)

        if tiles:
            by_tile = tile_levels(should_stop, step)
            baked = [level for levels in by_tile.values() for level in levels]
        else:
            levels = atlas_levels(should_stop, step)
            channels = other_atlases(should_stop, step)
            baked = levels + [a for a, _ in channels.values()]
        stages = ("unwrap", "rasterize", "noise", "padding")
        stages += ("normal_map",) if strength is not None else ()
        t = {k: sum(b.timings.get(k, 0.0) for b in baked) for k in stages}
        start = time.perf_counter()
        media_type = encoding.BAKE_TYPES[out_format]
        if tiles:
            about = {"noise": params.noise.model_dump(mode="json", exclude_unset=True),
                     "changes": scene.changes + changes}  # fmt: skip
            body, media_type = encoding.udim_bytes(
                by_tile, noise, params.mode, out_format, params.bit_depth,
                normal=strength is not None, about=about,
            )  # fmt: skip
        elif params.mipmaps:
            body, media_type = encoding.bake_levels_bytes(
                levels, noise, params.mode, out_format, params.bit_depth, params.map
            )
        else:
            body = encoding.bake_bytes(
                levels[0],
                scene,
                noise,
                mode=params.mode,
                fmt=out_format,
                bit_depth=params.bit_depth,
                which=params.map,
                changes=changes,
                material=None if params.material is None else (params.material, channels),
                texture_transform=(
                    None if params.texture_transform is None else params.texture_transform.gltf()
                ),
                draco=params.compress == "draco",
            )
        t["encode"] = time.perf_counter() - start
        return Outcome(body, media_type, t, headers)

    if out_format == "usdz":
        changes += usd.changes(scene)
    headers = meshio.changes_header(scene, changes)
    if len(faced) > 1 and not tiles:
        layout = atlas.layout([scene.objects[k].name for k in faced], res)
        headers[ATLAS_HEADER] = header_json(layout)
    timings = {"decode": decode}
    response = await run_or_start(
        st, owner, kind="bake", work=work, as_job=as_job, timings=timings, headers=headers
    )
    st.metrics.samples.labels("bake").inc(texels)
    return response

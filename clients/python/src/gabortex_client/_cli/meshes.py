"""`gabortex render` and `gabortex bake`: a mesh wearing the noise, as an image or as a
texture in its UV space; both may run as jobs, followed with a progress bar."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from .._client import Client
from .._exceptions import GabortexError
from .._models import Camera, Content, ImageFormat, Job, RenderFormat
from .files import STORED, check_mesh, ext_of, image_format, saved
from .options import (
    MESH_HELP,
    AddCommand,
    Args,
    UsageError,
    colormap_arg,
    floats,
    job_options,
    json_arg,
    mesh_up,
    noise_from,
    picked,
    size_arg,
)
from .progress import ProgressBar

Submit = Callable[..., "Content | Job"]


def register(command: AddCommand) -> None:
    p = command(
        "mesh",
        "meshes the service keeps: store one (then name it stored:ID), list, show, delete",
        noise=False,
    )
    p.add_argument("action", choices=("store", "list", "show", "delete"))
    p.add_argument("target", nargs="?", help="store: the mesh file; show, delete: its id")
    p.add_argument("--ttl", type=float, help="store: seconds it lives after each use")
    p.set_defaults(run=mesh)

    p = command("render", "an image of a mesh wearing the noise")
    p.add_argument("mesh", help=MESH_HELP)
    mesh_up(p)
    p.add_argument("-o", "--output", required=True, help=".png, .jpg, .exr or .tiff")
    p.add_argument("--mode", choices=("surface", "solid", "uv"))
    p.add_argument("--size", type=size_arg, metavar="WxH", help="image size (default 512x512)")
    p.add_argument("--position", type=floats(3), metavar="X,Y,Z", help="eye (default: framed)")
    p.add_argument("--look-at", type=floats(3), metavar="X,Y,Z")
    p.add_argument("--up", type=floats(3), metavar="X,Y,Z")
    p.add_argument("--fov", type=float, help="vertical field of view, degrees")
    p.add_argument("--spp", type=int, help="samples per pixel")
    p.add_argument("--colormap", type=colormap_arg, metavar="X:R,G,B;...|JSON")
    p.add_argument("--colormap-scale", type=float, help="stops x in units of this many sigma")
    p.add_argument("--light", type=floats(3), metavar="X,Y,Z", help="towards the light")
    p.add_argument("--intensity", type=float)
    p.add_argument("--ambient", type=float)
    p.add_argument("--background", type=floats(3), metavar="R,G,B")
    p.add_argument("--quality", type=int, help="JPEG quality")
    p.add_argument(
        "--bump", type=float, metavar="S", help="bump-map the shading: height S x noise value"
    )
    job_options(p)
    p.set_defaults(run=render)

    p = command("bake", "a texture in a mesh's UV space, or the mesh as GLB or USDZ wearing it")
    p.add_argument("mesh", help=MESH_HELP)
    mesh_up(p)
    p.add_argument("-o", "--output", required=True, help=".png, .exr, .tiff, .glb or .usdz")
    p.add_argument("--mode", choices=("solid", "surface"))
    p.add_argument("--resolution", type=int)
    p.add_argument("--padding", type=int, help="texels of dilation across UV seams")
    p.add_argument("--bit-depth", type=int, choices=(8, 16))
    p.add_argument(
        "--normal-map",
        type=float,
        metavar="S",
        help="also bake a tangent-space normal map of height S x noise value (GLB: its "
        "normalTexture)",
    )
    p.add_argument(
        "--map",
        choices=("noise", "normal"),
        help="the map a .png/.exr/.tiff holds (normal needs --normal-map)",
    )
    p.add_argument(
        "--mipmaps",
        action="store_true",
        default=None,
        help="the MIP chain: one .exr/.tif, or PNG levels unpacked into a folder named by -o",
    )
    p.add_argument(
        "--udim",
        action="store_true",
        default=None,
        help="one texture per UDIM tile, unpacked into the folder named by -o "
        "(bake.<UDIM>.<ext>, bake.json)",
    )
    p.add_argument(
        "--material",
        type=json_arg,
        metavar="JSON|@FILE",
        help=".glb: the PBR material's channels as ramps of the noise (base_color, "
        "roughness, metallic, occlusion), JSON inline or @file",
    )
    p.add_argument(
        "--texture-transform",
        type=json_arg,
        metavar="JSON|@FILE",
        help=".glb: KHR_texture_transform, e.g. '{\"scale\": [20, 20]}'",
    )
    p.add_argument(
        "--tile",
        type=floats(2),
        metavar="SU,SV",
        help=".glb: repeat the textures SU x SV times (a texture transform's scale)",
    )
    p.add_argument("--compress", choices=("draco",), help=".glb: Draco-compressed meshes")
    job_options(p)
    p.set_defaults(run=bake)


def _follow(gt: Client, args: Args, label: str, submit: Submit) -> dict[str, Any]:
    """Submit a render or bake (`submit` takes as_job and wait) without waiting; follow a
    job with a bar (cancel on ^C); write the result to -o."""
    result = submit(as_job=args.as_job or None, wait=False)
    out: dict[str, Any] = {}
    if isinstance(result, Job):
        job = result
        if args.no_wait:
            return {"job": job.id, "state": job.state}
        bar = ProgressBar(label, enabled=not args.quiet)
        try:
            result = gt.wait(job, progress=bar)
        except KeyboardInterrupt:
            try:
                gt.cancel_job(job)
            except GabortexError:
                pass
            raise
        finally:
            bar.close()
        out["job"] = job.id
    return {**out, **saved(args.output, result)}


def _camera(args: Args) -> Camera | None:
    w, h = args.size or (None, None)
    cam = Camera(
        position=args.position,
        look_at=args.look_at,
        up=args.up,
        fov_deg=args.fov,
        width=w,
        height=h,
    )
    return cam if cam.to_dict() else None


def mesh(gt: Client, args: Args) -> dict[str, Any]:
    if args.action == "list":
        return {"meshes": [m.raw for m in gt.stored_meshes()]}
    if args.target is None:
        what = "the mesh file" if args.action == "store" else "the stored mesh's id"
        raise UsageError(f"mesh {args.action}: needs {what}")
    if args.action == "store":
        return gt.store_mesh(check_mesh(args.target), ttl_s=args.ttl).raw
    mesh_id = args.target.removeprefix(STORED)
    if args.action == "show":
        return gt.stored_mesh(mesh_id).raw
    gt.delete_mesh(mesh_id)
    return {"mesh": mesh_id, "deleted": True}


def render(gt: Client, args: Args) -> dict[str, Any]:
    fmt = image_format(args.output, RenderFormat)
    colormap = args.colormap
    if isinstance(colormap, list):
        colormap = {"stops": colormap}
    if args.colormap_scale is not None:
        colormap = {**(colormap or {}), "scale": args.colormap_scale}
    light = {
        k: v
        for k, v in (
            ("direction", args.light),
            ("intensity", args.intensity),
            ("ambient", args.ambient),
        )
        if v is not None
    } or None
    submit = functools.partial(
        gt.render,
        check_mesh(args.mesh, gt),
        noise_from(args),
        camera=_camera(args),
        colormap=colormap,
        light=light,
        format=fmt,
        up=args.mesh_up,
        **picked(args, "mode", "spp", "background", "quality", "bump"),
    )
    return _follow(gt, args, "render", submit)


def bake(gt: Client, args: Args) -> dict[str, Any]:
    accept = {".glb": "glb", ".usdz": "usdz", ".usda": "usda"}.get(ext_of(args.output))
    fmt = None if accept else image_format(args.output, ImageFormat)
    transform = args.texture_transform
    if args.tile is not None:
        transform = {**(transform or {}), "scale": list(args.tile)}
    submit = functools.partial(
        gt.bake,
        check_mesh(args.mesh, gt),
        noise_from(args),
        format=fmt,
        up=args.mesh_up,
        accept=accept,
        texture_transform=transform,
        **picked(
            args,
            "mode",
            "resolution",
            "padding",
            "bit_depth",
            "normal_map",
            "map",
            "mipmaps",
            "udim",
            "material",
            "compress",
        ),
    )
    return _follow(gt, args, "bake", submit)

"""`gabortex texture` and `gabortex spectrum`: planar noise images and the analytic
power spectrum."""

from __future__ import annotations

import json
from typing import Any, cast

import numpy as np

from .._client import Client
from .._models import ImageFormat
from .files import ext_of, image_format, saved, write_bytes
from .options import AddCommand, Args, UsageError, floats, noise_from, noise_output, size_arg


def register(command: AddCommand) -> None:
    p = command("texture", "a planar noise image (PNG, EXR, TIFF)")
    p.add_argument("-o", "--output", required=True, help="image file; the extension decides")
    p.add_argument("--size", type=size_arg, metavar="WxH", help="pixels (default 256x256)")
    p.add_argument("--extent", type=floats(4), metavar="U0,V0,U1,V1")
    p.add_argument("--tileable", action="store_true")
    p.add_argument(
        "--mipmaps",
        action="store_true",
        help="the MIP chain: one .exr/.tif, or PNG levels unpacked into a folder named by -o",
    )
    p.add_argument("--bit-depth", type=int, choices=(8, 16))
    noise_output(p, ("normal",))
    p.add_argument("--strength", type=float, help="normal maps: the height scale s of s * value")
    p.add_argument(
        "--frames",
        type=int,
        help="an animation over one loop (a noise with speed or drift): frames unpacked into "
        "a folder named by -o, one flipbook image with --flipbook, or a looping preview "
        "with -o NAME.webp or NAME.apng",
    )
    p.add_argument("--flipbook", action="store_true", help="frames as one atlas image")
    p.set_defaults(run=texture)

    p = command("spectrum", "the analytic power spectrum and variance")
    p.add_argument("-o", "--output", help=".png (log image), .npy (power grid) or .json")
    p.add_argument("--mode", choices=("planar", "solid"))
    p.add_argument("--size", type=int, help="grid points per side")
    p.add_argument("--max-frequency", type=float)
    p.add_argument("--dynamic-range", type=float, help="PNG decades shown")
    p.set_defaults(run=spectrum)


PREVIEWS = {".webp": "webp", ".apng": "apng"}


def texture(gt: Client, args: Args) -> dict[str, Any]:
    preview = PREVIEWS.get(ext_of(args.output))
    if preview and not args.frames:
        raise UsageError(f"-o {args.output}: a {preview} preview needs --frames")
    fmt = "png" if preview else image_format(args.output, ImageFormat)
    animation = preview or ("flipbook" if args.flipbook else None)
    w, h = args.size or (None, None)
    img = gt.texture(
        noise_from(args),
        width=w,
        height=h,
        extent=args.extent,
        tileable=args.tileable or None,
        mipmaps=args.mipmaps or None,
        format=fmt,
        bit_depth=args.bit_depth,
        output=args.noise_output,
        strength=args.strength,
        frames=args.frames,
        animation=animation,
    )
    return saved(args.output, img)


def spectrum(gt: Client, args: Args) -> dict[str, Any]:
    ext = ext_of(args.output) if args.output else None
    if ext not in (None, ".png", ".npy", ".json"):
        raise UsageError(f"-o {args.output}: use .png, .npy or .json")
    result = gt.spectrum(
        noise_from(args),
        mode=args.mode,
        size=args.size,
        max_frequency=args.max_frequency,
        format="png" if ext == ".png" else None,
        dynamic_range=args.dynamic_range,
    )
    out: dict[str, Any] = {
        "variance": result.variance,
        "variance_truncated": result.variance_truncated,
    }
    # the service answers as asked: the PNG's bytes, else the grid
    image = cast(bytes, result.image)
    frequencies, power = cast(np.ndarray, result.frequencies), cast(np.ndarray, result.power)
    if ext == ".png":
        write_bytes(args.output, image)
    elif ext == ".npy":
        np.save(args.output, power)
    elif ext == ".json":
        with open(args.output, "w") as f:
            json.dump({"frequencies": frequencies.tolist(), "power": power.tolist(), **out}, f)
    if args.output:
        out["output"] = args.output
    else:
        peak = np.unravel_index(np.argmax(power), power.shape)
        out["peak"] = [float(frequencies[peak[1]]), float(frequencies[peak[0]])]
    return out

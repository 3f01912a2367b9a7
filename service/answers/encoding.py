"""Encoding of answers: values as JSON or .npy, meshes as PLY or GLB, images through
OpenImageIO.

Every byte the service sends back (problem+json aside) is made here. Arrays leave as .npy
without Python lists: the .npy header plus views of the raw buffer. Each mesh format has
one writer (`ply_bytes`, `glb_bytes`, `textured_glb_bytes`), each `service.meshio`'s writer
of a read `Scene` (objects, names, transforms and polygons go back out). OpenImageIO's Python API
writes files, so images go through a temp file. Grey images share one documented map,
clamp(1/2 + x / (6 sigma), 0, 1), sigma the noise's analytic standard deviation; the other
outputs have theirs (`output_grey`), and gradients become normal maps (`normal_map`).
"""

from __future__ import annotations

import asyncio
import io
import json
import math
import os
import tempfile

import numpy as np
from fastapi.responses import Response, StreamingResponse

from service import meshio
from service.answers.png import png_bytes
from service.problems import Problem
from service.schemas import BAKE_FORMATS, IMAGE_FORMATS, RENDER_FORMATS

NPY = "application/x-npy"
PLY = "application/x-ply"
GLB = "model/gltf-binary"
# the media type of each output format the schemas name
MEDIA_TYPES = {
    "png": "image/png",
    "jpeg": "image/jpeg",
    "exr": "image/x-exr",
    "tiff": "image/tiff",
    "glb": GLB,
}
IMAGE_TYPES = {f: MEDIA_TYPES[f] for f in IMAGE_FORMATS}
RENDER_TYPES = {f: MEDIA_TYPES[f] for f in RENDER_FORMATS}
BAKE_TYPES = {f: MEDIA_TYPES[f] for f in BAKE_FORMATS}
EXR_RENDER_CHANNELS = ["R", "G", "B", "A", "noise", "Z", "N.x", "N.y", "N.z"]
# zlib level 1 with the 'sub' row filter: half the encode time of libpng's defaults for a
# few per cent more bytes (512 x 512 render: ~20 ms instead of ~40 ms on one CPU core)
FAST_PNG = {"png:compressionLevel": 1, "png:filter": 16}


def wants(accept: str | None, media_type: str) -> bool:
    """Whether the Accept header names `media_type`."""
    return bool(accept) and media_type in accept


# -- values ----------------------------------------------------------------------------------


def check_finite(values: np.ndarray, field: str) -> None:
    """Values must be finite to be answered (JSON has no NaN): else a 422 naming the input
    that led the noise out of float32's range (its points through the transform)."""
    if not np.isfinite(values).all():
        raise Problem(
            422,
            f"{field}: the noise is not finite there (noise-space coordinates beyond float32; "
            "bring the points or the transform's scale closer to the origin)",
            field=field,
        )


def npy_parts(values: np.ndarray, part_bytes: int = 1 << 20):
    """(.npy header bytes, memoryviews of the buffer in parts): a response without copies."""
    values = np.ascontiguousarray(values)
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, np.lib.format.header_data_from_array_1_0(values))
    flat = memoryview(values.reshape(-1).view(np.uint8))
    return buf.getvalue(), [flat[k : k + part_bytes] for k in range(0, len(flat), part_bytes)]


async def values_response(values: np.ndarray, accept: str | None) -> Response:
    """(N,) or (N, k) float32 as .npy when Accept asks for it, else JSON {"values": [...]}
    (a list of lists for (N, k)).

    The .npy body streams the header and then views of the array: no copy of the values.
    """
    if wants(accept, NPY):
        header, parts = npy_parts(values)
        length = len(header) + values.nbytes

        async def body():
            yield header
            for part in parts:
                yield part

        return StreamingResponse(body(), media_type=NPY, headers={"content-length": str(length)})
    # encoding millions of floats as JSON takes a while: not on the event loop
    body = await asyncio.to_thread(lambda: json.dumps({"values": values.tolist()}).encode())
    return Response(body, media_type="application/json")


# -- grey map --------------------------------------------------------------------------------


def noise_sigma(noise, mode: str, values: np.ndarray) -> float:
    """The analytic standard deviation of the unfiltered noise (else the values' own)."""
    var = noise.variance(mode)
    if not var > 0:
        var = float(np.var(values)) or 1.0
    return float(np.sqrt(var))


def grey(values: np.ndarray, sigma: float) -> np.ndarray:
    """The documented value-to-[0, 1] map: clamp(1/2 + x / (6 sigma), 0, 1)."""
    return np.clip(0.5 + values.astype(np.float64) / (6.0 * sigma), 0.0, 1.0)


# phase, sawtooth, sine and square have fixed ranges: (lo, hi) mapped to [0, 1]
OUTPUT_RANGES = {
    "phase": (-math.pi, math.pi),
    "sawtooth": (-1.0, 1.0),
    "sine": (-1.0, 1.0),
    "square": (-1.0, 1.0),
}
# intensity |z| of a dense noise is Rayleigh with scale sigma (the value's standard
# deviation): x / (3 sigma) clamped to [0, 1] leaves 1 - exp(-9/2) = 98.9 % unclipped
INTENSITY_SIGMAS = 3.0


def output_grey(values: np.ndarray, output: str, noise, mode: str) -> np.ndarray:
    """A scalar output in [0, 1] for grey images and vertex colours.

    value, quadrature: clamp(1/2 + x / (6 sigma), 0, 1) (`grey`; Re z and Im z share
    sigma); intensity: clamp(x / (3 sigma), 0, 1), sigma the Rayleigh scale sqrt(variance);
    phase: (x + pi) / (2 pi); sawtooth, sine, square: (x + 1) / 2.
    """
    if output in OUTPUT_RANGES:
        lo, hi = OUTPUT_RANGES[output]
        return np.clip((values.astype(np.float64) - lo) / (hi - lo), 0.0, 1.0)
    sigma = noise_sigma(noise, mode, values)
    if output == "intensity":
        return np.clip(values.astype(np.float64) / (INTENSITY_SIGMAS * sigma), 0.0, 1.0)
    return grey(values, sigma)


def gradient_rms(noise, mode: str, gradient: np.ndarray) -> float:
    """sqrt(E|grad n|^2) of the unfiltered noise in `mode` (the noise's
    `gradient_variance`; else the gradients' own mean square)."""
    var = noise.gradient_variance(mode)
    if not var > 0:
        var = float(np.mean(np.sum(np.square(gradient, dtype=np.float64), axis=1))) or 1.0
    return float(np.sqrt(var))


def gradient_grey(gradient: np.ndarray, rms: float) -> np.ndarray:
    """(V,) in [0, 1] of gradients (V, k): the slope clamp(|g| / (3 rms), 0, 1), the same
    in every frame (a file's axes may differ from the request's)."""
    return np.clip(np.linalg.norm(gradient.astype(np.float64), axis=1) / (3.0 * rms), 0.0, 1.0)


def normal_map(gradient: np.ndarray, strength: float) -> np.ndarray:
    """A tangent-space normal map, (H, W, 3) in [0, 1], of a planar texture's gradient.

    gradient : (H, W, 2) d value / du, d value / dv at the texture's texels, row j from
    the top at v0 + (j + 1/2) dv (v grows down the image). The map follows OpenGL's
    convention (Blender, glTF): +X to the image's right, +Y to its top, so the height
    h = strength * value gives n = normalize(-dh/dx, -dh/dy, 1) with dh/dx = s dn/du and
    dh/dy = -s dn/dv; stored as 1/2 + n / 2.
    """
    g = gradient.astype(np.float64)
    n = np.stack([-strength * g[..., 0], strength * g[..., 1], np.ones(g.shape[:2])], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return 0.5 + 0.5 * n


def quantize(pixels: np.ndarray, bit_depth: int = 8) -> np.ndarray:
    """[0, 1] floats (clamped) as uint8 or uint16 integers, rounded to nearest."""
    top, dtype = (255, np.uint8) if bit_depth == 8 else (65535, np.uint16)
    return np.round(np.clip(pixels, 0.0, 1.0) * top).astype(dtype)


# -- meshes ----------------------------------------------------------------------------------


def vertex_attribute(output: str) -> tuple[str, str]:
    """(PLY property, GLB attribute) of an output: `noise` and `_NOISE` for the value (as
    before outputs existed), else the output's name and `_` + its name in capitals (glTF's
    underscore for application-specific attributes); a vector's PLY property is the stem
    of name_x, name_y, name_z."""
    if output == "value":
        return "noise", "_NOISE"
    return output, "_" + output.upper()


def vertex_colors(values: np.ndarray, output: str, noise, mode: str) -> np.ndarray:
    """(V,) grey in [0, 1] showing an output at vertices: `output_grey` for scalars,
    `gradient_grey` (the slope) for gradients."""
    if values.ndim == 2:
        return gradient_grey(values, gradient_rms(noise, mode, values))
    return output_grey(values, output, noise, mode)


def ply_bytes(scene: meshio.Scene, values, colors, output: str = "value"):
    """(binary PLY of the file vertices with values and colours, what writing changed):
    the file's own polygons, normals and UVs, +z up (`meshio.writers.ply_bytes`)."""
    name = vertex_attribute(output)[0]
    return meshio.ply_bytes(scene, np.asarray(values), colors, name=name)


def glb_bytes(scene: meshio.Scene, values, colors, output: str = "value"):
    """(GLB of the scene with COLOR_0 (linear) and the output's attribute (`_NOISE`,
    `_PHASE`, ...), what writing changed): nodes, names and transforms kept, +y up
    (`meshio.writers.glb_bytes`)."""
    return meshio.glb_bytes(scene, np.asarray(values), colors, name=vertex_attribute(output)[1])


def textured_glb_bytes(
    scene: meshio.Scene, parts: dict, png: bytes, normal_png: bytes | None = None, changes=()
) -> bytes:
    """GLB of the scene whose objects share one material with base colour `png` (and
    normal texture `normal_png`); parts: {object: (positions, faces, atlas uvs, normals[,
    tangents])} (`meshio.writers.textured_glb_bytes`)."""
    return meshio.textured_glb_bytes(scene, parts, png, normal_png, changes)


# -- images ----------------------------------------------------------------------------------


def encode(
    data: np.ndarray,
    fmt: str,
    oformat=None,
    channel_names: list[str] | None = None,
    attributes: dict | None = None,
) -> bytes:
    """(H, W, C) array as image file bytes through OpenImageIO (a temp file and back).

    oformat : OpenImageIO type of the file's pixels (default: from the array's dtype,
        uint8, uint16 or float32); channel_names : EXR channel names; attributes : extra
        spec attributes ("Compression": "jpeg:90").
    """
    import OpenImageIO as oiio

    if fmt == "png" and oformat is None and data.dtype in (np.uint8, np.uint16):
        return png_bytes(data)  # in memory, fast deflate settings (service/png.py)
    h, w, c = data.shape
    if oformat is None:
        oformat = {np.uint8: oiio.UINT8, np.uint16: oiio.UINT16}.get(data.dtype.type, oiio.FLOAT)
        if oformat is oiio.FLOAT:
            data = data.astype(np.float32)
    spec = oiio.ImageSpec(w, h, c, oformat)
    if channel_names:
        spec.channelnames = tuple(channel_names)
    if channel_names and "A" in channel_names:
        spec.alpha_channel = channel_names.index("A")
    if channel_names and "Z" in channel_names:
        spec.z_channel = channel_names.index("Z")
    # no time stamp: the same request must give the same bytes (EXR and TIFF carry one)
    spec.attribute("DateTime", "")
    for key, value in (attributes or {}).items():
        spec.attribute(key, value)
    suffix = {"jpeg": ".jpg"}.get(fmt, "." + fmt)
    fd, path = tempfile.mkstemp(suffix=suffix, prefix="gabortex-")
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(path)
        if out is None or not out.open(path, spec):
            raise RuntimeError(f"OpenImageIO cannot write {fmt}: {oiio.geterror()}")
        ok = out.write_image(np.ascontiguousarray(data))
        out.close()
        if not ok:
            raise RuntimeError(f"OpenImageIO failed writing {fmt}")
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.remove(path)


def image_bytes(pixels: np.ndarray, fmt: str, bit_depth: int = 8) -> bytes:
    """One-channel image bytes through OpenImageIO.

    pixels : (H, W) float32; raw values for EXR/TIFF, already in [0, 1] for PNG.
    """
    import OpenImageIO as oiio

    if fmt == "png":
        return encode(quantize(pixels[:, :, None], bit_depth), fmt)
    return encode(pixels[:, :, None].astype(np.float32), fmt, oiio.FLOAT)


GRADIENT_CHANNELS = ["gradient.u", "gradient.v"]
NORMAL_CHANNELS = ["R", "G", "B"]


def texture_bytes(
    values: np.ndarray,
    noise,
    fmt: str,
    bit_depth: int = 8,
    output: str = "value",
    strength: float = 1.0,
) -> bytes:
    """A planar texture's image bytes.

    values : (H, W) float32 of a scalar output: PNG through `output_grey`, EXR/TIFF raw
        (one channel); or (H, W, 2) of the gradient: EXR/TIFF float32 channels
        gradient.u, gradient.v (raw), or with output "normal" the `normal_map` of it,
        8/16-bit RGB PNG or float32 R, G, B EXR/TIFF (the same 1/2 + n / 2 encoding).
    """
    import OpenImageIO as oiio

    if output == "normal":
        rgb = normal_map(values, strength)
        if fmt == "png":
            return encode(quantize(rgb, bit_depth), "png")
        return encode(rgb.astype(np.float32), fmt, oiio.FLOAT, NORMAL_CHANNELS)
    if values.ndim == 3:
        return encode(values.astype(np.float32), fmt, oiio.FLOAT, GRADIENT_CHANNELS)
    if fmt == "png":
        values = output_grey(values, output, noise, "planar")
    return image_bytes(values, fmt, bit_depth)


def spectrum_png(power: np.ndarray, dynamic_range: float) -> bytes:
    """16-bit grey PNG of log10(S / max S), [-dynamic_range, 0] mapped to [0, 1]."""
    peak = float(power.max()) or 1.0
    logp = np.log10(np.maximum(power / peak, 1e-300))
    pixels = 1.0 + logp / dynamic_range
    return image_bytes(np.clip(pixels, 0, 1), "png", 16)


def render_bytes(result, fmt: str, quality: int = 90) -> bytes:
    """A `warp_kernels.render.RenderResult` as image bytes.

    png : 8-bit RGB, round(clamp(color, 0, 1) 255), fast zlib settings; jpeg the same at
    `quality`; tiff 16-bit RGB; exr float32 R G B, A (coverage), `noise` (raw value),
    Z (camera depth, inf on the background), N.x N.y N.z (world normal).
    """
    import OpenImageIO as oiio

    if fmt == "png":  # 8-bit output is quantised where the render lives (`rgb8`)
        return encode(result.rgb8(), "png", attributes=FAST_PNG)
    if fmt == "jpeg":
        return encode(result.rgb8(), "jpeg", attributes={"Compression": f"jpeg:{quality}"})
    color = result.color
    if fmt == "tiff":
        return encode(quantize(color, 16), "tiff")
    planes = [
        color,
        result.mask[:, :, None],
        result.value[:, :, None],
        result.depth[:, :, None],
        result.normal,
    ]
    data = np.concatenate([np.asarray(p, dtype=np.float32) for p in planes], axis=2)
    return encode(data, "exr", oiio.FLOAT, EXR_RENDER_CHANNELS)


def normal_colors(normals: np.ndarray) -> np.ndarray:
    """Tangent-space unit normals (..., 3) as normal-map colours (x, y, z) / 2 + 1/2."""
    return 0.5 * np.asarray(normals, dtype=np.float32) + 0.5


def bake_bytes(
    result,
    scene: meshio.Scene,
    noise,
    mode: str,
    fmt: str,
    bit_depth: int = 8,
    which: str = "noise",
    changes=(),
):
    """A `meshio.atlas.Atlas` (the bakes of a scene's objects) as PNG (the grey map of
    /v1/texture), EXR/TIFF (raw), or GLB (the scene, objects, names and transforms kept,
    each object over its atlas UVs, with the 8-bit grey texture as base colour, and a
    normal bake's 8-bit normal map as normalTexture with the TANGENT of each vertex).

    which : "noise" or "normal": the map a PNG, EXR or TIFF answer holds; a normal map is
    RGB colours (x, y, z) / 2 + 1/2 (`normal_colors`): PNG 8 or 16-bit, EXR/TIFF float32;
    changes : what the bake changed (uvs generated, the atlas), kept whole in a GLB.
    """
    if which == "normal" and fmt != "glb":
        colors = normal_colors(result.normal_texture)
        if fmt == "png":
            return encode(quantize(colors, bit_depth), "png")
        return encode(colors, fmt, channel_names=["R", "G", "B"])
    if fmt in ("exr", "tiff"):
        return image_bytes(result.texture, fmt)
    sigma = noise_sigma(noise, mode, result.texture[result.padded_mask])
    pixels = grey(result.texture, sigma)
    if fmt == "png":
        return image_bytes(pixels, "png", bit_depth)
    rgb = np.repeat(quantize(pixels, 8)[:, :, None], 3, axis=2)
    normal_png = None
    if result.normal_texture is not None:
        normal_png = encode(quantize(normal_colors(result.normal_texture), 8), "png")
    parts = {}
    for b in result.bakes:
        obj = scene.objects[b.obj]
        vmap = b.result.vertex_map
        normals = meshio.writers.object_normals(scene, obj)[vmap]
        part = (obj.positions[vmap], b.result.faces, result.atlas_uvs(b), normals)
        if normal_png is not None:
            part += (meshio.writers.object_tangents(obj, b.result.vertex_tangents),)
        parts[b.obj] = part
    return textured_glb_bytes(scene, parts, encode(rgb, "png"), normal_png, changes)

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
from service.answers import material as pbr
from service.answers.png import png_bytes
from service.problems import Problem
from service.schemas import BAKE_FORMATS, IMAGE_FORMATS, RENDER_FORMATS

NPY = "application/x-npy"
PLY = "application/x-ply"
GLB = "model/gltf-binary"
USDZ = "model/vnd.usdz+zip"
USDA = "model/vnd.usda"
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
BAKE_TYPES = {**{f: MEDIA_TYPES[f] for f in BAKE_FORMATS}, "usdz": USDZ}  # usdz: by Accept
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


def usd_bytes(scene: meshio.Scene, values, colors, output: str = "value", *, package: bool):
    """(USDZ, or usda text without `package`, of the scene with displayColor and the output
    as a vertex primvar (`noise` for the value, else the output's name, PLY's), what
    writing changed): nodes, names and transforms kept (`meshio.usd.usd_bytes`)."""
    from service.meshio import usd

    name = vertex_attribute(output)[0]
    return usd.usd_bytes(scene, np.asarray(values), colors, name=name, package=package)


# usda text takes ~60 bytes a face corner (normals and st per corner) and ~190 bytes of
# memory a corner to write: past this many corners (~240 MiB of text, ~750 MiB to write
# it) a text answer is refused for USDZ (a 1.3M-triangle sphere is 3.9M corners)
USDA_MAX_CORNERS = 4_000_000


def check_usda_size(accept: str | None, scene: meshio.Scene) -> None:
    """A usda answer of a mesh too large for text is a 406 naming Accept (before the work);
    an Accept that also names a mesh type written before usda (PLY, GLB, USDZ) gets that."""
    if not wants(accept, USDA) or any(wants(accept, t) for t in (PLY, GLB, USDZ)):
        return
    corners = sum(len(o.polygon_corners) or len(o.positions) for o in scene.objects)
    if corners > USDA_MAX_CORNERS:
        raise Problem(
            406,
            f"accept: a usda answer of {corners} face corners (over {USDA_MAX_CORNERS}) is "
            f"too large as text; ask for {USDZ} (binary, the same stage)",
            field="accept",
            kind="not-acceptable",
        )


def usdz_bytes(scene: meshio.Scene, values, colors, output: str = "value"):
    return usd_bytes(scene, values, colors, output, package=True)


def usda_bytes(scene: meshio.Scene, values, colors, output: str = "value"):
    return usd_bytes(scene, values, colors, output, package=False)


def textured_glb_bytes(
    scene: meshio.Scene, parts: dict, png: bytes, normal_png: bytes | None = None, changes=()
) -> bytes:
    """GLB of the scene whose objects share one material with base colour `png` (and
    normal texture `normal_png`); parts: {object: (positions, faces, atlas uvs, normals[,
    tangents])} (`meshio.writers.textured_glb_bytes`)."""
    return meshio.textured_glb_bytes(scene, parts, png, normal_png, changes)


# -- images ----------------------------------------------------------------------------------


def image_spec(data: np.ndarray, oformat, channel_names: list[str] | None, attributes: dict | None):
    """The OpenImageIO spec of one (H, W, C) image: its pixel type, channel names (EXR),
    alpha and depth channels, no time stamp, and any extra `attributes`."""
    import OpenImageIO as oiio

    h, w, c = data.shape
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
    return spec


def write_through_file(fmt: str, write) -> bytes:
    """Bytes of the file that write(out, path) writes with an OpenImageIO ImageOutput (its
    Python API writes only to files: a temp file, read back and removed)."""
    import OpenImageIO as oiio

    suffix = {"jpeg": ".jpg"}.get(fmt, "." + fmt)
    fd, path = tempfile.mkstemp(suffix=suffix, prefix="gabortex-")
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(path)
        if out is None:
            raise RuntimeError(f"OpenImageIO cannot write {fmt}: {oiio.geterror()}")
        try:
            write(out, path)
        finally:
            out.close()
            del out  # a tiled OpenEXR file is written out only when its writer goes
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.remove(path)


def _float_format(data: np.ndarray, oformat):
    import OpenImageIO as oiio

    if oformat is None:
        oformat = {np.uint8: oiio.UINT8, np.uint16: oiio.UINT16}.get(data.dtype.type, oiio.FLOAT)
        if oformat is oiio.FLOAT:
            data = data.astype(np.float32)
    return data, oformat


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
    if fmt == "png" and oformat is None and data.dtype in (np.uint8, np.uint16):
        return png_bytes(data)  # in memory, fast deflate settings (service/png.py)
    data, oformat = _float_format(data, oformat)
    spec = image_spec(data, oformat, channel_names, attributes)

    def write(out, path):
        if not out.open(path, spec) or not out.write_image(np.ascontiguousarray(data)):
            raise RuntimeError(f"OpenImageIO failed writing {fmt}: {out.geterror()}")

    return write_through_file(fmt, write)


def mip_sizes(width: int, height: int, mipmaps: bool) -> list[tuple[int, int]]:
    """(width, height) of each level: the base alone, or halved (rounded down, at least 1)
    down to 1 x 1, OpenImageIO's and OpenEXR's rounding."""
    sizes = [(width, height)]
    while mipmaps and sizes[-1] != (1, 1):
        w, h = sizes[-1]
        sizes.append((max(1, w // 2), max(1, h // 2)))
    return sizes


MIP_TILE = 64  # texels a side of a tile of a MIP-mapped file, as maketx writes them


def encode_mipmapped(
    levels: list[np.ndarray],
    fmt: str,
    channel_names: list[str] | None = None,
    tileable: bool = False,
) -> bytes:
    """A MIP chain (each level an (H, W, C) float32 array, level 0 first) as one tiled,
    MIP-mapped OpenEXR or TIFF file, the layout texture systems read (OpenImageIO's
    TextureSystem, and through it OSL, Arnold and RenderMan's `.tx`): 64 x 64 tiles,
    "textureformat" "Plain Texture", and "wrapmodes" periodic for a tileable texture
    (black otherwise, maketx's default). OpenEXR stores the levels as its own MIP levels;
    OpenImageIO's TIFF writer as reduced-resolution subimages, which its reader (and every
    `.tx` reader) takes for the MIP levels of one image.
    """
    import OpenImageIO as oiio

    wrap = "periodic,periodic" if tileable else "black,black"
    attributes = {"textureformat": "Plain Texture", "wrapmodes": wrap}
    if fmt == "tiff":
        attributes["tiff:write_exif"] = 0  # OpenImageIO cannot append after an Exif block
    specs = []
    for i, level in enumerate(levels):
        extra = dict(attributes)
        if fmt == "tiff" and i > 0:
            extra["tiff:SubfileType"] = 1  # a reduced-resolution version of the first
        spec = image_spec(level, oiio.FLOAT, channel_names, extra)
        spec.tile_width = spec.tile_height = MIP_TILE
        specs.append(spec)
    append = "AppendMIPLevel" if fmt == "exr" else "AppendSubimage"

    def write(out, path):
        for i, (level, spec) in enumerate(zip(levels, specs, strict=True)):
            if not out.open(path, spec, "Create" if i == 0 else append) or not out.write_image(
                np.ascontiguousarray(level, dtype=np.float32)
            ):
                raise RuntimeError(f"OpenImageIO failed writing {fmt} level {i}: {out.geterror()}")

    return write_through_file(fmt, write)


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


def texture_pixels(
    values: np.ndarray,
    noise,
    fmt: str,
    bit_depth: int = 8,
    output: str = "value",
    strength: float = 1.0,
) -> tuple[np.ndarray, list[str] | None]:
    """A planar texture's pixels as its file holds them, and their channel names.

    values : (H, W) float32 of a scalar output: PNG through `output_grey` (quantized to
        bit_depth), EXR/TIFF raw float32 (one channel); or (H, W, 2) of the gradient:
        EXR/TIFF float32 channels gradient.u, gradient.v (raw), or with output "normal" the
        `normal_map` of it, 8/16-bit RGB PNG or float32 R, G, B EXR/TIFF (the same
        1/2 + n / 2 encoding).
    """
    if output == "normal":
        rgb = normal_map(values, strength)
        if fmt == "png":
            return quantize(rgb, bit_depth), None
        return rgb.astype(np.float32), NORMAL_CHANNELS
    if values.ndim == 3:
        return values.astype(np.float32), GRADIENT_CHANNELS
    if fmt == "png":
        return quantize(output_grey(values, output, noise, "planar")[:, :, None], bit_depth), None
    return values[:, :, None].astype(np.float32), None


def texture_bytes(values: np.ndarray, noise, fmt: str, **how) -> bytes:
    """A planar texture's image bytes (`texture_pixels` says what they hold)."""
    import OpenImageIO as oiio

    pixels, channels = texture_pixels(values, noise, fmt, **how)
    if fmt == "png":
        return encode(pixels, "png")
    return encode(pixels, fmt, oiio.FLOAT, channels)


ZIP = "application/zip"


def zip_bytes(files: dict[str, bytes]) -> bytes:
    """A zip of named files, stored (images are compressed already), with fixed time stamps
    so that the same request gives the same bytes."""
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for name, data in files.items():
            z.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)), data)
    return buf.getvalue()


def mip_zip(stem: str, images: list[bytes], shapes: list[tuple], about: dict) -> bytes:
    """A MIP chain of PNGs as a zip: `<stem>.mip<L>.png`, level 0 first, and `<stem>.json`,
    the levels' sizes and files beside `about`."""
    files = {f"{stem}.mip{i}.png": image for i, image in enumerate(images)}
    levels = [
        {"level": i, "width": w, "height": h, "file": name}
        for i, ((h, w), name) in enumerate(zip(shapes, files, strict=True))
    ]
    files[f"{stem}.json"] = json.dumps({"levels": levels, **about}, indent=1).encode()
    return zip_bytes(files)


def texture_levels_bytes(
    levels: list[np.ndarray], noise, fmt: str, *, tileable: bool = False, **how
) -> tuple[bytes, str]:
    """A planar texture's MIP chain (level 0 first) and its media type: one tiled,
    MIP-mapped EXR or TIFF (`encode_mipmapped`), or for PNG a zip of one image a level,
    `texture.mip<L>.png`, with `texture.json` listing the levels' sizes."""
    if fmt != "png":
        pixels = [texture_pixels(v, noise, fmt, **how) for v in levels]
        return encode_mipmapped([p for p, _ in pixels], fmt, pixels[0][1], tileable), (
            MEDIA_TYPES[fmt]
        )
    images = [texture_bytes(v, noise, fmt, **how) for v in levels]
    return mip_zip("texture", images, [v.shape[:2] for v in levels], {"tileable": tileable}), ZIP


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


def bake_pixels(
    result, sigma: float, fmt: str, bit_depth: int, which: str
) -> tuple[np.ndarray, list[str] | None]:
    """One baked level's pixels (H, W, C) as a PNG, EXR or TIFF holds them, and their
    channel names: the noise (grey through sigma in PNG, raw float32 otherwise) or the
    normal map's RGB colours."""
    if which == "normal":
        colors = normal_colors(result.normal_texture)
        if fmt == "png":
            return quantize(colors, bit_depth), None
        return colors.astype(np.float32), NORMAL_CHANNELS
    if fmt == "png":
        return quantize(grey(result.texture, sigma)[:, :, None], bit_depth), None
    return result.texture[:, :, None].astype(np.float32), None


def bake_levels_bytes(
    levels: list, noise, mode: str, fmt: str, bit_depth: int = 8, which: str = "noise"
) -> tuple[bytes, str]:
    """A bake's MIP chain (`meshio.atlas.Atlas`-like levels, level 0 first) and its media
    type: one tiled, MIP-mapped EXR or TIFF, or for PNG a zip of `bake.mip<L>.png` and
    `bake.json`. Every level's grey map uses level 0's sigma, so that the levels agree."""
    base = levels[0]
    sigma = noise_sigma(noise, mode, base.texture[base.padded_mask])
    pixels = [bake_pixels(level, sigma, fmt, bit_depth, which) for level in levels]
    if fmt != "png":
        return encode_mipmapped([p for p, _ in pixels], fmt, pixels[0][1]), MEDIA_TYPES[fmt]
    images = [encode(p, "png") for p, _ in pixels]
    return mip_zip("bake", images, [p.shape[:2] for p, _ in pixels], {"map": which}), ZIP


def udim_bytes(
    tiles: dict[int, list], noise, mode: str, fmt: str, bit_depth: int, *, normal: bool,
    about: dict,
) -> tuple[bytes, str]:  # fmt: skip
    """UDIM tiles (each its bake's levels, level 0 first) as a zip: `bake.<UDIM>.<ext>`,
    with `normal` `bake_normal.<UDIM>.<ext>`, and `bake.json` (the tiles, their files and
    sizes beside `about`). A tile of several levels is one MIP-mapped EXR or TIFF. Every
    PNG's grey map uses the first tile's sigma, so that the tiles agree at their edges."""
    first = next(iter(tiles.values()))[0]
    sigma = noise_sigma(noise, mode, first.texture[first.padded_mask])
    maps = ("noise", "normal") if normal else ("noise",)
    files, entries = {}, []
    for number, levels in tiles.items():
        entry = {"udim": number, "width": levels[0].texture.shape[1],
                 "height": levels[0].texture.shape[0], "levels": len(levels)}  # fmt: skip
        for which in maps:
            name = f"bake{'_normal' if which == 'normal' else ''}.{number}.{fmt}"
            pixels = [bake_pixels(level, sigma, fmt, bit_depth, which) for level in levels]
            if len(levels) > 1:
                files[name] = encode_mipmapped([p for p, _ in pixels], fmt, pixels[0][1])
            else:
                files[name] = encode(pixels[0][0], fmt, channel_names=pixels[0][1])
            entry["normal_file" if which == "normal" else "file"] = name
        entries.append(entry)
    files["bake.json"] = json.dumps({"tiles": entries, **about}, indent=1).encode()
    return zip_bytes(files), ZIP


def bake_bytes(
    result,
    scene: meshio.Scene,
    noise,
    mode: str,
    fmt: str,
    bit_depth: int = 8,
    which: str = "noise",
    changes=(),
    material=None,
    texture_transform: dict | None = None,
    draco: bool = False,
):
    """A `meshio.atlas.Atlas` (the bakes of a scene's objects) as PNG (the grey map of
    /v1/texture), EXR/TIFF (raw), or GLB (the scene, objects, names and transforms kept,
    each object over its atlas UVs, with the 8-bit grey texture as base colour, and a
    normal bake's 8-bit normal map as normalTexture with the TANGENT of each vertex).

    which : "noise" or "normal": the map a PNG, EXR or TIFF answer holds; a normal map is
    RGB colours (x, y, z) / 2 + 1/2 (`normal_colors`): PNG 8 or 16-bit, EXR/TIFF float32;
    changes : what the bake changed (uvs generated, the atlas), kept whole in a GLB.
    GLB only: material : (`MaterialParams`, {noise key: (its Atlas, its noise)}) for a PBR
    material (`answers.material`); texture_transform : KHR_texture_transform's
    {offset, rotation, scale}; draco : Draco-compressed primitives.
    """
    sigma = noise_sigma(noise, mode, result.texture[result.padded_mask])
    if fmt == "usdz":
        return bake_usdz_bytes(result, scene, sigma)
    if fmt != "glb":
        pixels, channels = bake_pixels(result, sigma, fmt, bit_depth, which)
        return encode(pixels, fmt, channel_names=channels)
    pixels = grey(result.texture, sigma)
    colour_png, normal_png = _bake_pngs(result, pixels)
    parts = {}
    for k, (obj, b, part) in _atlas_parts(result, scene).items():
        if normal_png is not None:
            part += (meshio.writers.object_tangents(obj, b.result.vertex_tangents),)
        parts[k] = part
    look = meshio.writers.TexturedMaterial(base_color=colour_png, normal=normal_png)
    if material is not None:
        params, atlases = material
        greys = {"": pixels}
        for key, (other, other_noise) in atlases.items():
            sig = noise_sigma(other_noise, mode, other.texture[other.padded_mask])
            greys[key] = grey(other.texture, sig)
        look = pbr.textured_material(
            params, greys, look.base_color, normal_png, lambda a: encode(a, "png")
        )
    look.texture_transform = texture_transform
    return meshio.textured_glb_bytes(scene, parts, material=look, draco=draco, changes=changes)


def bake_usdz_bytes(result, scene: meshio.Scene, sigma: float) -> bytes:
    """A bake as USDZ: the scene's nodes, each faced object a mesh over its atlas UVs
    (welded by file vertex), bound to one UsdPreviewSurface with the GLB's textures: the
    8-bit grey PNG as diffuseColor, a normal bake's 8-bit normal map as its normal
    (`meshio.usd.textured_usdz_bytes`)."""
    from service.meshio import usd

    colour_png, normal_png = _bake_pngs(result, grey(result.texture, sigma))
    parts = {
        k: (*part, obj.vertex[b.result.vertex_map])
        for k, (obj, b, part) in _atlas_parts(result, scene).items()
    }
    return usd.textured_usdz_bytes(scene, parts, colour_png, normal_png)[0]


def _bake_pngs(result, pixels: np.ndarray) -> tuple[bytes, bytes | None]:
    """A mesh answer's textures: the 8-bit grey `pixels` as RGB PNG, and a normal bake's
    8-bit normal map (None without one)."""
    rgb = np.repeat(quantize(pixels, 8)[:, :, None], 3, axis=2)
    normal_png = None
    if result.normal_texture is not None:
        normal_png = encode(quantize(normal_colors(result.normal_texture), 8), "png")
    return encode(rgb, "png"), normal_png


def _atlas_parts(result, scene: meshio.Scene) -> dict:
    """{object index: (object, its bake, (positions (S', 3) object space, triangles, atlas
    uvs, normals (S', 3) object space))}: each faced object over the split vertices its
    bake used."""
    out = {}
    for b in result.bakes:
        obj = scene.objects[b.obj]
        vmap = b.result.vertex_map
        normals = meshio.writers.object_normals(scene, obj)[vmap]
        out[b.obj] = (obj, b, (obj.positions[vmap], b.result.faces, result.atlas_uvs(b), normals))
    return out

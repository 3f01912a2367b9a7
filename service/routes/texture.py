"""Planar noise images, filtered with the texel footprint, optionally tileable."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import Response

from service import openapi
from service.answers import encoding
from service.answers import frames as answer_frames
from service.bodies import json_body
from service.deps import RuntimeDep
from service.edge.limits import check_count
from service.problems import Problem
from service.schemas import TextureRequest, check_gabor_range
from service.work import frames as frames_work
from service.work import noise_build

router = APIRouter(prefix="/v1", tags=["texture"])

_DESCRIPTION = """A width x height planar noise image over extent = [u0, v0, u1, v1].

Pixel (column i, row j from the top) is the noise at the texel centre
(u0 + (i + 1/2) du, v0 + (j + 1/2) dv), du = (u1 - u0) / width, dv = (v1 - v0) / height,
filtered (unless `noise.filter` is false) with a Gaussian pixel filter whose 1-sigma axes
are half a texel: J = diag(du / 2, dv / 2), mapped into noise space by the transform.

`tileable` gives the noise the period (u1 - u0, v1 - v0) (through the transform, which
must then be diagonal), so that the image repeats seamlessly at its edges: every noise
type and octave sum (Perlin and wavelet noise fit whole lattice cells in the period, the
lattice stretched by at most half a cell, and need a whole-number lacunarity).

`mipmaps` answers the texture's MIP chain: level L holds max(1, width >> L) x
max(1, height >> L) texels over the same extent, down to 1 x 1, each evaluated by the noise
itself at its own texel centres with its own footprint J_L = diag(du_L / 2, dv_L / 2):
Gabor noise through the paper's filter (the filtered kernel, supplement Sec. 3-4), Perlin
and wavelet noise through frequency clamping (supplement Sec. 1), never box averages of the
level above, which keep frequencies a coarse level cannot hold. EXR and TIFF answer one
tiled (64 x 64), MIP-mapped file, the `.tx` layout texture systems read ("textureformat"
"Plain Texture", "wrapmodes" periodic when tileable); PNG answers a zip of
`texture.mip<L>.png` and `texture.json` (each level's size). With `tileable` every level
tiles (the period is the extent). Every level's texels count in the pixel limit and the
work budget.

PNG (8- or 16-bit grey) maps a value x to clamp(1/2 + x / (6 sigma), 0, 1), where sigma is
the standard deviation of the unfiltered noise, all octaves (sigma^2 = sum over octaves of
gain^(2k) Var_k: `variance("planar")` of the noise object, analytic for Gabor noise,
measured once for Perlin and wavelet noise): +-3 sigma spans black to white. EXR and
TIFF hold the raw float32 values, one channel.

`output` picks what the image holds (the outputs of /v1/noise/points in planar mode; each
noise type's list is in /v1/info). Grey PNGs of the scalar outputs: value and quadrature
through the map above; intensity x as clamp(x / (3 sigma), 0, 1) (sigma, the Rayleigh
scale of |z|, is the value's standard deviation); phase as (x + pi) / (2 pi); sawtooth,
sine and square as (x + 1) / 2. EXR and TIFF hold the raw values. The gradient
(d value / du, d value / dv, object units) is EXR or TIFF only: two float32 channels,
gradient.u and gradient.v.

`output: normal` is a tangent-space normal map of the height strength * value, the same
texels and rows as the texture it sits beside, in OpenGL's convention (Blender, glTF,
Unity): +X to the image's right (+u), +Y to its top (rows go down in v, so +Y is -v),
+Z out of the surface. n = normalize(-s dn/dx, -s dn/dy, 1) = normalize(-s dn/du,
+s dn/dv, 1), s = `strength` (default 1; only with output normal), stored as 1/2 + n / 2:
8- or 16-bit RGB PNG, float32 R, G, B EXR or TIFF. DirectX-convention tools flip G.

Time: `noise.time` (with `noise.speed`, `noise.drift`, `noise.loop`, `noise.shutter`)
gives one frame of animated Gabor noise. `frames: F` answers the whole loop, frame f at
t0 + f T / F (t0 = noise.time or 0, T = noise.loop), each with the shutter's exact motion
blur: a zip of F images (`texture.f0000.png`, ..., and `texture.json` with each frame's
time), a flipbook atlas (one image, rows x columns of frames from the top left, left to
right; `Flipbook-Rows`, `Flipbook-Columns`, `Flipbook-Frames` headers), or an animated
WebP / APNG preview (8-bit, one loop in noise.loop seconds, looping). Every frame's
texels count in the pixel limit and the work budget (413, or a job, as one big image).
"""


def tile_period(req: TextureRequest, transform) -> list[float]:
    """The noise-space period that makes the image repeat: the extent through the transform."""
    u0, v0, u1, v1 = req.extent
    size = np.array([u1 - u0, v1 - v0])
    if req.noise.period is not None:
        raise Problem(
            422, "period: tileable sets the period; leave noise.period out", field="noise.period"
        )
    if transform is not None:
        a = transform[0]
        if abs(a[0, 1]) > 1e-12 or abs(a[1, 0]) > 1e-12:
            raise Problem(
                422,
                "transform: a tileable texture needs a diagonal transform",
                field="noise.transform",
            )
        size = size * np.abs(np.diag(a))
    return size.tolist()


def texel_source(req: TextureRequest, sizes: list[tuple[int, int]]):
    """Chunks of texel centres (M, 2) and footprints (M, 2, 2) in object space, the levels'
    texels one after the other (level 0 first, each row-major from the top); each level
    covers the whole extent, so its footprint is half its own texel."""
    u0, v0, u1, v1 = req.extent
    starts = np.cumsum([0] + [w * h for w, h in sizes])
    widths = np.array([w for w, _ in sizes])
    heights = np.array([h for _, h in sizes])

    def fetch(start: int, stop: int):
        k = np.arange(start, stop)
        level = np.searchsorted(starts, k, side="right") - 1
        width = widths[level]
        du, dv = (u1 - u0) / width, (v1 - v0) / heights[level]
        j, i = np.divmod(k - starts[level], width)
        points = np.column_stack([u0 + (i + 0.5) * du, v0 + (j + 0.5) * dv])
        footprint = np.zeros((stop - start, 2, 2))
        footprint[:, 0, 0] = 0.5 * du
        footprint[:, 1, 1] = 0.5 * dv
        return points, None, footprint

    return fetch, starts


@router.post(
    "/texture",
    operation_id="render_texture",
    summary="Planar noise texture",
    description=_DESCRIPTION,
    responses={
        200: {
            "description": "The image: grey PNG or one float channel (EXR, TIFF) of a "
            "scalar output; two float channels of the gradient; RGB of a normal map.",
            "content": openapi.binary(
                [
                    *encoding.IMAGE_TYPES.values(),
                    encoding.ZIP,
                    *answer_frames.PREVIEW_TYPES.values(),
                ]
            ),
        }
    },
    openapi_extra=openapi.json_body(TextureRequest),
)
async def render_texture(request: Request, st: RuntimeDep) -> Response:
    """A planar noise image (PNG 8/16-bit, EXR, TIFF) of any output, or a normal map."""
    data = await json_body.read_json(request)
    json_body.check_format(data, tuple(encoding.IMAGE_TYPES))
    req = json_body.validate(TextureRequest, data)
    sizes = encoding.mip_sizes(req.width, req.height, req.mipmaps)
    check_count(req.width * req.height, st.settings.max_image_pixels, "width", "pixels")
    n = sum(w * h for w, h in sizes)
    check_count(n, st.settings.max_image_pixels, "mipmaps", "pixels, every level")
    check_count(n * req.frames, st.settings.max_image_pixels, "frames", "pixels, every frame")
    period = tile_period(req, noise_build.affine(req.noise.transform, 2)) if req.tileable else None
    if period is not None and req.noise.type == "gabor":
        check_gabor_range(req.noise, period)
    limits = {"max_octaves": st.settings.max_octaves, "max_impulses": st.settings.max_impulses}
    noise = noise_build.build(req.noise, 2, period=period, **limits)
    times = None
    if req.frames > 1:
        times = frames_work.frame_times(req.noise.time, req.noise.loop, req.frames)
        each = [noise_build.build(req.noise, 2, period=period, time=t, **limits) for t in times]
        noise = noise_build.BuiltNoise(frames_work.SpaceTime([b.noise for b in each]), noise.filter)
    # a normal map is made of the planar gradient
    output = "gradient" if req.output == "normal" else req.output
    asked = req.output if req.output != output else None
    noise_build.check_output(noise, output, "planar", kind=req.noise.type, asked=asked)

    def work(cancel):
        source, starts = texel_source(req, sizes)
        if times is not None:
            return animation_work(source, cancel)
        values = texels(n, source, cancel, "width", "texels")
        levels = [
            values[a:b].reshape(h, w, *values.shape[1:])
            for (w, h), a, b in zip(sizes, starts[:-1], starts[1:], strict=True)
        ]
        if not req.mipmaps:
            body = encoding.texture_bytes(levels[0], noise, req.format, **how)
            return body, encoding.IMAGE_TYPES[req.format]
        return encoding.texture_levels_bytes(
            levels, noise, req.format, tileable=req.tileable, **how
        )

    def animation_work(source, cancel):
        count = n * req.frames
        values = texels(count, frames_work.frames_source(source, n), cancel, "frames",
                        "texels (every frame)")  # fmt: skip
        shape = (req.frames, req.height, req.width, *values.shape[1:])
        return answer_frames.animation_bytes(list(values.reshape(shape)), noise, req, times, **how)

    def texels(count: int, source, cancel, field: str, what: str):
        """The output at `count` texels of `source`, planned against the work budget (a 413
        naming `field`), checked finite."""
        values = st.evaluate(noise, count, source, mode="planar", output=output, cancel=cancel,
                             field=field, what=what)  # fmt: skip
        encoding.check_finite(values, "extent")
        return values

    how = {"bit_depth": req.bit_depth, "output": req.output, "strength": req.strength}

    body, media_type, *headers = await st.scheduler.submit(work)
    st.metrics.samples.labels("texture").inc(n * req.frames * req.noise.octaves)
    return Response(body, media_type=media_type, headers=headers[0] if headers else None)

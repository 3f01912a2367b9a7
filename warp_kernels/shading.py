"""Shading and resolve: colour maps, a directional light, and the film's per-pixel sums.

A hit's albedo is the colour map at x = v / (k sigma) (v the noise value, sigma the
analytic standard deviation of the unfiltered noise, k the map's scale); its colour is
albedo (ambient + intensity max(0, n . l)) (Lambert). With a bump strength b the normal is
that of the surface moved by h = b v along n (Blinn 1978's bump mapping, to first order):
n' = normalize(n - b grad_s v), grad_s v the noise's gradient along the surface
(`surface_gradients` turns the core's gradient output into it: solid mode's 3D gradient
projected on the tangent plane, surface mode's two components in the frame (t1, t2) of n,
uv mode's d/du, d/dv through the hit's derivatives). n is the shading normal facing the
camera, so a face seen from behind has its relief raised towards the camera too (the
front's relief inverted). Every sample of a pixel adds to the pixel's sums (`PixelSums`:
colour with weight 1/spp and background where it missed, value, depth, normal and the hit
count), and `resolve` turns the sums into the render's images on the device: value and
depth are means over the samples that hit, the normal the normalised sum, the mask the
fraction of samples that hit. `quantize8` writes 8-bit RGB (round(clamp(c, 0, 1) 255),
halfway cases to even) so that only those bytes need to leave the device for a PNG or
JPEG. numpy twins: `colorize`, `resolve_reference`, and the service's `formats.quantize`.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np
import warp as wp

from . import _runtime
from .args import ArgumentError
from .frame import tangent_basis
from .interaction import HitPoints, TextureContext, context_slice

# no adjoints: nothing here is differentiated (faster compiles, import order irrelevant)
wp.set_module_options({"enable_backward": False})


@dataclass(frozen=True)
class Colormap:
    """Colour stops over the normalised noise value x = v / (scale * sigma).

    stops : sequence of (x, (r, g, b)), x strictly increasing, at least two. Values below
        the first stop or above the last take its colour; between stops colours are linear.
    scale : k in x = v / (k sigma), sigma the analytic standard deviation of the noise.
    """

    stops: tuple = ((-1.0, (0.05, 0.06, 0.09)), (1.0, (0.96, 0.92, 0.84)))
    scale: float = 2.0

    def __post_init__(self):
        try:
            arr = np.array([[float(x), *map(float, rgb)] for x, rgb in self.stops])
        except (TypeError, ValueError) as exc:
            raise ArgumentError("colormap.stops", "expected a list of (x, [r, g, b])") from exc
        if arr.ndim != 2 or arr.shape[1] != 4 or len(arr) < 2:
            raise ArgumentError("colormap.stops", "need at least two (x, [r, g, b]) stops")
        if not np.all(np.isfinite(arr)) or np.any(np.diff(arr[:, 0]) <= 0):
            raise ArgumentError(
                "colormap.stops", "positions must be finite and strictly increasing"
            )
        scale = float(self.scale)
        if not (math.isfinite(scale) and scale > 0):
            raise ArgumentError(
                "colormap.scale", f"must be finite and positive, got {self.scale!r}"
            )
        object.__setattr__(self, "stops", tuple((r[0], tuple(r[1:])) for r in arr.tolist()))
        object.__setattr__(self, "scale", scale)

    def table(self) -> np.ndarray:
        """(m, 4) float32 rows (x, r, g, b), for the shading kernel."""
        return np.array([[x, *rgb] for x, rgb in self.stops], dtype=np.float32)


@dataclass(frozen=True)
class Light:
    """A directional light: lambert term along `direction` (towards the light) + ambient."""

    direction: tuple = (0.45, 0.8, 0.4)
    intensity: float = 0.85
    ambient: float = 0.2

    def __post_init__(self):
        try:
            d = np.asarray(self.direction, dtype=np.float64)
            vals = [float(self.intensity), float(self.ambient)]
        except (TypeError, ValueError) as exc:
            raise ArgumentError("light", "direction must be 3 numbers, the rest numbers") from exc
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
            raise ArgumentError("light.direction", "must be 3 finite numbers, not all zero")
        if not all(math.isfinite(v) and v >= 0 for v in vals):
            raise ArgumentError(None, "light.intensity, light.ambient: must be finite and >= 0")
        object.__setattr__(self, "direction", tuple((d / np.linalg.norm(d)).tolist()))
        object.__setattr__(self, "intensity", vals[0])
        object.__setattr__(self, "ambient", vals[1])


@wp.struct
class Shading:
    """What the shading kernel reads besides the hits: the map, the light, the weight."""

    table: wp.array(dtype=wp.vec4)  # colour map rows (x, r, g, b)
    table_count: int
    inv_scale: float  # 1 / (k sigma)
    light_dir: wp.vec3
    light_intensity: float
    light_ambient: float
    background: wp.vec3
    weight: float  # 1 / spp
    bump: float  # b in n' = normalize(n - b grad_s v); 0: the mesh's normals


@wp.struct
class PixelSums:
    """Per-pixel sums over the samples of a render (the film)."""

    color: wp.array(dtype=wp.vec3)
    value: wp.array(dtype=wp.float32)
    depth: wp.array(dtype=wp.float32)
    normal: wp.array(dtype=wp.vec3)
    hits: wp.array(dtype=wp.float32)


SUM_FIELDS = _runtime.struct_fields(PixelSums)


@wp.struct
class PixelImages:
    """The images `resolve` makes of the sums, one entry per pixel."""

    value: wp.array(dtype=wp.float32)  # mean over the samples that hit (else 0)
    depth: wp.array(dtype=wp.float32)  # mean over the samples that hit (else inf)
    normal: wp.array(dtype=wp.vec3)  # the normalised sum (else 0)
    mask: wp.array(dtype=wp.float32)  # the fraction of samples that hit


# ---------------------------------------------------------------------------------------
# helpers


@wp.func
def shade_colormap(table: wp.array(dtype=wp.vec4), count: int, x: float) -> wp.vec3:
    first = table[0]
    if x <= first[0]:
        return wp.vec3(first[1], first[2], first[3])
    for i in range(1, count):
        hi = table[i]
        if x <= hi[0]:
            lo = table[i - 1]
            a = (x - lo[0]) / (hi[0] - lo[0])
            return wp.lerp(wp.vec3(lo[1], lo[2], lo[3]), wp.vec3(hi[1], hi[2], hi[3]), a)
    last = table[count - 1]
    return wp.vec3(last[1], last[2], last[3])


@wp.func
def shade_uv_gradient(g: wp.vec2, dpdx: wp.vec3, dpdy: wp.vec3, duvdx: wp.vec2, duvdy: wp.vec2):
    # the tangent vector G in span(dp/dx, dp/dy) with G . dp/dx = g . duv/dx and
    # G . dp/dy = g . duv/dy: the surface gradient of v(uv(p))
    a00 = wp.dot(dpdx, dpdx)
    a01 = wp.dot(dpdx, dpdy)
    a11 = wp.dot(dpdy, dpdy)
    det = a00 * a11 - a01 * a01
    if det <= 1.0e-12 * a00 * a11:  # no tangent plane (degenerate derivatives)
        return wp.vec3(0.0)
    rx = wp.dot(g, duvdx)
    ry = wp.dot(g, duvdy)
    return ((a11 * rx - a01 * ry) * dpdx + (a00 * ry - a01 * rx) * dpdy) / det


@wp.func
def shade_byte(c: float) -> wp.uint8:
    # round(clamp(c, 0, 1) 255), halfway cases to even (numpy's round)
    return wp.uint8(int(wp.rint(wp.clamp(c, 0.0, 1.0) * 255.0)))


# ---------------------------------------------------------------------------------------
# kernels


def shade_gradient_kernel(dim: int):
    """The world surface gradient of each hit, scattered to its pixel: dim 3, the solid
    noise's 3D gradient projected on the hit's tangent plane; dim 2, the surface noise's 2
    components in the frame (t1, t2) of the normal it was given."""
    vec = wp.vec3 if dim == 3 else wp.vec2

    def kernel(
        hit: HitPoints,
        hit_g: wp.array(dtype=vec),
        # outputs
        pixel_gradient: wp.array(dtype=wp.vec3),
    ):
        tid = wp.tid()
        g = vec(hit_g[tid])  # (every type named in the body: closures)
        if wp.static(dim == 2):
            t1, t2 = tangent_basis(wp.normalize(hit.n[tid]))
            pixel_gradient[hit.pixel[tid]] = g[0] * t1 + g[1] * t2
        else:
            n = hit.n[tid]
            pixel_gradient[hit.pixel[tid]] = g - wp.dot(g, n) * n

    return wp.kernel(kernel, name=f"shade_gradient_{'solid' if dim == 3 else 'surface'}_kernel")


shade_gradient_solid_kernel = shade_gradient_kernel(3)
shade_gradient_surface_kernel = shade_gradient_kernel(2)


@wp.kernel
def shade_gradient_uv_kernel(
    hit: HitPoints,
    hit_g: wp.array(dtype=wp.vec2),
    ctx: TextureContext,
    # outputs
    pixel_gradient: wp.array(dtype=wp.vec3),
):
    # the planar noise's (d/du, d/dv) through the pixel's derivatives onto the surface
    tid = wp.tid()
    k = hit.pixel[tid]
    g = shade_uv_gradient(hit_g[tid], ctx.dpdx[k], ctx.dpdy[k], ctx.duvdx[k], ctx.duvdy[k])
    pixel_gradient[k] = g


@wp.kernel
def shade_kernel(
    ctx: TextureContext,
    hit_value: wp.array(dtype=wp.float32),
    hit_gradient: wp.array(dtype=wp.vec3),
    sh: Shading,
    # outputs
    film: PixelSums,
):
    # accumulates one sample per pixel; `resolve_kernel` divides by the hit count
    tid = wp.tid()
    if ctx.mask[tid] == 0:
        film.color[tid] = film.color[tid] + sh.weight * sh.background
        return
    n = ctx.n[tid]
    if sh.bump != 0.0:
        n = wp.normalize(n - sh.bump * hit_gradient[tid])
    albedo = shade_colormap(sh.table, sh.table_count, hit_value[tid] * sh.inv_scale)
    shade = sh.light_ambient + sh.light_intensity * wp.max(0.0, wp.dot(n, sh.light_dir))
    film.color[tid] = film.color[tid] + sh.weight * shade * albedo
    film.value[tid] = film.value[tid] + hit_value[tid]
    film.depth[tid] = film.depth[tid] + ctx.depth[tid]
    film.normal[tid] = film.normal[tid] + n
    film.hits[tid] = film.hits[tid] + 1.0


@wp.kernel
def resolve_kernel(
    film: PixelSums,
    spp: float,
    # outputs
    pixel: PixelImages,
):
    # means over the samples that hit; background: value 0, depth inf, normal 0
    tid = wp.tid()
    hits = film.hits[tid]
    value = float(0.0)
    depth = float(wp.inf)
    if hits > 0.0:
        value = film.value[tid] / hits
        depth = film.depth[tid] / hits
    n = film.normal[tid]
    length = wp.length(n)
    normal = wp.vec3(0.0)
    if length > 0.0:
        normal = n / length
    pixel.value[tid] = value
    pixel.depth[tid] = depth
    pixel.normal[tid] = normal
    pixel.mask[tid] = hits / spp


@wp.kernel
def quantize8_kernel(
    color: wp.array(dtype=wp.vec3),
    # outputs
    rgb: wp.array(dtype=wp.uint8),
):
    tid = wp.tid()
    c = color[tid]
    rgb[3 * tid + 0] = shade_byte(c[0])
    rgb[3 * tid + 1] = shade_byte(c[1])
    rgb[3 * tid + 2] = shade_byte(c[2])


# ---------------------------------------------------------------------------------------
# host side


def load(device=None) -> None:
    """Compile and load the shading kernels once for `device`."""
    _runtime.load_modules([sys.modules[__name__]], _runtime.resolve_device(device))


def shading(
    colormap: Colormap,
    light: Light,
    background,
    sigma: float,
    spp: int,
    device: str,
    bump: float = 0.0,
) -> Shading:
    """The Shading struct of a render: noise values are mapped by x = v / (scale sigma),
    normals bumped by `bump` (0: not)."""
    sh = Shading()
    sh.table = wp.array(colormap.table(), dtype=wp.vec4, device=device)
    sh.table_count = len(colormap.stops)
    sh.inv_scale = 1.0 / (colormap.scale * sigma)
    sh.light_dir = wp.vec3(*light.direction)
    sh.light_intensity = light.intensity
    sh.light_ambient = light.ambient
    sh.background = wp.vec3(*background)
    sh.weight = 1.0 / spp
    sh.bump = float(bump)
    return sh


def pixel_sums(n: int, device: str) -> PixelSums:
    """Zeroed sums for n pixels."""
    return _runtime.struct_arrays(PixelSums, n, device, wp.zeros)


def sums_slice(film: PixelSums, start: int, stop: int) -> PixelSums:
    """Pixels start..stop of `film` (views): a tile's, or one CPU chunk's."""
    return _runtime.struct_slice(PixelSums, film, start, stop)


def shade(
    ctx: TextureContext,
    hit_value,
    sh: Shading,
    film: PixelSums,
    device: str,
    hit_gradient=None,
) -> None:
    """Add one sample per pixel (the texture contexts and noise values of a pass, and with
    a bump the per-pixel surface gradients of `surface_gradients`)."""
    if hit_gradient is None:
        if sh.bump != 0.0:
            # the render passes them whenever it bumps: their absence is a bug
            raise RuntimeError("bump: a bumped shading needs the surface gradients")
        hit_gradient = wp.zeros(1, dtype=wp.vec3, device=device)  # unread placeholder

    def args(start: int, stop: int):
        grad = hit_gradient if hit_gradient.shape[0] == 1 else hit_gradient[start:stop]
        inputs = [context_slice(ctx, start, stop), hit_value[start:stop], grad, sh]
        return inputs, [sums_slice(film, start, stop)]

    _runtime.launch_split(shade_kernel, ctx.mask.shape[0], args, device)


def surface_gradients(mode: str, hit: HitPoints, hit_g, ctx: TextureContext, device: str):
    """Per-pixel world surface gradients grad_s v (n,) vec3 of one pass (zero off the
    hits) from the core's "gradient" output at the compacted hits (`raycast.gather_hits`).

    mode : the render's mode; hit_g : vec3 (solid) or vec2 (surface: in the frame (t1, t2)
    of hit.n; uv: d/du, d/dv) per hit.
    """
    out = wp.zeros(ctx.mask.shape[0], dtype=wp.vec3, device=device)
    count = hit.pixel.shape[0]
    if mode == "solid":
        inputs = [hit, hit_g]
        kernel = shade_gradient_solid_kernel
    elif mode == "surface":
        inputs = [hit, hit_g]
        kernel = shade_gradient_surface_kernel
    else:
        inputs = [hit, hit_g, ctx]
        kernel = shade_gradient_uv_kernel
    wp.launch(kernel, dim=count, inputs=inputs, outputs=[out], device=device)
    return out


def resolve(film: PixelSums, spp: int, device: str) -> dict:
    """The images of the sums, on the device: value, depth, mask (n,), normal (n,) vec3."""
    n = film.hits.shape[0]
    images = _runtime.struct_arrays(PixelImages, n, device)

    def args(start: int, stop: int):
        inputs = [sums_slice(film, start, stop), float(spp)]
        return inputs, [_runtime.struct_slice(PixelImages, images, start, stop)]

    _runtime.launch_split(resolve_kernel, n, args, device)
    return {name: getattr(images, name) for name in PixelImages.vars}


def quantize8(color, device: str):
    """8-bit RGB of linear colours (n,) vec3 on the device: (3 n,) uint8 (formats.quantize)."""
    n = color.shape[0]
    rgb = wp.empty(3 * n, dtype=wp.uint8, device=device)

    def args(start: int, stop: int):
        return [color[start:stop]], [rgb[3 * start : 3 * stop]]

    load(device)
    _runtime.launch_split(quantize8_kernel, n, args, device)
    return rgb


def resolve_reference(sums: dict, spp: int) -> dict[str, np.ndarray]:
    """numpy twin of `resolve_kernel` on host sums (color, value, depth, normal, hits)."""
    hits = sums["hits"]
    covered = hits > 0
    safe = np.where(covered, hits, 1.0)
    normal = sums["normal"]
    lengths = np.linalg.norm(normal, axis=1, keepdims=True)
    return {
        "value": np.where(covered, sums["value"] / safe, 0.0).astype(np.float32),
        "depth": np.where(covered, sums["depth"] / safe, np.inf).astype(np.float32),
        "normal": np.where(lengths > 0, normal / np.where(lengths > 0, lengths, 1.0), 0.0).astype(
            np.float32
        ),
        "mask": (hits / spp).astype(np.float32),
    }


def colorize(values, sigma: float, colormap: Colormap | None = None) -> np.ndarray:
    """Colormap of raw noise values: numpy twin of the shading kernel's lookup.

    values : (...) float; sigma : the noise's standard deviation. Returns (..., 3) float32.
    """
    cm = colormap or Colormap()
    t = cm.table().astype(np.float64)
    x = np.asarray(values, dtype=np.float64) / (cm.scale * sigma)
    return np.stack([np.interp(x, t[:, 0], t[:, 1 + c]) for c in range(3)], -1).astype(np.float32)


__all__ = [
    "Colormap",
    "Light",
    "PixelImages",
    "PixelSums",
    "Shading",
    "colorize",
    "pixel_sums",
    "quantize8",
    "resolve",
    "resolve_reference",
    "shade",
    "shading",
    "surface_gradients",
]

"""Renders of a mesh wearing noise: the stages of `raycast` put together (pbrt-v4's
integrator loop over camera, sampler, intersection and texture).

Per tile of whole rows and per sample: film positions (`film`), rays cast to texture
contexts (`raycast`), the hits compacted and handed to the noise's `launch` with their
footprints J = sigma [dp/dx, dp/dy] (`warp_kernels.noise.Noise`; Gabor noise filters each
kernel analytically with it, Eqn 16), and one sample shaded into the pixel sums
(`shading`). The sums are resolved on the device; a `RenderResult` copies an image to the
host only when it is read, and `rgb8()` copies only the 8-bit colour.

With spp > 1 the film positions are drawn from a Gaussian around the pixel centre. For the
unfiltered noise that Gaussian is the whole pixel filter (sigma 0.5 px), so the average
converges to the 1-sample filtered render. Filtered samples split it: positions with sigma
0.5/sqrt(2) and each sample filtered with 0.5/sqrt(2), whose convolution is again the
sigma 0.5 filter, so every (spp, filtered) pair converges to the same image while more
samples refine silhouettes.

A `bump` strength b shades the normal of the surface moved by b v along n (`shading`):
each pass then also launches the noise's "gradient" output at the hits, filtered with the
same footprints as the value, so the bump is filtered the way the colour is.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import warp as wp

from . import _runtime, coherence, raycast
from .args import ArgumentError, as_float, check_int, check_seed, check_vec3
from .camera import Camera, frame_mesh
from .film import PIXEL_SIGMA, film_positions
from .interaction import TextureContext, context_empty
from .mesh import RayMesh
from .noise import EvalContext, check_noise
from .raycast import MAX_SPP
from .shading import (
    Colormap,
    Light,
    PixelSums,
    pixel_sums,
    quantize8,
    resolve,
    shade,
    shading,
    sums_slice,
    surface_gradients,
)

MODES = ("surface", "solid", "uv")
NOISE_MODE = {"surface": "surface", "solid": "solid", "uv": "planar"}


class RenderResult:
    """One render. Background pixels: color = background, value 0, depth inf, normal 0.

    color : (H, W, 3) float32, linear in [0, 1] for colormaps in [0, 1]
    value : (H, W) float32, raw noise value (mean over the samples that hit)
    depth : (H, W) float32, camera-space z of the hit (distance along the view axis)
    normal : (H, W, 3) float32, world-space shading normal facing the camera
    mask : (H, W) float32, fraction of samples that hit the mesh
    timings : seconds per stage: bvh_build, ray_cast, noise, shade (resolve included), total
    camera : the camera used (the automatic one when none was given)

    The images stay on the render's device until read: each is copied to the host on its
    first access, so a PNG needs only `rgb8()` and the AOVs move only when asked for.
    """

    def __init__(self, film: PixelSums, images: dict, width: int, height: int, timings, camera):
        self._device = {"color": film.color, **images}
        self._host: dict[str, np.ndarray] = {}
        self._shape = (height, width)
        self.timings = timings
        self.camera = camera

    def _image(self, name: str) -> np.ndarray:
        if name not in self._host:
            arr = self._device[name].numpy()
            self._host[name] = arr.reshape(*self._shape, *arr.shape[1:])
        return self._host[name]

    color = property(lambda self: self._image("color"))
    value = property(lambda self: self._image("value"))
    depth = property(lambda self: self._image("depth"))
    normal = property(lambda self: self._image("normal"))
    mask = property(lambda self: self._image("mask"))

    def rgb8(self) -> np.ndarray:
        """(H, W, 3) uint8: round(clamp(color, 0, 1) 255), quantised on the device."""
        color = self._device["color"]
        return quantize8(color, str(color.device)).numpy().reshape(*self._shape, 3)


def load(device=None) -> None:
    """Compile and load every render stage's kernels (and the noises') once for `device`."""
    from . import film, fractal, gabor, mapping, mesh, perlin, shading, wavelet

    dev = _runtime.resolve_device(device)
    modules = [raycast, mesh, film, shading, *gabor.warp_modules(dev), fractal, mapping]
    modules += [perlin, wavelet]
    _runtime.load_modules(modules, dev)


def noise_sigma(noise, mode: str) -> float:
    """The standard deviation of the unfiltered noise of a render mode, with the truncation
    loss of Gabor kernels (`Noise.variance(mode, truncated=True)`)."""
    return math.sqrt(noise.variance(NOISE_MODE[mode], truncated=True))


def render(
    vertices,
    faces,
    noise,
    camera: Camera | None = None,
    *,
    vertex_normals=None,
    uvs=None,
    device=None,
    **options,
) -> RenderResult:
    """Render a mesh wearing noise: builds the BVH, then `render_mesh` with `options`
    (mode, spp, colormap, light, background, filtered, seed, progress, bump: see there).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    noise : a `warp_kernels.noise.Noise` (GaborNoise, Fractal, PerlinNoise, WaveletNoise,
        MappedNoise), evaluated on the device through its `launch`
    camera : Camera, optional; None frames the mesh's bounding box (`camera.frame_mesh`)
    vertex_normals : (V, 3) float, optional: smooth shading normals
    uvs : (V, 2) float, optional: texture coordinates (mode "uv" needs them)

    Returns
    -------
    RenderResult (color (H, W, 3), value, depth, mask (H, W), normal (H, W, 3), timings)
    """
    mesh = RayMesh(vertices, faces, vertex_normals, uvs, device=device)
    result = render_mesh(mesh, noise, camera, **options)
    result.timings["bvh_build"] = mesh.build_seconds
    result.timings["total"] += mesh.build_seconds
    return result


def render_mesh(
    mesh: RayMesh,
    noise,
    camera: Camera | None = None,
    mode: str = "surface",
    spp: int = 1,
    colormap: Colormap | None = None,
    light: Light | None = None,
    background=(1.0, 1.0, 1.0),
    filtered: bool = True,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    tile_pixels: int | None = None,
    bump: float | None = None,
) -> RenderResult:
    """Render a `RayMesh`; its BVH is built first when it is not yet (`RayMesh.build`, timed
    in its `build_seconds`, not in these timings).

    Parameters
    ----------
    mesh : RayMesh (vertices, faces, optional smooth normals and uvs, on its device)
    noise, camera : as for `render`
    mode : {"surface", "solid", "uv"}; "uv" needs the mesh's uvs and evaluates planar
        noise in uv
    spp : samples per pixel (Gaussian film positions; see the module docstring)
    colormap, light, background : the shading (`shading.Colormap`, `shading.Light`, RGB)
    filtered : False evaluates the unfiltered noise (A/B comparisons)
    seed : the film positions' random stream
    progress : called as progress(done, total) after each tile pass; raise from it to cancel
    tile_pixels : pixels a pass (default: the whole image on CUDA, 2^18 on the CPU)
    bump : b, optional: shade with the normals normalize(n - b grad_s v) of the surface
        moved by b v along n (None or 0: the mesh's normals; needs a noise with the
        "gradient" output)

    Returns
    -------
    RenderResult (color (H, W, 3), value, depth, mask (H, W), normal (H, W, 3), timings)
    """
    if mode not in MODES:
        raise ArgumentError("mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
    if mode == "uv" and not mesh.has_uvs:
        raise ArgumentError("uvs", "mode 'uv' needs texture coordinates")
    check_noise(noise)
    spp = check_int("spp", spp, 1, MAX_SPP)
    check_seed(seed)
    if bump is not None:
        bump = as_float("bump", bump)
        if not math.isfinite(bump):
            raise ArgumentError("bump", f"must be finite, got {bump!r}")
    bumped = bool(bump)
    cam = camera if camera is not None else frame_mesh(mesh.vertices_np)
    if not isinstance(cam, Camera):
        raise ArgumentError("camera", "expected a Camera")
    cm = colormap if colormap is not None else Colormap()
    lt = light if light is not None else Light()
    bg = check_vec3("background", background)
    dev = mesh.device
    load(dev)
    mesh.build()

    t_start = time.perf_counter()
    timings = {"bvh_build": 0.0, "ray_cast": 0.0, "noise": 0.0, "shade": 0.0}
    width, height = cam.width, cam.height
    n_pix = width * height
    if tile_pixels is None:
        tile_pixels = n_pix if not dev.startswith("cpu") else 1 << 18
    tile_pixels = max(width, (tile_pixels // width) * width)  # whole rows
    # filtered samples split the pixel filter between positions and footprints
    split = filtered and spp > 1
    pos_sigma = PIXEL_SIGMA / math.sqrt(2.0) if split else PIXEL_SIGMA
    fp_sigma = PIXEL_SIGMA / math.sqrt(2.0) if split else PIXEL_SIGMA
    sh = shading(cm, lt, bg, noise_sigma(noise, mode), spp, dev, bump if bumped else 0.0)
    cam_params = cam.params()
    film = pixel_sums(n_pix, dev)
    tiles = range(0, n_pix, tile_pixels)
    total_passes, done = len(tiles) * spp, 0
    for first in tiles:
        stop = min(n_pix, first + tile_pixels)
        tile = sums_slice(film, first, stop)
        ctx = context_empty(stop - first, dev)
        for s in range(spp):
            t0 = time.perf_counter()
            p_film = film_positions(cam, first, stop - first, s, spp, pos_sigma, seed, dev)
            raycast.cast(mesh.geometry, cam_params, p_film, ctx, dev)
            t1 = time.perf_counter()
            gradient = None
            if bumped:
                values, gradient = noise_at_hits(noise, mode, ctx, filtered, fp_sigma, dev, True)
            else:
                values = noise_at_hits(noise, mode, ctx, filtered, fp_sigma, dev)
            t2 = time.perf_counter()
            shade(ctx, values, sh, tile, dev, gradient)
            t3 = time.perf_counter()
            timings["ray_cast"] += t1 - t0
            timings["noise"] += t2 - t1
            timings["shade"] += t3 - t2
            done += 1
            if progress is not None:
                progress(done, total_passes)

    t0 = time.perf_counter()
    images = resolve(film, spp, dev)
    wp.synchronize_device(dev)
    timings["shade"] += time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    return RenderResult(film, images, width, height, timings, cam)


def noise_at_hits(
    noise,
    mode: str,
    ctx: TextureContext,
    filtered: bool,
    sigma_px: float,
    dev,
    gradient: bool = False,
):
    """Noise values at the hits of one pass, scattered back to a per-pixel Warp array;
    with `gradient`, (values, per-pixel world surface gradients (vec3,
    `shading.surface_gradients`)).

    Hits are compacted (`raycast.gather_hits`), evaluated through the noise's `launch` and
    scattered on the device, so no per-pixel array crosses to the host (one count does).
    """
    full = wp.zeros(ctx.mask.shape[0], dtype=wp.float32, device=dev)
    hit = raycast.gather_hits(ctx, sigma_px, dev)
    if hit is None:
        if gradient:
            return full, wp.zeros(ctx.mask.shape[0], dtype=wp.vec3, device=dev)
        return full
    if mode == "uv":
        fp = (hit.juv_u, hit.juv_v) if filtered else (None, None)
        at = EvalContext(hit.uv, None, *fp, mode="planar", device=dev)
    else:
        fp = (hit.ju, hit.jv) if filtered else (None, None)
        normals = hit.n if mode == "surface" else None
        at = EvalContext(hit.p, normals, *fp, mode=mode, device=dev)
    # the hits are in screen order: neighbouring threads shade neighbouring points already
    with coherence.coherent_points():
        v = noise.launch(at)
        g = noise.launch(at.replace(output="gradient")) if gradient else None
    coherence.scatter(v, hit.pixel, full, dev)  # full[pixel] = v
    if not gradient:
        return full
    return full, surface_gradients(mode, hit, g, ctx, dev)


__all__ = ["MAX_SPP", "MODES", "RenderResult", "load", "noise_at_hits", "noise_sigma", "render"]

"""Ray-cast renders of a mesh wearing filtered Gabor noise, with ray differentials.

Each pixel's camera ray is cast against a `wp.Mesh` BVH (`wp.mesh_query_ray`). At the hit
the ray and its one-pixel offset rays (pbrt-v4 `RayDifferential`) are reduced to a texture
context (pbrt-v4 `SurfaceInteraction::ComputeDifferentials`): p, n, dpdx, dpdy, uv and
dudx..dvdy. pbrt intersects the offset rays with the tangent plane at p; we take the
derivative of that same construction,

    dp/dx = do + t dd + dt d,   dt = -(n . do + t n . dd) / (n . d),

with (do, dd) the offset ray minus the ray, which is what the finite difference tends to
and is exact for a plane. The pixel filter is a Gaussian of sigma 0.5 pixel, so the noise
footprint is J = 0.5 [dp/dx, dp/dy] (columns = 1-sigma axes, Sigma_f = J J^T), handed to
the noise's `launch` (`warp_kernels.noise.Noise`); Gabor noise filters each kernel
analytically with it (Eqn 16).

With spp > 1 the film positions are drawn from a Gaussian around the pixel centre. For the
unfiltered noise that Gaussian is the whole pixel filter (sigma 0.5 px), so the average
converges to the 1-sample filtered render. Filtered samples split it: positions with sigma
0.5/sqrt(2) and each sample filtered with 0.5/sqrt(2), whose convolution is again the
sigma 0.5 filter, so every (spp, filtered) pair converges to the same image while more
samples refine silhouettes.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from . import _runtime
from .camera import Camera, CameraParams, camera_ray_direction, frame_mesh
from .noise import check_noise

# no adjoints: nothing here is differentiated (faster compiles, import order irrelevant)
wp.set_module_options({"enable_backward": False})

MODES = ("surface", "solid", "uv")
NOISE_MODE = {"surface": "surface", "solid": "solid", "uv": "planar"}
PIXEL_SIGMA = 0.5  # the Gaussian pixel filter, in pixels
MAX_SPP = 4096
# a derivative longer than this many scene diagonals is clamped: the noise is fully
# filtered long before, and it keeps grazing hits finite
MAX_DERIVATIVE_DIAGONALS = 1.0e3
MAX_COORDINATE = 1.0e12  # float32 kernels square lengths: keep them far from overflow
PLASTIC = 1.32471795724474602596  # R2 low-discrepancy sequence (Roberts 2018)
R2_ALPHA0 = wp.constant(1.0 / PLASTIC)
R2_ALPHA1 = wp.constant(1.0 / PLASTIC**2)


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
            raise ValueError("colormap.stops: expected a list of (x, [r, g, b])") from exc
        if arr.ndim != 2 or arr.shape[1] != 4 or len(arr) < 2:
            raise ValueError("colormap.stops: need at least two (x, [r, g, b]) stops")
        if not np.all(np.isfinite(arr)) or np.any(np.diff(arr[:, 0]) <= 0):
            raise ValueError("colormap.stops: positions must be finite and strictly increasing")
        scale = float(self.scale)
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"colormap.scale: must be finite and positive, got {self.scale!r}")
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
            raise ValueError("light: direction must be 3 numbers, the rest numbers") from exc
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
            raise ValueError("light.direction: must be 3 finite numbers, not all zero")
        if not all(math.isfinite(v) and v >= 0 for v in vals):
            raise ValueError("light.intensity, light.ambient: must be finite and >= 0")
        object.__setattr__(self, "direction", tuple((d / np.linalg.norm(d)).tolist()))
        object.__setattr__(self, "intensity", vals[0])
        object.__setattr__(self, "ambient", vals[1])


@dataclass
class RenderResult:
    """One render. Background pixels: color = background, value 0, depth inf, normal 0.

    color : (H, W, 3) float32, linear in [0, 1] for colormaps in [0, 1]
    value : (H, W) float32, raw noise value (mean over the samples that hit)
    depth : (H, W) float32, camera-space z of the hit (distance along the view axis)
    normal : (H, W, 3) float32, world-space shading normal facing the camera
    mask : (H, W) float32, fraction of samples that hit the mesh
    timings : seconds per stage: bvh_build, ray_cast, noise, shade, total
    camera : the camera used (the automatic one when none was given)
    """

    color: np.ndarray
    value: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    mask: np.ndarray
    timings: dict = field(default_factory=dict)
    camera: Camera | None = None


# ---------------------------------------------------------------------------------------
# helpers


@wp.func
def ray_transfer(o: wp.vec3, d: wp.vec3, do: wp.vec3, dd: wp.vec3, t: float, n: wp.vec3) -> wp.vec3:
    # dp of the tangent-plane hit for the ray change (do, dd): do + t dd + dt d
    nd = wp.dot(n, d)
    if nd == 0.0:
        return wp.vec3(0.0)
    dt = -(wp.dot(n, do) + t * wp.dot(n, dd)) / nd
    return do + t * dd + dt * d


@wp.func
def ray_sanitize(v: wp.vec3, max_len: float) -> wp.vec3:
    # non-finite derivatives become zero, huge ones are clamped
    if not (wp.isfinite(v[0]) and wp.isfinite(v[1]) and wp.isfinite(v[2])):
        return wp.vec3(0.0)
    ln = wp.length(v)
    if ln > max_len:
        return v * (max_len / ln)
    return v


@wp.func
def ray_sanitize2(v: wp.vec2, max_len: float) -> wp.vec2:
    if not (wp.isfinite(v[0]) and wp.isfinite(v[1])):
        return wp.vec2(0.0)
    ln = wp.length(v)
    if ln > max_len:
        return v * (max_len / ln)
    return v


@wp.func
def ray_bary_delta(e0: wp.vec3, e1: wp.vec3, dp: wp.vec3) -> wp.vec2:
    # least-squares (db0, db1) with dp = db0 e0 + db1 e1 (dp lies in the triangle's plane)
    a00 = wp.dot(e0, e0)
    a01 = wp.dot(e0, e1)
    a11 = wp.dot(e1, e1)
    det = a00 * a11 - a01 * a01
    if det <= 0.0:
        return wp.vec2(0.0)
    b0 = wp.dot(e0, dp)
    b1 = wp.dot(e1, dp)
    return wp.vec2(a11 * b0 - a01 * b1, a00 * b1 - a01 * b0) / det


@wp.func
def ray_hash(v: wp.uint32) -> wp.uint32:
    # PCG output permutation (Jarzynski & Olano 2020); `film_hash` is its numpy twin
    state = v * wp.uint32(747796405) + (wp.uint32(0) - wp.uint32(1403630843))  # 2891336453 mod 2^32
    word = ((state >> ((state >> wp.uint32(28)) + wp.uint32(4))) ^ state) * wp.uint32(277803737)
    return (word >> wp.uint32(22)) ^ word


@wp.func
def ray_unit(h: wp.uint32) -> float:
    # the top 24 bits as a float in [0, 1)
    return float(h >> wp.uint32(8)) * (1.0 / 16777216.0)


@wp.func
def ray_film_offset(pixel: int, sample: int, key: wp.uint32, sigma: float) -> wp.vec2:
    # a rotated R2 point (Cranley-Patterson, per pixel), Box-Muller to N(0, sigma^2)
    h0 = ray_hash(wp.uint32(pixel) ^ key)
    h1 = ray_hash(h0)
    k = float(sample) + 0.5
    u0 = ray_unit(h0) + k * R2_ALPHA0
    u1 = ray_unit(h1) + k * R2_ALPHA1
    u0 = u0 - wp.floor(u0)
    u1 = u1 - wp.floor(u1)
    r = sigma * wp.sqrt(-2.0 * wp.log(wp.max(1.0 - u0, 1.0e-7)))
    theta = 2.0 * wp.pi * u1
    return wp.vec2(r * wp.cos(theta), r * wp.sin(theta))


@wp.func
def ray_colormap(table: wp.array(dtype=wp.vec4), count: int, x: float) -> wp.vec3:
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


# ---------------------------------------------------------------------------------------
# kernels


@wp.kernel
def ray_film_kernel(
    first: int,
    width: int,
    sample: int,
    jitter: int,
    key: wp.uint32,
    sigma: float,
    # outputs
    p_film: wp.array(dtype=wp.vec2),
):
    # film position of one pixel's sample: the centre, or a Gaussian offset from it
    tid = wp.tid()
    pixel = first + tid
    centre = wp.vec2(float(pixel % width) + 0.5, float(pixel // width) + 0.5)
    offset = wp.vec2(0.0)
    if jitter != 0:
        offset = ray_film_offset(pixel, sample, key, sigma)
    p_film[tid] = centre + offset


@wp.kernel
def ray_cast_kernel(
    p_film: wp.array(dtype=wp.vec2),
    mesh: wp.uint64,
    vertices: wp.array(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    vertex_normals: wp.array(dtype=wp.vec3),
    has_normals: int,
    vertex_uvs: wp.array(dtype=wp.vec2),
    has_uvs: int,
    cam: CameraParams,
    max_deriv: float,
    # outputs
    hit_mask: wp.array(dtype=wp.int32),
    hit_p: wp.array(dtype=wp.vec3),
    hit_n: wp.array(dtype=wp.vec3),
    hit_dpdx: wp.array(dtype=wp.vec3),
    hit_dpdy: wp.array(dtype=wp.vec3),
    hit_uv: wp.array(dtype=wp.vec2),
    hit_duvdx: wp.array(dtype=wp.vec2),
    hit_duvdy: wp.array(dtype=wp.vec2),
    hit_depth: wp.array(dtype=wp.float32),
):
    tid = wp.tid()
    o = cam.origin
    d = camera_ray_direction(cam, p_film[tid])
    q = wp.mesh_query_ray(mesh, o, d, 1.0e30)
    if not q.result:
        hit_mask[tid] = 0
        hit_p[tid] = wp.vec3(0.0)
        hit_n[tid] = wp.vec3(0.0)
        hit_dpdx[tid] = wp.vec3(0.0)
        hit_dpdy[tid] = wp.vec3(0.0)
        hit_uv[tid] = wp.vec2(0.0)
        hit_duvdx[tid] = wp.vec2(0.0)
        hit_duvdy[tid] = wp.vec2(0.0)
        hit_depth[tid] = wp.inf
        return
    tri = faces[q.face]
    b = wp.vec3(q.u, q.v, 1.0 - q.u - q.v)  # weights of the face's vertices 0, 1, 2
    p = o + q.t * d
    # geometric normal facing the viewer; the shading normal on its side
    ng = q.normal
    if wp.dot(ng, d) > 0.0:
        ng = -ng
    ns = ng
    if has_normals != 0:
        ni = (
            b[0] * vertex_normals[tri[0]]
            + b[1] * vertex_normals[tri[1]]
            + b[2] * vertex_normals[tri[2]]
        )
        if wp.length(ni) > 0.0:
            ns = wp.normalize(ni)
            if wp.dot(ns, ng) < 0.0:
                ns = -ns
    # ray differentials onto the tangent plane (pinhole: the offset rays share the origin)
    dpdx = ray_sanitize(ray_transfer(o, d, wp.vec3(0.0), cam.d_dx, q.t, ng), max_deriv)
    dpdy = ray_sanitize(ray_transfer(o, d, wp.vec3(0.0), cam.d_dy, q.t, ng), max_deriv)
    uv = wp.vec2(0.0)
    duvdx = wp.vec2(0.0)
    duvdy = wp.vec2(0.0)
    if has_uvs != 0:
        p2 = vertices[tri[2]]
        e0 = vertices[tri[0]] - p2
        e1 = vertices[tri[1]] - p2
        uv2 = vertex_uvs[tri[2]]
        f0 = vertex_uvs[tri[0]] - uv2
        f1 = vertex_uvs[tri[1]] - uv2
        uv = uv2 + b[0] * f0 + b[1] * f1
        bx = ray_bary_delta(e0, e1, dpdx)
        by = ray_bary_delta(e0, e1, dpdy)
        duvdx = ray_sanitize2(bx[0] * f0 + bx[1] * f1, 1.0e8)
        duvdy = ray_sanitize2(by[0] * f0 + by[1] * f1, 1.0e8)
    hit_mask[tid] = 1
    hit_p[tid] = p
    hit_n[tid] = ns
    hit_dpdx[tid] = dpdx
    hit_dpdy[tid] = dpdy
    hit_uv[tid] = uv
    hit_duvdx[tid] = duvdx
    hit_duvdy[tid] = duvdy
    hit_depth[tid] = q.t


@wp.kernel
def ray_shade_kernel(
    hit_mask: wp.array(dtype=wp.int32),
    hit_value: wp.array(dtype=wp.float32),
    hit_n: wp.array(dtype=wp.vec3),
    hit_depth: wp.array(dtype=wp.float32),
    table: wp.array(dtype=wp.vec4),
    table_count: int,
    inv_scale: float,
    light_dir: wp.vec3,
    light_intensity: float,
    light_ambient: float,
    background: wp.vec3,
    weight: float,
    # outputs
    pixel_color: wp.array(dtype=wp.vec3),
    pixel_value: wp.array(dtype=wp.float32),
    pixel_depth: wp.array(dtype=wp.float32),
    pixel_normal: wp.array(dtype=wp.vec3),
    pixel_hits: wp.array(dtype=wp.float32),
):
    # accumulates one sample per pixel; the host divides by the hit count at the end
    tid = wp.tid()
    if hit_mask[tid] == 0:
        pixel_color[tid] = pixel_color[tid] + weight * background
        return
    n = hit_n[tid]
    albedo = ray_colormap(table, table_count, hit_value[tid] * inv_scale)
    shade = light_ambient + light_intensity * wp.max(0.0, wp.dot(n, light_dir))
    pixel_color[tid] = pixel_color[tid] + weight * shade * albedo
    pixel_value[tid] = pixel_value[tid] + hit_value[tid]
    pixel_depth[tid] = pixel_depth[tid] + hit_depth[tid]
    pixel_normal[tid] = pixel_normal[tid] + n
    pixel_hits[tid] = pixel_hits[tid] + 1.0


# ---------------------------------------------------------------------------------------
# host side


def load(device=None) -> None:
    """Compile and load the ray kernels (and the noises') once for `device`."""
    from . import fractal, gabor, mapping, perlin, wavelet

    dev = _runtime.resolve_device(device)
    _runtime.load_modules([sys.modules[__name__], gabor, fractal, mapping, perlin, wavelet], dev)


def colorize(values, sigma: float, colormap: Colormap | None = None) -> np.ndarray:
    """Colormap of raw noise values: numpy twin of the shading kernel's lookup.

    values : (...) float; sigma : the noise's standard deviation. Returns (..., 3) float32.
    """
    cm = colormap or Colormap()
    t = cm.table().astype(np.float64)
    x = np.asarray(values, dtype=np.float64) / (cm.scale * sigma)
    return np.stack([np.interp(x, t[:, 0], t[:, 1 + c]) for c in range(3)], -1).astype(np.float32)


def noise_sigma(noise, mode: str) -> float:
    """The standard deviation of the unfiltered noise of a render mode, with the truncation
    loss of Gabor kernels (`Noise.variance(mode, truncated=True)`)."""
    return math.sqrt(noise.variance(NOISE_MODE[mode], truncated=True))


def _as_array(name: str, value, tail: int, dtype=np.float64) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name}: not a numeric array") from exc
    if arr.ndim != 2 or arr.shape[1] != tail:
        raise ValueError(f"{name}: expected shape (N, {tail}), got {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return arr


def check_mesh(vertices, faces, vertex_normals=None, uvs=None):
    """Validated float64 vertices (V, 3), int32 faces (F, 3), normals (V, 3), uvs (V, 2)."""
    v = _as_array("vertices", vertices, 3)
    if len(v) < 3:
        raise ValueError(f"vertices: need at least 3, got {len(v)}")
    if np.abs(v).max() > MAX_COORDINATE:
        raise ValueError(f"vertices: coordinates must be within +-{MAX_COORDINATE:g}")
    f_raw = np.asarray(faces)
    if f_raw.dtype.kind not in "iu":
        if f_raw.dtype.kind != "f" or not np.all(np.isfinite(f_raw)) or np.any(f_raw % 1 != 0):
            raise ValueError("faces: must be integer vertex indices")
    f = _as_array("faces", f_raw, 3, np.int64)
    if len(f) == 0:
        raise ValueError("faces: need at least one face")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"faces: indices must be in [0, {len(v) - 1}]")
    n = None
    if vertex_normals is not None:
        n = _as_array("vertex_normals", vertex_normals, 3)
        if len(n) != len(v):
            raise ValueError(f"vertex_normals: expected {len(v)} rows to match vertices")
    uv = None
    if uvs is not None:
        uv = _as_array("uvs", uvs, 2)
        if len(uv) != len(v):
            raise ValueError(f"uvs: expected {len(v)} rows to match vertices")
    return v, f.astype(np.int32), n, uv


class RayMesh:
    """A mesh on a device, with its BVH: build once, render many times.

    vertices : (V, 3) float; faces : (F, 3) int; vertex_normals : (V, 3), optional;
    uvs : (V, 2), optional. `build_seconds` is the BVH build time.
    """

    def __init__(self, vertices, faces, vertex_normals=None, uvs=None, device=None):
        v, f, n, uv = check_mesh(vertices, faces, vertex_normals, uvs)
        self.device = _runtime.resolve_device(device)
        dev = self.device
        self.vertices_np, self.faces_np = v, f
        lo, hi = v.min(axis=0), v.max(axis=0)
        self.diagonal = max(float(np.linalg.norm(hi - lo)), 1e-12)
        self.vertices = wp.array(v.astype(np.float32), dtype=wp.vec3, device=dev)
        self.faces = wp.array(f, dtype=wp.vec3i, device=dev)
        self.has_normals = n is not None
        self.has_uvs = uv is not None
        self.normals = wp.array(
            (n if n is not None else np.zeros((1, 3))).astype(np.float32), dtype=wp.vec3, device=dev
        )
        self.uvs = wp.array(
            (uv if uv is not None else np.zeros((1, 2))).astype(np.float32),
            dtype=wp.vec2,
            device=dev,
        )
        indices = wp.array(f.ravel(), dtype=wp.int32, device=dev)
        wp.synchronize_device(dev)
        start = time.perf_counter()
        self.mesh = wp.Mesh(points=self.vertices, indices=indices)
        wp.synchronize_device(dev)
        self.build_seconds = time.perf_counter() - start


def _check_spp(spp) -> int:
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)):
        raise ValueError(f"spp: must be an integer, got {spp!r}")
    if not 1 <= int(spp) <= MAX_SPP:
        raise ValueError(f"spp: must be in [1, {MAX_SPP}], got {spp!r}")
    return int(spp)


def _check_rgb(name: str, value) -> np.ndarray:
    try:
        c = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be 3 numbers") from exc
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"{name}: must be 3 finite numbers, got {value!r}")
    return c


def film_hash(v) -> np.ndarray:
    """numpy twin of `ray_hash` (PCG output permutation) on uint32 arrays."""
    with np.errstate(over="ignore"):  # uint32 arithmetic wraps, as in the kernel
        state = np.asarray(v, dtype=np.uint32) * np.uint32(747796405) + np.uint32(2891336453)
        shift = (state >> np.uint32(28)) + np.uint32(4)
        word = ((state >> shift) ^ state) * np.uint32(277803737)
        return (word >> np.uint32(22)) ^ word


def film_key(seed: int) -> int:
    """The per-render hash key of the film sampler (any Python int seed)."""
    folded = np.uint32((int(seed) ^ (int(seed) >> 32)) & 0xFFFFFFFF)
    return int(film_hash(folded))


def film_samples(pixels, sample: int, sigma: float, seed: int = 0) -> np.ndarray:
    """Film offsets (n, 2) of sample `sample` of the given pixels: slow twin of the kernel.

    A 2D R2 low-discrepancy sequence (Roberts 2018), rotated per pixel by a hash
    (Cranley-Patterson) and mapped by Box-Muller to N(0, sigma^2 I): the mean over a
    pixel's samples converges faster than with independent draws.
    """
    h0 = film_hash(np.asarray(pixels, dtype=np.uint32) ^ np.uint32(film_key(seed)))
    h1 = film_hash(h0)
    k = sample + 0.5
    u0 = np.mod((h0 >> 8) / 16777216.0 + k / PLASTIC, 1.0)
    u1 = np.mod((h1 >> 8) / 16777216.0 + k / PLASTIC**2, 1.0)
    r = sigma * np.sqrt(-2.0 * np.log(np.maximum(1.0 - u0, 1e-7)))
    return np.stack([r * np.cos(2 * np.pi * u1), r * np.sin(2 * np.pi * u1)], -1)


def film_positions(
    camera: Camera, first: int, n: int, sample: int, spp: int, sigma: float, seed: int, device: str
):
    """(n,) wp.vec2 film positions of pixels first..first+n for one sample, on the device."""
    p_film = wp.empty(n, dtype=wp.vec2, device=device)
    wp.launch(
        ray_film_kernel,
        dim=n,
        inputs=[first, camera.width, sample, int(spp > 1), wp.uint32(film_key(seed)), sigma],
        outputs=[p_film],
        device=device,
    )
    return p_film


def render(
    vertices,
    faces,
    noise,
    camera: Camera | None = None,
    mode: str = "surface",
    spp: int = 1,
    colormap: Colormap | None = None,
    light: Light | None = None,
    background=(1.0, 1.0, 1.0),
    vertex_normals=None,
    uvs=None,
    filtered: bool = True,
    device=None,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> RenderResult:
    """Render a mesh wearing Gabor noise: builds the BVH, then `render_mesh`.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    noise : a `warp_kernels.noise.Noise` (GaborNoise, Fractal, PerlinNoise, WaveletNoise,
        MappedNoise), evaluated on the device through its `launch`
    camera : Camera, optional; None frames the mesh's bounding box (`camera.frame_mesh`)
    mode : {"surface", "solid", "uv"}; "uv" needs `uvs` and evaluates planar noise in uv
    spp : samples per pixel (Gaussian film positions; see the module docstring)
    vertex_normals : (V, 3) float, optional: smooth shading normals
    uvs : (V, 2) float, optional: texture coordinates
    filtered : False evaluates the unfiltered noise (A/B comparisons)
    progress : called as progress(done, total) after each tile pass; raise from it to cancel

    Returns
    -------
    RenderResult (color (H, W, 3), value, depth, mask (H, W), normal (H, W, 3), timings)
    """
    mesh = RayMesh(vertices, faces, vertex_normals, uvs, device=device)
    result = render_mesh(
        mesh, noise, camera, mode, spp, colormap, light, background, filtered, seed, progress
    )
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
) -> RenderResult:
    """Render an already built `RayMesh` (arguments as in `render`)."""
    if mode not in MODES:
        raise ValueError(f"mode: must be one of {', '.join(MODES)}, got {mode!r}")
    if mode == "uv" and not mesh.has_uvs:
        raise ValueError("uvs: mode 'uv' needs texture coordinates")
    check_noise(noise)
    spp = _check_spp(spp)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed: must be an integer, got {seed!r}")
    cam = camera if camera is not None else frame_mesh(mesh.vertices_np)
    if not isinstance(cam, Camera):
        raise ValueError("camera: expected a Camera")
    cm = colormap if colormap is not None else Colormap()
    lt = light if light is not None else Light()
    bg = _check_rgb("background", background)
    dev = mesh.device
    load(dev)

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
    sigma = noise_sigma(noise, mode)
    table = wp.array(cm.table(), dtype=wp.vec4, device=dev)
    shade_args = [
        table,
        len(cm.stops),
        1.0 / (cm.scale * sigma),
        wp.vec3(*lt.direction),
        lt.intensity,
        lt.ambient,
        wp.vec3(*bg),
        1.0 / spp,
    ]
    cam_params = cam.params()
    max_deriv = MAX_DERIVATIVE_DIAGONALS * mesh.diagonal
    geometry = [
        mesh.mesh.id,
        mesh.vertices,
        mesh.faces,
        mesh.normals,
        int(mesh.has_normals),
        mesh.uvs,
        int(mesh.has_uvs),
        cam_params,
        max_deriv,
    ]

    color = np.empty((n_pix, 3), dtype=np.float32)
    value = np.empty(n_pix, dtype=np.float32)
    depth = np.empty(n_pix, dtype=np.float32)
    normal = np.empty((n_pix, 3), dtype=np.float32)
    hits = np.empty(n_pix, dtype=np.float32)
    tiles = range(0, n_pix, tile_pixels)
    total_passes, done = len(tiles) * spp, 0
    for first in tiles:
        stop = min(n_pix, first + tile_pixels)
        n = stop - first
        acc = [
            wp.zeros(n, dtype=wp.vec3, device=dev),
            wp.zeros(n, dtype=wp.float32, device=dev),
            wp.zeros(n, dtype=wp.float32, device=dev),
            wp.zeros(n, dtype=wp.vec3, device=dev),
            wp.zeros(n, dtype=wp.float32, device=dev),
        ]
        ctx = {
            name: wp.empty(n, dtype=dt, device=dev)
            for name, dt in [
                ("mask", wp.int32),
                ("p", wp.vec3),
                ("n", wp.vec3),
                ("dpdx", wp.vec3),
                ("dpdy", wp.vec3),
                ("uv", wp.vec2),
                ("duvdx", wp.vec2),
                ("duvdy", wp.vec2),
                ("depth", wp.float32),
            ]
        }
        for s in range(spp):
            t0 = time.perf_counter()
            p_film = film_positions(cam, first, n, s, spp, pos_sigma, seed, dev)
            _runtime.launch_points(ray_cast_kernel, n, [p_film], geometry, list(ctx.values()), dev)
            t1 = time.perf_counter()
            values = _shade_values(noise, mode, ctx, filtered, fp_sigma, dev)
            t2 = time.perf_counter()
            per_point = [ctx["mask"], values, ctx["n"], ctx["depth"]]
            _runtime.launch_points(ray_shade_kernel, n, per_point, shade_args, acc, dev)
            t3 = time.perf_counter()
            timings["ray_cast"] += t1 - t0
            timings["noise"] += t2 - t1
            timings["shade"] += t3 - t2
            done += 1
            if progress is not None:
                progress(done, total_passes)
        t0 = time.perf_counter()
        sl = slice(first, stop)
        color[sl], value[sl], depth[sl], normal[sl], hits[sl] = (a.numpy() for a in acc)
        timings["shade"] += time.perf_counter() - t0

    t0 = time.perf_counter()
    covered = hits > 0
    safe = np.where(covered, hits, 1.0)
    value = np.where(covered, value / safe, 0.0).astype(np.float32)
    depth = np.where(covered, depth / safe, np.inf).astype(np.float32)
    lengths = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(lengths > 0, normal / np.where(lengths > 0, lengths, 1.0), 0.0)
    timings["shade"] += time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    return RenderResult(
        color=color.reshape(height, width, 3),
        value=value.reshape(height, width),
        depth=depth.reshape(height, width),
        normal=normal.astype(np.float32).reshape(height, width, 3),
        mask=(hits / spp).astype(np.float32).reshape(height, width),
        timings=timings,
        camera=cam,
    )


def texture_context(mesh: RayMesh, camera: Camera, p_film=None) -> dict[str, np.ndarray]:
    """The texture context (pbrt-v4) of the rays through film positions, as numpy.

    p_film : (n, 2) float, optional; default every pixel centre.
    Returns mask (n,) int32, p, n, dpdx, dpdy (n, 3), uv, duvdx, duvdy (n, 2) (columns
    (du, dv) per pixel step in x and in y), depth (n,). Tests compare it to closed forms.
    """
    dev = mesh.device
    load(dev)
    pf = camera.pixel_centres() if p_film is None else _as_array("p_film", p_film, 2)
    n = len(pf)
    names = ["mask", "p", "n", "dpdx", "dpdy", "uv", "duvdx", "duvdy", "depth"]
    types = [wp.int32, wp.vec3, wp.vec3, wp.vec3, wp.vec3, wp.vec2, wp.vec2, wp.vec2, wp.float32]
    ctx = {k: wp.empty(n, dtype=t, device=dev) for k, t in zip(names, types, strict=True)}
    geometry = [
        mesh.mesh.id,
        mesh.vertices,
        mesh.faces,
        mesh.normals,
        int(mesh.has_normals),
        mesh.uvs,
        int(mesh.has_uvs),
        camera.params(),
        MAX_DERIVATIVE_DIAGONALS * mesh.diagonal,
    ]
    p = wp.array(np.asarray(pf, dtype=np.float32), dtype=wp.vec2, device=dev)
    _runtime.launch_points(ray_cast_kernel, n, [p], geometry, list(ctx.values()), dev)
    return {k: a.numpy() for k, a in ctx.items()}


@wp.kernel
def ray_gather_hits(
    mask: wp.array(dtype=wp.int32),
    slot: wp.array(dtype=wp.int32),
    p: wp.array(dtype=wp.vec3),
    n: wp.array(dtype=wp.vec3),
    dpdx: wp.array(dtype=wp.vec3),
    dpdy: wp.array(dtype=wp.vec3),
    uv: wp.array(dtype=wp.vec2),
    duvdx: wp.array(dtype=wp.vec2),
    duvdy: wp.array(dtype=wp.vec2),
    sigma_px: float,
    # outputs
    hit_pixel: wp.array(dtype=wp.int32),
    hit_p: wp.array(dtype=wp.vec3),
    hit_n: wp.array(dtype=wp.vec3),
    hit_ju: wp.array(dtype=wp.vec3),
    hit_jv: wp.array(dtype=wp.vec3),
    hit_uv: wp.array(dtype=wp.vec2),
    hit_juv_u: wp.array(dtype=wp.vec2),
    hit_juv_v: wp.array(dtype=wp.vec2),
):
    # compact the hits of a pass on the device (slot = exclusive scan of mask)
    tid = wp.tid()
    if mask[tid] == 0:
        return
    j = slot[tid]
    hit_pixel[j] = tid
    hit_p[j] = p[tid]
    hit_n[j] = n[tid]
    hit_ju[j] = sigma_px * dpdx[tid]
    hit_jv[j] = sigma_px * dpdy[tid]
    hit_uv[j] = uv[tid]
    hit_juv_u[j] = sigma_px * duvdx[tid]
    hit_juv_v[j] = sigma_px * duvdy[tid]


@wp.kernel
def ray_scatter_values(
    hit_pixel: wp.array(dtype=wp.int32),
    hit_value: wp.array(dtype=wp.float32),
    # outputs
    pixel_value: wp.array(dtype=wp.float32),
):
    tid = wp.tid()
    pixel_value[hit_pixel[tid]] = hit_value[tid]


def footprints(ctx: dict, mode: str, sigma_px: float = PIXEL_SIGMA) -> np.ndarray:
    """Noise-space footprints J = sigma_px [d/dx, d/dy] of hit texture contexts.

    ctx : texture context arrays restricted to hits. Returns (n, 3, 2) for surface/solid
    (columns sigma dp/dx, sigma dp/dy) or (n, 2, 2) for uv (columns sigma duv/dx, duv/dy).
    """
    if mode == "uv":
        return sigma_px * np.stack([ctx["duvdx"], ctx["duvdy"]], axis=-1)
    return sigma_px * np.stack([ctx["dpdx"], ctx["dpdy"]], axis=-1)


def _shade_values(noise, mode, ctx, filtered, sigma_px, dev):
    """Noise values at the hits of one pass, scattered back to a per-pixel Warp array.

    Hits are compacted, evaluated through the noise's `launch` and scattered on the
    device, so no per-pixel array crosses to the host (one 4-byte count does).
    """
    n = ctx["mask"].shape[0]
    slot = wp.empty(n, dtype=wp.int32, device=dev)
    wp.utils.array_scan(ctx["mask"], slot, inclusive=False)
    count = int(slot[n - 1 : n].numpy()[0] + ctx["mask"][n - 1 : n].numpy()[0])
    full = wp.zeros(n, dtype=wp.float32, device=dev)
    if count == 0:
        return full
    hit = [
        wp.empty(count, dtype=dt, device=dev)
        for dt in (wp.int32, wp.vec3, wp.vec3, wp.vec3, wp.vec3, wp.vec2, wp.vec2, wp.vec2)
    ]
    inputs = [ctx["mask"], slot] + [
        ctx[k] for k in ("p", "n", "dpdx", "dpdy", "uv", "duvdx", "duvdy")
    ]
    wp.launch(ray_gather_hits, dim=n, inputs=[*inputs, float(sigma_px)], outputs=hit, device=dev)
    pixel, p, nrm, ju, jv, uv, juv_u, juv_v = hit
    if mode == "uv":
        fp = (juv_u, juv_v) if filtered else (None, None)
        v = noise.launch(uv, footprint_u=fp[0], footprint_v=fp[1], mode="planar", device=dev)
    else:
        fp = (ju, jv) if filtered else (None, None)
        v = noise.launch(
            p,
            normals=nrm if mode == "surface" else None,
            footprint_u=fp[0],
            footprint_v=fp[1],
            mode=mode,
            device=dev,
        )
    wp.launch(ray_scatter_values, dim=count, inputs=[pixel, v], outputs=[full], device=dev)
    return full


__all__ = [
    "Colormap",
    "Light",
    "MODES",
    "RayMesh",
    "RenderResult",
    "colorize",
    "film_positions",
    "film_samples",
    "footprints",
    "noise_sigma",
    "render",
    "render_mesh",
    "texture_context",
]

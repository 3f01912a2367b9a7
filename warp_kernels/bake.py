"""Baking filtered Gabor noise into a mesh's UV space, with padding across UV seams.

Each triangle is rasterised in UV space: a texel belongs to the triangle whose UV image
holds its centre (ties go to the highest face index, so the result is deterministic). The
texel takes the solid or surface noise at its 3D point, filtered with its own footprint:
the UV-to-surface Jacobian [dP/du, dP/dv] of its triangle times the texel's size 1/R and
the Gaussian texel filter's sigma 0.5 texel,

    J = 0.5 [dP/du / R, dP/dv / R],   Sigma_f = J J^T,

the baking analogue of the pixel footprint J = 0.5 [dP/dx, dP/dy] of `raycast.py`.
Texels outside every chart are then filled by `padding` rounds of dilation (each empty
texel with valid 8-neighbours takes their mean), so that bilinear lookups and mip-maps near
chart borders read noise, not background. Meshes without UVs are unwrapped by xatlas, in a
child process (it crashes on some meshes).

A normal-map bake (`normal_strength` s) reads the noise as a height field h = s v along
the normal and also evaluates the core's `gradient` output at each texel (with the same
footprint): the bumped normal normalize(n - s grad_s v) (Blinn 1978, to first order;
grad_s the gradient projected on the tangent plane) is written in the texel's tangent
frame (T, w N x T, N), T and w interpolated from the per-vertex tangents of the UVs
(`tangents.py`) as a viewer interpolates them, so that a viewer given those tangents
(the GLB's TANGENT) decodes exactly this normal; its padding dilates each component and
normalises again.

Texture rows run top to bottom: row j holds v = 1 - (j + 0.5) / R (OpenGL-style uvs, v up,
as trimesh loads them; glTF's image origin is the top-left corner).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from . import _runtime
from .args import ArgumentError, as_float, check_choice, check_int
from .frame import tangent_basis
from .mesh import check_mesh
from .noise import check_noise
from .tangents import vertex_tangents

# no adjoints: nothing here is differentiated (faster compiles, import order irrelevant)
wp.set_module_options({"enable_backward": False})

MODES = ("solid", "surface")
MAX_RESOLUTION = 8192
MAX_PADDING = 64
CHILD_POLL_S = 0.05  # how often a waiting unwrap asks its caller whether to go on
TEXEL_SIGMA = 0.5  # the Gaussian texel filter, in texels


@dataclass
class BakeResult:
    """A baked texture and the mesh it belongs to.

    texture : (R, R) float32 raw noise values (padding included; 0 where nothing reached)
    mask : (R, R) bool, texels whose centre lies in a UV triangle
    padded_mask : (R, R) bool, mask plus the texels filled by padding
    points : (R, R, 3) float32, each covered texel's 3D point (NaN elsewhere)
    uvs : (V', 2) float32, the uvs used (the given ones, or xatlas')
    vertices : (V', 3) float64 and faces : (F', 3) int32 of the mesh the uvs index: the
        input mesh, or xatlas' remapped one (vertices split along seams)
    vertex_map : (V',) int64, for each output vertex the input vertex it came from
    vertex_normals : (V', 3) the normals baked with (None: the faces' own)
    timings : seconds: unwrap, rasterize, noise, padding, total (and normal_map)
    normal_texture : (R, R, 3) float32 unit tangent-space normals (x, y, z) of a normal
        bake (padded; (0, 0, 1) where nothing reached), or None
    vertex_tangents : (V', 4) float64 (T, w) per vertex, the frame of `normal_texture`
        (`tangents.vertex_tangents`), or None
    """

    texture: np.ndarray
    mask: np.ndarray
    padded_mask: np.ndarray
    points: np.ndarray
    uvs: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    vertex_map: np.ndarray
    vertex_normals: np.ndarray | None = None
    timings: dict = field(default_factory=dict)
    normal_texture: np.ndarray | None = None
    vertex_tangents: np.ndarray | None = None


@wp.struct
class BakeMesh:
    """A triangle mesh on the device as the bake kernels read it."""

    vertices: wp.array(dtype=wp.vec3)
    faces: wp.array(dtype=wp.vec3i)
    uvs: wp.array(dtype=wp.vec2)  # per vertex
    normals: wp.array(dtype=wp.vec3)  # per vertex; a placeholder when has_normals is 0
    has_normals: int
    tangents: wp.array(dtype=wp.vec4)  # per vertex (T, w); a placeholder when has_tangents is 0
    has_tangents: int


@wp.struct
class TexelContext:
    """What a covered texel hands on (`bake_texel_kernel`), one entry per texel: the bake's
    texture context, as a hit's `interaction.TextureContext` is a render's."""

    p: wp.array(dtype=wp.vec3)  # the 3D point
    n: wp.array(dtype=wp.vec3)  # the normal
    j0: wp.array(dtype=wp.vec3)  # J's columns 0.5 dP/du / R and 0.5 dP/dv / R
    j1: wp.array(dtype=wp.vec3)
    t: wp.array(dtype=wp.vec4)  # the tangent (T, w) a viewer interpolates


# ---------------------------------------------------------------------------------------
# helpers


@wp.func
def bake_edge(a: wp.vec2, b: wp.vec2, p: wp.vec2) -> float:
    # twice the signed area of (a, b, p)
    return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])


@wp.func
def bake_texel_xy(uv: wp.vec2, resolution: int) -> wp.vec2:
    # uv to texel coordinates: x right, y down (row 0 at v = 1)
    r = float(resolution)
    return wp.vec2(uv[0] * r, (1.0 - uv[1]) * r)


@wp.func
def bake_barycentric(a: wp.vec2, b: wp.vec2, c: wp.vec2, p: wp.vec2) -> wp.vec3:
    area = bake_edge(a, b, c)
    if area == 0.0:
        return wp.vec3(-1.0)
    return wp.vec3(bake_edge(b, c, p), bake_edge(c, a, p), bake_edge(a, b, p)) / area


@wp.func
def bake_tangent_normal(n: wp.vec3, t: wp.vec4, g: wp.vec3, strength: float) -> wp.vec3:
    # the bumped normal normalize(n - s grad_s v) in the frame a viewer decodes it with:
    # c such that normalize(c0 T + c1 B + c2 N) is it, B = w (N x T) (tangents.py)
    g_s = g - wp.dot(g, n) * n
    bumped = wp.normalize(n - strength * g_s)
    tx = wp.vec3(t[0], t[1], t[2])
    m = wp.matrix_from_cols(tx, t[3] * wp.cross(n, tx), n)
    if wp.abs(wp.determinant(m)) < 1.0e-6:
        # no usable tangent (T along N): any orthonormal frame about n
        t1, t2 = tangent_basis(n)
        m = wp.matrix_from_cols(t1, t2, n)
    return wp.normalize(wp.inverse(m) * bumped)


# ---------------------------------------------------------------------------------------
# kernels


@wp.kernel
def bake_cover_kernel(
    mesh: BakeMesh,
    resolution: int,
    # outputs
    texel_face: wp.array(dtype=wp.int32),
):
    # one triangle: every texel centre inside its UV image claims it (face index + 1)
    tid = wp.tid()
    tri = mesh.faces[tid]
    a = bake_texel_xy(mesh.uvs[tri[0]], resolution)
    b = bake_texel_xy(mesh.uvs[tri[1]], resolution)
    c = bake_texel_xy(mesh.uvs[tri[2]], resolution)
    if bake_edge(a, b, c) == 0.0:
        return
    x0 = wp.max(0, int(wp.floor(wp.min(a[0], wp.min(b[0], c[0])) - 0.5)))
    x1 = wp.min(resolution - 1, int(wp.ceil(wp.max(a[0], wp.max(b[0], c[0])) - 0.5)))
    y0 = wp.max(0, int(wp.floor(wp.min(a[1], wp.min(b[1], c[1])) - 0.5)))
    y1 = wp.min(resolution - 1, int(wp.ceil(wp.max(a[1], wp.max(b[1], c[1])) - 0.5)))
    for y in range(y0, y1 + 1):
        for x in range(x0, x1 + 1):
            w = bake_barycentric(a, b, c, wp.vec2(float(x) + 0.5, float(y) + 0.5))
            if w[0] >= -1.0e-6 and w[1] >= -1.0e-6 and w[2] >= -1.0e-6:
                wp.atomic_max(texel_face, y * resolution + x, tid + 1)


@wp.kernel
def bake_texel_kernel(
    texel_index: wp.array(dtype=wp.int32),
    texel_face: wp.array(dtype=wp.int32),
    mesh: BakeMesh,
    resolution: int,
    sigma: float,
    # outputs
    texel: TexelContext,
):
    # one covered texel: its 3D point, normal, footprint and tangent on the triangle that
    # claimed it
    tid = wp.tid()
    k = texel_index[tid]
    tri = mesh.faces[texel_face[k] - 1]
    x = k % resolution
    y = k // resolution
    uv0 = mesh.uvs[tri[0]]
    uv1 = mesh.uvs[tri[1]]
    uv2 = mesh.uvs[tri[2]]
    centre = wp.vec2(float(x) + 0.5, float(y) + 0.5)
    w = bake_barycentric(
        bake_texel_xy(uv0, resolution),
        bake_texel_xy(uv1, resolution),
        bake_texel_xy(uv2, resolution),
        centre,
    )
    p0 = mesh.vertices[tri[0]]
    p1 = mesh.vertices[tri[1]]
    p2 = mesh.vertices[tri[2]]
    e0 = p0 - p2
    e1 = p1 - p2
    # [e0 e1] = [dP/du dP/dv] [f0 f1]: invert the 2x2 uv edge matrix
    f0 = uv0 - uv2
    f1 = uv1 - uv2
    det = f0[0] * f1[1] - f1[0] * f0[1]
    dpdu = (e0 * f1[1] - e1 * f0[1]) / det
    dpdv = (e1 * f0[0] - e0 * f1[0]) / det
    n = wp.normalize(wp.cross(e0, e1))
    if mesh.has_normals != 0:
        ni = w[0] * mesh.normals[tri[0]] + w[1] * mesh.normals[tri[1]] + w[2] * mesh.normals[tri[2]]
        if wp.length(ni) > 0.0:
            n = wp.normalize(ni)
    # the tangent as a viewer reads it: interpolated, normalised, the handedness' sign
    t = wp.vec4(0.0)
    if mesh.has_tangents != 0:
        ti = (
            w[0] * mesh.tangents[tri[0]]
            + w[1] * mesh.tangents[tri[1]]
            + w[2] * mesh.tangents[tri[2]]
        )
        txyz = wp.vec3(ti[0], ti[1], ti[2])
        if wp.length(txyz) > 0.0:
            txyz = wp.normalize(txyz)
        handedness = 1.0
        if ti[3] < 0.0:
            handedness = -1.0
        t = wp.vec4(txyz[0], txyz[1], txyz[2], handedness)
    scale = sigma / float(resolution)
    texel.p[tid] = w[0] * p0 + w[1] * p1 + w[2] * p2
    texel.n[tid] = n
    texel.j0[tid] = dpdu * scale
    texel.j1[tid] = dpdv * scale
    texel.t[tid] = t


def bake_normal_kernel(dim: int):
    """The tangent-space bumped normal of one texel from the noise's gradient: dim 3, a
    solid bake's 3D gradient; dim 2, a surface bake's 2 components in the noise's frame
    (t1, t2) of the texel's normal, made a world vector first."""
    vec = wp.vec3 if dim == 3 else wp.vec2

    def kernel(
        texel: TexelContext,
        texel_g: wp.array(dtype=vec),
        strength: float,
        # outputs
        texel_c: wp.array(dtype=wp.vec3),
    ):
        tid = wp.tid()
        n = texel.n[tid]
        g = vec(texel_g[tid])  # (every type named in the body: closures)
        if wp.static(dim == 2):
            t1, t2 = tangent_basis(n)
            texel_c[tid] = bake_tangent_normal(n, texel.t[tid], g[0] * t1 + g[1] * t2, strength)
        else:
            texel_c[tid] = bake_tangent_normal(n, texel.t[tid], g, strength)

    return wp.kernel(kernel, name=f"bake_normal_{'solid' if dim == 3 else 'surface'}_kernel")


bake_normal_solid_kernel = bake_normal_kernel(3)
bake_normal_surface_kernel = bake_normal_kernel(2)


@wp.kernel
def bake_dilate_kernel(
    values: wp.array2d(dtype=wp.float32),
    valid: wp.array2d(dtype=wp.int32),
    # outputs
    values_out: wp.array2d(dtype=wp.float32),
    valid_out: wp.array2d(dtype=wp.int32),
):
    # one round of padding: an empty texel takes the mean of its valid 8-neighbours
    y, x = wp.tid()
    if valid[y, x] != 0:
        values_out[y, x] = values[y, x]
        valid_out[y, x] = 1
        return
    h = values.shape[0]
    w = values.shape[1]
    total = float(0.0)
    count = int(0)
    for dy in range(-1, 2):
        for dx in range(-1, 2):
            yy = y + dy
            xx = x + dx
            if yy >= 0 and yy < h and xx >= 0 and xx < w:
                if valid[yy, xx] != 0:
                    total += values[yy, xx]
                    count += 1
    if count > 0:
        values_out[y, x] = total / float(count)
        valid_out[y, x] = 1
    else:
        values_out[y, x] = 0.0
        valid_out[y, x] = 0


# ---------------------------------------------------------------------------------------
# host side


def load(device=None) -> None:
    """Compile and load the bake kernels (and the noise's) once for `device`."""
    from . import gabor

    dev = _runtime.resolve_device(device)
    _runtime.load_modules([sys.modules[__name__], *gabor.warp_modules(dev)], dev)


# xatlas runs in a child process: it is known to crash (SIGSEGV) on some meshes (upstream
# jpcy/xatlas#151; here: trimesh's subdivision-6 icosphere), which must not take the caller
# down with it. The child imports numpy and xatlas only.
_XATLAS_CHILD = """
import sys
import numpy as np
import xatlas

data = np.load(sys.argv[1])
atlas = xatlas.Atlas()
atlas.add_mesh(data["vertices"], data["faces"])
pack = xatlas.PackOptions()
pack.resolution = int(data["resolution"])
pack.padding = int(data["padding"])
atlas.generate(xatlas.ChartOptions(), pack)
if atlas.atlas_count != 1:
    sys.exit(3)
vmap, faces, uvs = atlas[0]
np.savez(sys.argv[2], vmap=vmap, faces=faces, uvs=uvs)
"""


def unwrap(
    vertices,
    faces,
    resolution: int = 1024,
    padding: int = 4,
    timeout: float | None = None,
    checkpoint: Callable[[], None] | None = None,
):
    """xatlas charts and packing: (vertex_map (V',), faces (F', 3) int32, uvs (V', 2)).

    Charts are packed for a `resolution`-texel atlas with `padding` texels between them, so
    that dilation has room to work before two charts meet. xatlas runs in a child process;
    a crash or a failure there raises ArgumentError("mesh", ...), `timeout` seconds
    TimeoutError. `checkpoint` is called every CHILD_POLL_S seconds while the child works:
    whatever it raises (a cancelled request) kills the child and propagates, so a caller
    can stop an unwrap that takes minutes.
    """
    v = np.ascontiguousarray(vertices, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.uint32)
    with tempfile.TemporaryDirectory(prefix="gabortex-xatlas-") as tmp:
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(src, vertices=v, faces=f, resolution=resolution, padding=padding)
        proc = subprocess.Popen(
            [sys.executable, "-c", _XATLAS_CHILD, src, dst],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = None if timeout is None else time.monotonic() + timeout
        try:
            while True:
                try:
                    proc.wait(CHILD_POLL_S)
                    break
                except subprocess.TimeoutExpired:
                    pass
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"xatlas did not finish within {timeout} s")
                if checkpoint is not None:
                    checkpoint()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if proc.returncode != 0 or not os.path.exists(dst):
            how = (
                f"crashed (signal {-proc.returncode})"
                if proc.returncode < 0
                else f"failed (exit {proc.returncode})"
            )
            raise ArgumentError("mesh", f"xatlas {how} unwrapping this mesh; upload one with UVs")
        with np.load(dst) as out:
            return (
                out["vmap"].astype(np.int64),
                out["faces"].astype(np.int32),
                out["uvs"].astype(np.float32),
            )


def bake(
    vertices,
    faces,
    noise,
    resolution: int = 1024,
    mode: str = "solid",
    uvs=None,
    vertex_normals=None,
    padding: int = 4,
    filtered: bool = True,
    device=None,
    unwrap_timeout: float | None = None,
    checkpoint: Callable[[], None] | None = None,
    normal_strength: float | None = None,
) -> BakeResult:
    """Bake noise into a (resolution x resolution) texture in the mesh's UV space.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    noise : a `warp_kernels.noise.Noise` (GaborNoise, Fractal, PerlinNoise, WaveletNoise,
        MappedNoise)
    resolution : texels per side R
    mode : {"solid", "surface"}; surface uses `vertex_normals` (else face normals)
    uvs : (V, 2) float, optional; None unwraps the mesh with xatlas
    padding : rounds of dilation past the chart borders (texels)
    filtered : False bakes the unfiltered noise
    unwrap_timeout : seconds xatlas may take (None: no limit); past it TimeoutError
    checkpoint : called while xatlas works and between the bake's stages; raise from it to
        stop the bake (the service's cancellation and time limit)
    normal_strength : s, optional: also bake a tangent-space normal map of the noise as a
        height field h = s v along the normal. Each covered texel holds
        normalize(n - s grad_s v) (grad_s v the noise's gradient projected on the tangent
        plane; in surface mode the core's 2D gradient in its frame (t1, t2) of n) in the
        texel's frame (T, w N x T, N): T and w interpolated from `vertex_tangents` of the
        UVs (`tangents.py`), T normalised, as viewers decode it. Needs a noise that defines
        the "gradient" output.

    Returns
    -------
    BakeResult (texture (R, R) float32, mask, padded_mask, points, uvs, vertices, faces,
    normal_texture and vertex_tangents of a normal bake)
    """
    check_choice("mode", mode, MODES)
    check_noise(noise)
    res = check_int("resolution", resolution, 1, MAX_RESOLUTION)
    pad = check_int("padding", padding, 0, MAX_PADDING)
    if normal_strength is not None:
        normal_strength = as_float("normal_strength", normal_strength)
        if not np.isfinite(normal_strength):
            raise ArgumentError("normal_strength", f"must be finite, got {normal_strength!r}")
    v, f, nrm, uv = check_mesh(vertices, faces, vertex_normals, uvs)
    dev = _runtime.resolve_device(device)
    load(dev)
    timings = {"unwrap": 0.0, "rasterize": 0.0, "noise": 0.0, "padding": 0.0}
    t_start = time.perf_counter()

    vmap = np.arange(len(v), dtype=np.int64)
    if uv is None:
        vmap, f, uv = unwrap(v, f, res, max(1, pad), unwrap_timeout, checkpoint)
        v = v[vmap]
        nrm = nrm[vmap] if nrm is not None else None
    timings["unwrap"] = time.perf_counter() - t_start
    if checkpoint is not None:
        checkpoint()

    t0 = time.perf_counter()
    tangents = None
    if normal_strength is not None:
        frame_normals = nrm if nrm is not None else _smooth_normals(v, f)
        tangents = vertex_tangents(v, f, uv, frame_normals)
    mesh = _bake_mesh(v, f, uv, nrm, tangents, dev)
    texel_face = wp.zeros(res * res, dtype=wp.int32, device=dev)
    wp.launch(
        bake_cover_kernel,
        dim=len(f),
        inputs=[mesh, res],
        outputs=[texel_face],
        device=dev,
    )
    covered = np.flatnonzero(texel_face.numpy() > 0).astype(np.int32)
    n = len(covered)
    texel = _runtime.struct_arrays(TexelContext, n, dev)
    shared = [texel_face, mesh, res, TEXEL_SIGMA]
    w_index = wp.array(covered, dtype=wp.int32, device=dev)

    def texel_args(start: int, stop: int):
        inputs = [w_index[start:stop], *shared]
        return inputs, [_runtime.struct_slice(TexelContext, texel, start, stop)]

    _runtime.launch_split(bake_texel_kernel, n, texel_args, dev)
    p, nn, j0, j1 = (getattr(texel, name).numpy() for name in ("p", "n", "j0", "j1"))
    timings["rasterize"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    fp = np.stack([j0, j1], axis=-1) if filtered else None
    if n == 0:
        vals = np.zeros(0, dtype=np.float32)
    elif mode == "solid":
        vals = noise.evaluate(p, footprint=fp, mode="solid", device=dev)
    else:
        vals = noise.evaluate(p, nn, footprint=fp, mode="surface", device=dev)
    timings["noise"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    texture = np.zeros(res * res, dtype=np.float32)
    texture[covered] = vals
    mask = np.zeros(res * res, dtype=bool)
    mask[covered] = True
    points = np.full((res * res, 3), np.nan, dtype=np.float32)
    points[covered] = p
    padded, padded_mask = dilate(texture.reshape(res, res), mask.reshape(res, res), pad, dev)
    timings["padding"] = time.perf_counter() - t0

    normal_texture = None
    if normal_strength is not None:
        if checkpoint is not None:
            checkpoint()
        t0 = time.perf_counter()
        c = np.zeros((n, 3), dtype=np.float32)
        if n:
            c = _tangent_normals(noise, mode, p, nn, fp, texel, normal_strength, dev)
        normal_texture = _normal_image(c, covered, res, mask.reshape(res, res), pad, dev)
        timings["normal_map"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    return BakeResult(
        texture=padded,
        mask=mask.reshape(res, res),
        padded_mask=padded_mask,
        points=points.reshape(res, res, 3),
        uvs=uv.astype(np.float32),
        vertices=v,
        faces=f,
        vertex_map=vmap,
        vertex_normals=nrm,
        timings=timings,
        normal_texture=normal_texture,
        vertex_tangents=tangents,
    )


def _bake_mesh(v, f, uv, nrm, tangents, dev: str) -> BakeMesh:
    """The mesh on `dev` as the bake kernels read it (absent normals, tangents: length-1
    placeholders)."""
    mesh = BakeMesh()
    mesh.vertices = wp.array(v.astype(np.float32), dtype=wp.vec3, device=dev)
    mesh.faces = wp.array(f, dtype=wp.vec3i, device=dev)
    mesh.uvs = wp.array(uv.astype(np.float32), dtype=wp.vec2, device=dev)
    mesh.normals = wp.array(
        (nrm if nrm is not None else np.zeros((1, 3))).astype(np.float32), dtype=wp.vec3, device=dev
    )
    mesh.has_normals = int(nrm is not None)
    mesh.tangents = wp.array(
        (tangents if tangents is not None else np.zeros((1, 4))).astype(np.float32),
        dtype=wp.vec4,
        device=dev,
    )
    mesh.has_tangents = int(tangents is not None)
    return mesh


def _smooth_normals(vertices, faces) -> np.ndarray:
    """(V, 3) area-weighted vertex normals (the frame of a bake given no normals)."""
    p = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    total = np.zeros_like(p)
    for k in range(3):
        np.add.at(total, f[:, k], face_n)
    return total


def _tangent_normals(noise, mode, p, nn, fp, texel: TexelContext, strength, dev) -> np.ndarray:
    """(n, 3) float32 tangent-space bumped normals of the covered texels (the kernels')."""
    if mode == "solid":
        grad = noise.evaluate(p, footprint=fp, mode="solid", device=dev, output="gradient")
        kernel, dtype = bake_normal_solid_kernel, wp.vec3
    else:
        grad = noise.evaluate(p, nn, footprint=fp, mode="surface", device=dev, output="gradient")
        kernel, dtype = bake_normal_surface_kernel, wp.vec2
    w_grad = wp.array(np.ascontiguousarray(grad, dtype=np.float32), dtype=dtype, device=dev)
    out = wp.empty(len(p), dtype=wp.vec3, device=dev)

    def args(start: int, stop: int):
        inputs = [_runtime.struct_slice(TexelContext, texel, start, stop), w_grad[start:stop]]
        return [*inputs, float(strength)], [out[start:stop]]

    _runtime.launch_split(kernel, len(p), args, dev)
    return out.numpy()


def _normal_image(c, covered, res: int, mask, rounds: int, dev) -> np.ndarray:
    """(R, R, 3) unit normals: the covered texels', padded by `dilate` per component and
    normalised again; flat (0, 0, 1) where nothing reached."""
    image = np.zeros((res * res, 3), dtype=np.float32)
    image[covered] = c
    image = image.reshape(res, res, 3)
    planes = [dilate(image[:, :, k], mask, rounds, dev)[0] for k in range(3)]
    out = np.stack(planes, axis=-1)
    length = np.linalg.norm(out, axis=-1, keepdims=True)
    flat = length[:, :, 0] < 1e-12
    out = out / np.where(flat[:, :, None], 1.0, length)
    out[flat] = (0.0, 0.0, 1.0)
    return out.astype(np.float32)


def dilate(values, mask, rounds: int, device=None) -> tuple[np.ndarray, np.ndarray]:
    """`rounds` of padding: (values (R, R) float32, valid (R, R) bool) grown by 1 texel each."""
    dev = _runtime.resolve_device(device)
    load(dev)
    a = wp.array(np.ascontiguousarray(values, dtype=np.float32), device=dev)
    m = wp.array(np.ascontiguousarray(mask, dtype=np.int32), device=dev)
    b = wp.empty_like(a)
    mb = wp.empty_like(m)
    for _ in range(rounds):
        wp.launch(bake_dilate_kernel, dim=a.shape, inputs=[a, m], outputs=[b, mb], device=dev)
        a, b, m, mb = b, a, mb, m
    return a.numpy(), m.numpy().astype(bool)


__all__ = ["BakeResult", "MODES", "bake", "dilate", "unwrap"]

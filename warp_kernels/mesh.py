"""Meshes for rendering: checks of the arrays a caller gives, smooth vertex normals, and the
BVH on a device.

`check_mesh` is what renders, bakes and the service accept (finite coordinates within
+-MAX_COORDINATE, integer faces indexing the vertices, optional per-vertex normals and
uvs); `smooth_normals` gives area-weighted vertex normals on the device; `RayMesh` uploads
a checked mesh once, builds its `wp.Mesh` BVH and the `MeshGeometry` struct every ray
launch reads.

Smooth normals are the sums of the face normals n_f = (p1 - p0) x (p2 - p0) (length twice
the face's area, so the sum is area-weighted) over the faces whose corners share a
*group* (a split vertex's file vertex: smooth across UV seams), then normalised; a group
on no face, or whose sum vanishes, gets +z. On the device the sums are deterministic (the
same bits on every run and device launch): no float atomics. The corners are sorted by
group with a stable radix sort, and the first corner of each group's run adds the run's
face normals in corner order, one float64 sum per corner slot (slot 0 of every face, then
slot 1, then slot 2), which is the order of `smooth_normals_reference`'s three bincounts;
compiled without floating-point contraction, so the float64 arithmetic is numpy's, step for
step, and the normals are numpy's rounded to float32 on every device.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import warp as wp

from . import _runtime
from .args import ArgumentError, check_rows
from .camera import bounding_box
from .interaction import MeshGeometry
from .raycast import MAX_DERIVATIVE_DIAGONALS

# no fused multiply-adds: every float64 operation of the normals then rounds as numpy's
# does, so that CUDA gives the numpy normals to the bit, as the CPU does
wp.set_module_options({"enable_backward": False, "fuse_fp": False})

MAX_COORDINATE = 1.0e12  # float32 kernels square lengths: keep them far from overflow
# the BVH builder per device kind, named rather than left to Warp's default: SAH on the
# CPU; on CUDA the LBVH (Morton codes sorted by CUB's stable radix sort, the hierarchy
# fixed by the sorted keys, bounds by min/max: the same tree on every build)
BVH_CONSTRUCTOR = {"cpu": "sah", "cuda": "lbvh"}


# ---------------------------------------------------------------------------------------
# kernels


@wp.func
def mesh_face_normal(p: wp.array(dtype=wp.vec3d), face: wp.vec3i) -> wp.vec3d:
    # (p1 - p0) x (p2 - p0) component by component, as the numpy reference writes it
    a = p[face[0]]
    b = p[face[1]] - a
    c = p[face[2]] - a
    return wp.vec3d(b[1] * c[2] - b[2] * c[1], b[2] * c[0] - b[0] * c[2], b[0] * c[1] - b[1] * c[0])


@wp.kernel
def mesh_corner_groups(
    faces: wp.array(dtype=wp.vec3i),
    vertex_group: wp.array(dtype=wp.int32),
    n_faces: int,
    offset: int,
    # outputs
    corner_group: wp.array(dtype=wp.int32),
    corner: wp.array(dtype=wp.int32),
):
    # corner c = k * F + f (slot-major): slot k of face f; offset: the CPU chunk's start
    tid = wp.tid() + offset
    k = tid / n_faces
    f = tid - k * n_faces
    corner_group[tid] = vertex_group[faces[f][k]]
    corner[tid] = tid


@wp.kernel
def mesh_group_sums(
    corner_group: wp.array(dtype=wp.int32),
    corner: wp.array(dtype=wp.int32),
    n_corners: int,
    n_faces: int,
    p: wp.array(dtype=wp.vec3d),
    faces: wp.array(dtype=wp.vec3i),
    offset: int,
    # outputs
    group_sum: wp.array(dtype=wp.vec3d),
):
    # the first corner of each group's run sums the run (sorted, stable: corner order)
    tid = wp.tid() + offset
    g = corner_group[tid]
    if tid > 0:
        if corner_group[tid - 1] == g:
            return
    s0 = wp.vec3d(0.0)
    s1 = wp.vec3d(0.0)
    s2 = wp.vec3d(0.0)
    j = tid
    while j < n_corners:
        if corner_group[j] != g:
            break
        c = corner[j]
        k = c / n_faces
        n = mesh_face_normal(p, faces[c - k * n_faces])
        if k == 0:
            s0 = s0 + n
        elif k == 1:
            s1 = s1 + n
        else:
            s2 = s2 + n
        j += 1
    group_sum[g] = ((wp.vec3d(0.0) + s0) + s1) + s2


@wp.kernel
def mesh_vertex_normals(
    vertex_group: wp.array(dtype=wp.int32),
    group_sum: wp.array(dtype=wp.vec3d),
    # outputs
    vertex_normal: wp.array(dtype=wp.vec3),
):
    tid = wp.tid()
    s = group_sum[vertex_group[tid]]
    ln = wp.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    n = wp.vec3(0.0, 0.0, 1.0)
    if ln > wp.float64(1.0e-300):
        n = wp.vec3(wp.float32(s[0] / ln), wp.float32(s[1] / ln), wp.float32(s[2] / ln))
    vertex_normal[tid] = n


@wp.kernel
def mesh_to_float32(p: wp.array(dtype=wp.vec3d), out: wp.array(dtype=wp.vec3)):
    tid = wp.tid()
    out[tid] = wp.vec3(p[tid])


@wp.kernel
def mesh_gather_rows(
    values: wp.array(dtype=wp.vec3),
    index: wp.array(dtype=wp.int32),
    # outputs
    rows: wp.array(dtype=wp.vec3),
):
    tid = wp.tid()
    rows[tid] = values[index[tid]]


# ---------------------------------------------------------------------------------------
# host side


def load_stage(device=None) -> None:
    """Compile and load the mesh kernels once for `device`."""
    _runtime.load_modules([sys.modules[__name__]], _runtime.resolve_device(device))


def check_mesh(vertices, faces, vertex_normals=None, uvs=None):
    """Validated float64 vertices (V, 3), int32 faces (F, 3), normals (V, 3), uvs (V, 2).

    vertex_normals may also be a Warp array of vec3 (V,) already on a device (from
    `smooth_normals`): its length is checked, and it is passed on as it is.
    """
    # one min and one max stand for every value test (NaN and inf reach them), without the
    # array-sized temporaries of isfinite and abs (a million-vertex upload is checked here)
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ArgumentError("vertices", "not a numeric array") from exc
    if v.ndim != 2 or v.shape[1] != 3:
        raise ArgumentError("vertices", f"expected shape (N, 3), got {v.shape}")
    if len(v) < 3:
        raise ArgumentError("vertices", f"need at least 3, got {len(v)}")
    lo, hi = float(v.min()), float(v.max())
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ArgumentError("vertices", "contains NaN or infinite values")
    if max(hi, -lo) > MAX_COORDINATE:
        raise ArgumentError("vertices", f"coordinates must be within +-{MAX_COORDINATE:g}")
    f_raw = np.asarray(faces)
    if f_raw.dtype.kind not in "iu":
        if f_raw.dtype.kind != "f" or not np.all(np.isfinite(f_raw)) or np.any(f_raw % 1 != 0):
            raise ArgumentError("faces", "must be integer vertex indices")
    # integer faces are tested in their own type (no int64 copy first)
    f = check_rows("faces", f_raw, 3, f_raw.dtype if f_raw.dtype.kind in "iu" else np.int64)
    if len(f) == 0:
        raise ArgumentError("faces", "need at least one face")
    if int(f.min()) < 0 or int(f.max()) >= len(v):
        raise ArgumentError("faces", f"indices must be in [0, {len(v) - 1}]")
    n = None
    if isinstance(vertex_normals, wp.array):
        if vertex_normals.dtype != wp.vec3 or vertex_normals.shape != (len(v),):
            raise ArgumentError("vertex_normals", f"expected a ({len(v)},) array of vec3")
        n = vertex_normals
    elif vertex_normals is not None:
        n = check_rows("vertex_normals", vertex_normals, 3)
        if len(n) != len(v):
            raise ArgumentError("vertex_normals", f"expected {len(v)} rows to match vertices")
    uv = None
    if uvs is not None:
        uv = check_rows("uvs", uvs, 2)
        if len(uv) != len(v):
            raise ArgumentError("uvs", f"expected {len(v)} rows to match vertices")
        # the kernels read uvs as float32 (texels, uv-mode noise): bounded as vertices are
        if len(uv) and max(float(uv.max()), -float(uv.min())) > MAX_COORDINATE:
            raise ArgumentError("uvs", f"texture coordinates must be within +-{MAX_COORDINATE:g}")
    return v, f.astype(np.int32), n, uv


def _groups(groups, n: int) -> tuple[np.ndarray, int]:
    """(int32 groups (n,), number of groups) from `groups` (n,) non-negative ints or None
    (every vertex its own group)."""
    if groups is None:
        return np.arange(n, dtype=np.int32), n
    g = np.asarray(groups)
    if g.shape != (n,) or g.dtype.kind not in "iu":
        raise ArgumentError("normal_groups", f"expected ({n},) integers")
    if n == 0:
        return g.astype(np.int32), 0
    lo, hi = int(g.min()), int(g.max())
    if lo < 0 or hi >= 2**31 - 1:
        raise ArgumentError("normal_groups", "must be in [0, 2^31 - 1)")
    return g.astype(np.int32, copy=False), hi + 1


def _launch_even(kernel, n: int, args, device: str) -> None:
    """Launch `kernel` over n threads: on CUDA once; on the CPU as one launch per core, each
    over an even share (these kernels are a few operations a thread: one launch's fixed
    cost matters, so no finer chunks than that). args(start, stop) -> (inputs, outputs)."""
    parts = 1 if not device.startswith("cpu") or n < 1 << 16 else _runtime.cpu_threads()
    bounds = [n * k // parts for k in range(parts + 1)]

    def run(k: int) -> None:
        inputs, outputs = args(bounds[k], bounds[k + 1])
        wp.launch(
            kernel, dim=bounds[k + 1] - bounds[k], inputs=inputs, outputs=outputs, device=device
        )

    if parts == 1:
        run(0)
        return
    for f in [_runtime._executor().submit(run, k) for k in range(parts)]:
        f.result()


def smooth_normals_device(vertices, faces, groups, n_groups: int, device: str):
    """Smooth normals on the device from arrays already there (see `smooth_normals`).

    vertices : wp.array of vec3d (S,); faces : wp.array of vec3i (F,); groups :
    wp.array of int32 (S,), each in [0, n_groups). Returns a wp.array of vec3 (S,).
    """
    n_faces = faces.shape[0]
    n_corners = 3 * n_faces
    key = wp.empty(2 * n_corners, dtype=wp.int32, device=device)  # 2x: the sort's scratch
    corner = wp.empty(2 * n_corners, dtype=wp.int32, device=device)
    # on the CPU each launch is split over the cores (chunks of threads, `offset` apart);
    # every thread writes its own outputs, so the split changes no result
    _launch_even(
        mesh_corner_groups,
        n_corners,
        lambda a, b: ([faces, groups, n_faces, a], [key, corner]),
        device,
    )
    wp.utils.radix_sort_pairs(
        key, corner, n_corners, end_bit=max(1, int(n_groups - 1).bit_length())
    )
    group_sum = wp.zeros(max(n_groups, 1), dtype=wp.vec3d, device=device)
    _launch_even(
        mesh_group_sums,
        n_corners,
        lambda a, b: ([key, corner, n_corners, n_faces, vertices, faces, a], [group_sum]),
        device,
    )
    normals = wp.empty(vertices.shape[0], dtype=wp.vec3, device=device)
    _launch_even(
        mesh_vertex_normals,
        vertices.shape[0],
        lambda a, b: ([groups[a:b], group_sum], [normals[a:b]]),
        device,
    )
    return normals


def smooth_normals(vertices, faces, groups=None, device=None):
    """Area-weighted smooth vertex normals, computed on the device (module docstring).

    Parameters
    ----------
    vertices : (S, 3) float (float64 for the sums)
    faces : (F, 3) int indexing the vertices
    groups : (S,) int, optional: vertices of one group share their normal, the sum over
        the faces of every vertex in the group (default: each vertex its own group)
    device : Warp device

    Returns
    -------
    normals : wp.array of vec3 (S,) on `device`, unit (float32 rounding of the float64
        unit vector); +z where the group is on no face or its sum vanishes
    """
    dev = _runtime.resolve_device(device)
    load_stage(dev)
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int32)
    g, n_groups = _groups(groups, len(v))
    return smooth_normals_device(
        wp.array(v, dtype=wp.vec3d, device=dev),
        wp.array(f, dtype=wp.vec3i, device=dev),
        wp.array(g, dtype=wp.int32, device=dev),
        n_groups,
        dev,
    )


def smooth_normals_reference(vertices, faces, groups=None) -> np.ndarray:
    """The numpy twin of `smooth_normals`: (S, 3) float64 unit normals.

    Face normals (p1 - p0) x (p2 - p0) summed per group by bincount, one sum per corner
    slot, normalised, +z where the sum vanishes.
    """
    p = np.asarray(vertices, dtype=np.float64)
    tri = np.asarray(faces, dtype=np.int64)
    g, n_groups = _groups(groups, len(p))
    a, b, c = (p[tri[:, k]] for k in range(3))
    face_n = np.cross(b - a, c - a)
    total = np.zeros((n_groups, 3))
    for k in range(3):
        idx = g[tri[:, k]]
        total += np.column_stack(
            [np.bincount(idx, weights=face_n[:, j], minlength=n_groups) for j in range(3)]
        )
    total = total[g]
    length = np.linalg.norm(total, axis=1)
    bad = ~(length > 1e-300)
    out = total / np.where(bad, 1.0, length)[:, None]
    out[bad] = (0.0, 0.0, 1.0)
    return out


def gather_rows(values, index) -> np.ndarray:
    """values[index] as numpy (m, 3) float64, for numpy rows or a Warp array of vec3 (of
    which only those rows come to the host)."""
    if not isinstance(values, wp.array):
        return np.asarray(values, dtype=np.float64)[index]
    device = str(values.device)
    load_stage(device)
    k = wp.array(np.asarray(index, dtype=np.int32), dtype=wp.int32, device=device)
    rows = wp.empty(len(k), dtype=wp.vec3, device=device)
    wp.launch(mesh_gather_rows, dim=len(k), inputs=[values, k], outputs=[rows], device=device)
    return rows.numpy().astype(np.float64)


class RayMesh:
    """A mesh on a device, with its BVH: build once, render many times.

    vertices : (V, 3) float; faces : (F, 3) int; vertex_normals : (V, 3), optional, or a
    wp.array of vec3 (V,) already on `device`; uvs : (V, 2), optional; normal_groups :
    (V,) int, optional: without vertex_normals, smooth normals over these groups are
    computed on the device (`smooth_normals`). `build_seconds` is the BVH build time,
    `normals_seconds` that of the smooth normals; `geometry` is the
    `interaction.MeshGeometry` the ray kernels read.

    build False checks and uploads the mesh (and makes its normals) but leaves the BVH to
    `build()`, which `render_mesh` calls: a server checks and uploads an upload once, while
    it reads the request, and builds the BVH in the worker that renders it.
    `vertices_np`, `faces_np`, `uvs_np` are the checked host arrays (float64, int32,
    float64 or None).
    """

    def __init__(
        self,
        vertices,
        faces,
        vertex_normals=None,
        uvs=None,
        device=None,
        normal_groups=None,
        build=True,
    ):
        v, f, n, uv = check_mesh(vertices, faces, vertex_normals, uvs)
        self.device = _runtime.resolve_device(device)
        dev = self.device
        load_stage(dev)
        self.vertices_np, self.faces_np, self.uvs_np = v, f, uv
        lo, hi = bounding_box(v)
        self.diagonal = max(float(np.linalg.norm(hi - lo)), 1e-12)
        # float64 up once: the normals' sums read it, the ray kernels its float32 copy
        vertices64 = wp.array(np.ascontiguousarray(v), dtype=wp.vec3d, device=dev)
        self.vertices = wp.empty(len(v), dtype=wp.vec3, device=dev)
        wp.launch(
            mesh_to_float32, dim=len(v), inputs=[vertices64], outputs=[self.vertices], device=dev
        )
        self.faces = wp.array(f, dtype=wp.vec3i, device=dev)
        self.normals_seconds = 0.0
        if n is None and normal_groups is not None:
            g, n_groups = _groups(normal_groups, len(v))
            start = time.perf_counter()
            groups = wp.array(g, dtype=wp.int32, device=dev)
            n = smooth_normals_device(vertices64, self.faces, groups, n_groups, dev)
            wp.synchronize_device(dev)
            self.normals_seconds = time.perf_counter() - start
        self.has_normals = n is not None
        self.has_uvs = uv is not None
        if isinstance(n, wp.array):
            if str(n.device) != dev:
                raise ArgumentError("vertex_normals", f"on {n.device}, the mesh on {dev}")
            self.normals = n
        else:
            self.normals = wp.array(
                (n if n is not None else np.zeros((1, 3))).astype(np.float32),
                dtype=wp.vec3,
                device=dev,
            )
        self.uvs = wp.array(
            (uv if uv is not None else np.zeros((1, 2))).astype(np.float32),
            dtype=wp.vec2,
            device=dev,
        )
        self.mesh = None
        self.build_seconds = 0.0
        self._geo = None
        self._parked = None
        if build:
            self.build()

    def park(self) -> None:
        """Keep the device arrays on the host and free them on the device, until `build`
        puts them back: a render that waits in a job queue then holds no device memory
        (the smooth normals made on the device come back as they were, bit for bit)."""
        if self.mesh is not None or self._parked is not None:
            return
        self._parked = tuple(a.numpy() for a in (self.vertices, self.faces, self.normals, self.uvs))
        self.vertices = self.faces = self.normals = self.uvs = None

    def build(self) -> None:
        """Build the BVH (once: later calls do nothing); a parked mesh goes back first."""
        if self.mesh is not None:
            return
        dev = self.device
        if self._parked is not None:
            v, f, n, uv = self._parked
            self.vertices = wp.array(v, dtype=wp.vec3, device=dev)
            self.faces = wp.array(f, dtype=wp.vec3i, device=dev)
            self.normals = wp.array(n, dtype=wp.vec3, device=dev)
            self.uvs = wp.array(uv, dtype=wp.vec2, device=dev)
            self._parked = None
        indices = self.faces.view(wp.int32).flatten()  # the faces' own memory, flat
        wp.synchronize_device(dev)
        start = time.perf_counter()
        constructor = BVH_CONSTRUCTOR["cpu" if dev.startswith("cpu") else "cuda"]
        self.mesh = wp.Mesh(points=self.vertices, indices=indices, bvh_constructor=constructor)
        wp.synchronize_device(dev)
        self.build_seconds = time.perf_counter() - start
        self._geo = self._geometry()

    @property
    def geometry(self) -> MeshGeometry:
        """The ray kernels' struct; the BVH is built first when it is not yet."""
        self.build()
        return self._geo

    def _geometry(self) -> MeshGeometry:
        """The struct the ray kernels read: built once, passed to every launch."""
        geo = MeshGeometry()
        geo.mesh = self.mesh.id
        geo.vertices = self.vertices
        geo.faces = self.faces
        geo.normals = self.normals
        geo.has_normals = int(self.has_normals)
        geo.uvs = self.uvs
        geo.has_uvs = int(self.has_uvs)
        geo.max_derivative = MAX_DERIVATIVE_DIAGONALS * self.diagonal
        return geo


__all__ = [
    "BVH_CONSTRUCTOR",
    "MAX_COORDINATE",
    "RayMesh",
    "check_mesh",
    "gather_rows",
    "smooth_normals",
    "smooth_normals_reference",
]

"""Meshes for rendering: checks of the arrays a caller gives, and the BVH on a device.

`check_mesh` is what renders, bakes and the service accept (finite coordinates within
+-MAX_COORDINATE, integer faces indexing the vertices, optional per-vertex normals and
uvs); `RayMesh` uploads a checked mesh once, builds its `wp.Mesh` BVH and the
`MeshGeometry` struct every ray launch reads.
"""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from . import _runtime
from .args import check_rows
from .interaction import MeshGeometry
from .raycast import MAX_DERIVATIVE_DIAGONALS

MAX_COORDINATE = 1.0e12  # float32 kernels square lengths: keep them far from overflow


def check_mesh(vertices, faces, vertex_normals=None, uvs=None):
    """Validated float64 vertices (V, 3), int32 faces (F, 3), normals (V, 3), uvs (V, 2)."""
    v = check_rows("vertices", vertices, 3)
    if len(v) < 3:
        raise ValueError(f"vertices: need at least 3, got {len(v)}")
    if np.abs(v).max() > MAX_COORDINATE:
        raise ValueError(f"vertices: coordinates must be within +-{MAX_COORDINATE:g}")
    f_raw = np.asarray(faces)
    if f_raw.dtype.kind not in "iu":
        if f_raw.dtype.kind != "f" or not np.all(np.isfinite(f_raw)) or np.any(f_raw % 1 != 0):
            raise ValueError("faces: must be integer vertex indices")
    f = check_rows("faces", f_raw, 3, np.int64)
    if len(f) == 0:
        raise ValueError("faces: need at least one face")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"faces: indices must be in [0, {len(v) - 1}]")
    n = None
    if vertex_normals is not None:
        n = check_rows("vertex_normals", vertex_normals, 3)
        if len(n) != len(v):
            raise ValueError(f"vertex_normals: expected {len(v)} rows to match vertices")
    uv = None
    if uvs is not None:
        uv = check_rows("uvs", uvs, 2)
        if len(uv) != len(v):
            raise ValueError(f"uvs: expected {len(v)} rows to match vertices")
    return v, f.astype(np.int32), n, uv


class RayMesh:
    """A mesh on a device, with its BVH: build once, render many times.

    vertices : (V, 3) float; faces : (F, 3) int; vertex_normals : (V, 3), optional;
    uvs : (V, 2), optional. `build_seconds` is the BVH build time; `geometry` is the
    `interaction.MeshGeometry` the ray kernels read.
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
        self.geometry = self._geometry()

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


__all__ = ["MAX_COORDINATE", "RayMesh", "check_mesh"]

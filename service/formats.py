"""Wire formats: .npy arrays, meshes (`service.meshio`) and images (OpenImageIO).

Arrays travel as .npy in both directions without Python lists: a multipart upload is read
by `np.load` straight from its spooled file, a response is the .npy header plus the raw
buffer. Meshes are parsed from memory with an allowlisted `file_type` (never the client's
file name) by `service.meshio`. OpenImageIO's Python API writes files, so images go
through a temp file.
"""

from __future__ import annotations

import io
import os
import tempfile
from dataclasses import dataclass

import numpy as np

from . import meshio
from .problems import Problem

NPY = "application/x-npy"
PLY = "application/x-ply"
GLB = "model/gltf-binary"
MESH_FORMATS = meshio.MESH_FORMATS
IMAGE_TYPES = {"png": "image/png", "exr": "image/x-exr", "tiff": "image/tiff"}


# -- npy -------------------------------------------------------------------------------------


def read_npy(file, field: str) -> np.ndarray:
    """A numeric array from an .npy stream (no pickles, no object arrays)."""
    try:
        arr = np.load(file, allow_pickle=False)
    except Exception as exc:
        raise Problem(422, f"{field}: not a readable .npy array ({exc})", field=field) from exc
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        raise Problem(422, f"{field}: expected a numeric .npy array", field=field)
    return arr


def npy_parts(values: np.ndarray, part_bytes: int = 1 << 20):
    """(.npy header bytes, memoryviews of the buffer in parts): a response without copies."""
    values = np.ascontiguousarray(values)
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, np.lib.format.header_data_from_array_1_0(values))
    flat = memoryview(values.reshape(-1).view(np.uint8))
    return buf.getvalue(), [flat[k : k + part_bytes] for k in range(0, len(flat), part_bytes)]


def wants(accept: str | None, media_type: str) -> bool:
    return bool(accept) and media_type in accept


# -- meshes ----------------------------------------------------------------------------------


def mesh_format(filename: str | None, override: str | None) -> str:
    """The mesh format: the `format` field, else the file extension; allowlisted (else 415)."""
    fmt = override
    if not fmt and filename and "." in filename:
        fmt = filename.rsplit(".", 1)[1]
    fmt = (fmt or "").lower().lstrip(".")
    if fmt not in MESH_FORMATS:
        raise Problem(
            415,
            f"format: unsupported mesh format {fmt or '(none)'!r}; use one of "
            f"{', '.join(MESH_FORMATS)}",
            field="format",
        )
    return fmt


@dataclass
class UploadedMesh:
    """A parsed upload as the ray caster and the baker take it (`meshio.Scene.render_mesh`):
    vertices (S, 3) float64 world space, normals (S, 3), faces (F, 3) int or None (a point
    cloud), uvs (S, 2) float64 or None; `scene` the file as read (file vertices, objects,
    up axis, changes) and `vertex` (S,) the file vertex of each row."""

    vertices: np.ndarray
    normals: np.ndarray | None
    faces: np.ndarray | None
    uvs: np.ndarray | None
    scene: meshio.Scene | None = None
    vertex: np.ndarray | None = None


def load_mesh(data: bytes, fmt: str, max_vertices: int, max_faces: int, up: str | None = None):
    """(scene, vertices (V, 3) float64, normals (V, 3) or None, faces (F, 3) int or None)
    at the file's own vertices, in the file's order (see `meshio`).

    Counts are checked (413) before any per-vertex work.
    """
    scene = meshio.read_mesh(data, fmt, max_vertices, max_faces, up)
    faces = None
    if scene.has_faces:
        faces = np.concatenate([o.vertex[o.triangles] for o in scene.objects if len(o.triangles)])
    return scene, scene.points, scene.point_normals(), faces


def read_mesh(
    data: bytes, fmt: str, max_vertices: int, max_faces: int, up: str | None = None
) -> UploadedMesh:
    """The upload as an `UploadedMesh` (split vertices for rendering and baking).

    Counts are checked (413) before any per-vertex work.
    """
    scene = meshio.read_mesh(data, fmt, max_vertices, max_faces, up)
    if not scene.has_faces:
        return UploadedMesh(scene.points, None, None, None, scene, np.arange(len(scene.points)))
    vertices, faces, normals, uvs, vertex = scene.render_mesh()
    return UploadedMesh(vertices, normals, faces, uvs, scene, vertex)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (V, 3); a vertex on no face (or only degenerate ones)
    gets +z, since any tangent plane is as good as another there.

    Computed here rather than by trimesh, whose fast path needs scipy.
    """
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # |.| = 2 * area
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_n)
    length = np.linalg.norm(normals, axis=1)
    bad = length < 1e-300
    normals[bad] = (0.0, 0.0, 1.0)
    length[bad] = 1.0
    return normals / length[:, None]


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal tangents (t1, t2), each (V, 3), perpendicular to unit normals (V, 3)."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(normals, t1)


def mean_edge_lengths(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) mean length of the distinct edges at each vertex (0 for a vertex on no face)."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    edges = np.unique(edges, axis=0)
    length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    total = np.zeros(len(vertices))
    count = np.zeros(len(vertices))
    for k in range(2):
        np.add.at(total, edges[:, k], length)
        np.add.at(count, edges[:, k], 1.0)
    return total / np.maximum(count, 1.0)


def surface_footprints(normals: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(V, 3, 2) footprints: columns radius * t1, radius * t2 in each tangent plane."""
    t1, t2 = tangent_frames(normals)
    return np.stack([t1, t2], axis=2) * np.asarray(radius, dtype=np.float64).reshape(-1, 1, 1)


def grey(values: np.ndarray, sigma: float) -> np.ndarray:
    """The documented value-to-[0, 1] map: clamp(1/2 + x / (6 sigma), 0, 1)."""
    return np.clip(0.5 + values.astype(np.float64) / (6.0 * sigma), 0.0, 1.0)


def ply_bytes(scene: meshio.Scene, values, sigma: float) -> tuple[bytes, list[str]]:
    """Binary PLY of the file vertices with values (see `meshio.writers.ply_bytes`)."""
    return meshio.ply_bytes(scene, np.asarray(values), sigma)


def glb_bytes(scene: meshio.Scene, values, sigma: float) -> tuple[bytes, list[str]]:
    """GLB of the scene with COLOR_0 (linear grey) and `_NOISE` (`meshio.glb_bytes`)."""
    return meshio.glb_bytes(scene, np.asarray(values), sigma)


# -- images ----------------------------------------------------------------------------------


def image_bytes(pixels: np.ndarray, fmt: str, bit_depth: int = 8) -> bytes:
    """One-channel image bytes through OpenImageIO.

    pixels : (H, W) float32; raw values for EXR/TIFF, already in [0, 1] for PNG.
    """
    import OpenImageIO as oiio

    if fmt == "png":
        return encode(quantize(pixels[:, :, None], bit_depth), fmt)
    return encode(pixels[:, :, None].astype(np.float32), fmt, oiio.FLOAT)


def quantize(pixels: np.ndarray, bit_depth: int = 8) -> np.ndarray:
    """[0, 1] floats (clamped) as uint8 or uint16 integers, rounded to nearest."""
    top, dtype = (255, np.uint8) if bit_depth == 8 else (65535, np.uint16)
    return np.round(np.clip(pixels, 0.0, 1.0) * top).astype(dtype)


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


RENDER_TYPES = {
    "png": "image/png",
    "jpeg": "image/jpeg",
    "exr": "image/x-exr",
    "tiff": "image/tiff",
}
EXR_RENDER_CHANNELS = ["R", "G", "B", "A", "noise", "Z", "N.x", "N.y", "N.z"]
# zlib level 1 with the 'sub' row filter: half the encode time of libpng's defaults for a
# few per cent more bytes (512 x 512 render: ~20 ms instead of ~40 ms on one CPU core)
FAST_PNG = {"png:compressionLevel": 1, "png:filter": 16}


def render_bytes(result, fmt: str, quality: int = 90) -> bytes:
    """A `warp_kernels.raycast.RenderResult` as image bytes.

    png : 8-bit RGB, round(clamp(color, 0, 1) 255), fast zlib settings; jpeg the same at
    `quality`; tiff 16-bit RGB; exr float32 R G B, A (coverage), `noise` (raw value),
    Z (camera depth, inf on the background), N.x N.y N.z (world normal).
    """
    import OpenImageIO as oiio

    color = result.color
    if fmt == "png":
        return encode(quantize(color, 8), "png", attributes=FAST_PNG)
    if fmt == "jpeg":
        return encode(quantize(color, 8), "jpeg", attributes={"Compression": f"jpeg:{quality}"})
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

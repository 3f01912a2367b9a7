"""Wire formats: .npy arrays, meshes (trimesh) and images (OpenImageIO).

Arrays travel as .npy in both directions without Python lists: a multipart upload is read
by `np.load` straight from its spooled file, a response is the .npy header plus the raw
buffer. Meshes are parsed from memory with an allowlisted `file_type` (never the client's
file name). OpenImageIO's Python API writes files, so images go through a temp file.
"""

from __future__ import annotations

import io
import os
import tempfile
from dataclasses import dataclass

import numpy as np

from .problems import Problem

NPY = "application/x-npy"
PLY = "application/x-ply"
GLB = "model/gltf-binary"
MESH_FORMATS = ("obj", "ply", "stl", "off", "glb")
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
    """A parsed upload: vertices (V, 3) float64, normals (V, 3) or None (area-weighted, from
    the faces), faces (F, 3) int or None (a point cloud), uvs (V, 2) float64 or None."""

    vertices: np.ndarray
    normals: np.ndarray | None
    faces: np.ndarray | None
    uvs: np.ndarray | None


def load_mesh(data: bytes, fmt: str, max_vertices: int, max_faces: int):
    """(vertices (V, 3) float64, normals (V, 3) or None, faces (F, 3) int or None).

    Counts are checked (413) before any per-vertex work.
    """
    mesh = read_mesh(data, fmt, max_vertices, max_faces)
    return mesh.vertices, mesh.normals, mesh.faces


def read_mesh(data: bytes, fmt: str, max_vertices: int, max_faces: int) -> UploadedMesh:
    """The upload as an `UploadedMesh`, texture coordinates included when the file has them.

    Counts are checked (413) before any per-vertex work.
    """
    import trimesh

    if not data:
        raise Problem(422, "mesh: empty upload", field="mesh")
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=fmt, process=False)
        if isinstance(loaded, trimesh.Scene):
            geoms = list(loaded.dump()) if loaded.geometry else []
            meshes = [g for g in geoms if isinstance(g, trimesh.Trimesh)]
            if meshes:
                loaded = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
            elif geoms:
                loaded = geoms[0]
            else:
                raise ValueError("no geometry in the file")
    except Problem:
        raise
    except Exception as exc:
        raise Problem(422, f"mesh: could not read the {fmt} file ({exc})", field="mesh") from exc
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise Problem(422, "mesh: the file holds no vertices", field="mesh")
    if len(vertices) > max_vertices:
        raise Problem(
            413,
            f"mesh: {len(vertices)} vertices, more than the limit of {max_vertices}",
            field="mesh",
        )
    if not np.all(np.isfinite(vertices)):
        raise Problem(422, "mesh: vertices contain NaN or infinite values", field="mesh")
    faces = None
    normals = None
    uvs = None
    if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
        faces = np.asarray(loaded.faces)
        if len(faces) > max_faces:
            raise Problem(
                413, f"mesh: {len(faces)} faces, more than the limit of {max_faces}", field="mesh"
            )
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise Problem(422, "mesh: face indices out of range", field="mesh")
        normals = vertex_normals(vertices, faces)
        visual = getattr(loaded, "visual", None)
        uv = getattr(visual, "uv", None) if getattr(visual, "kind", None) == "texture" else None
        if uv is not None and np.shape(uv) == (len(vertices), 2) and np.isfinite(uv).all():
            uvs = np.asarray(uv, dtype=np.float64)
    return UploadedMesh(vertices, normals, faces, uvs)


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


def ply_bytes(vertices, faces, values, sigma: float) -> bytes:
    """Binary PLY: x y z, red green blue alpha (grey map), `noise` (float), faces if any."""
    n = len(vertices)
    g = np.round(grey(values, sigma) * 255).astype(np.uint8)
    vdt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    vdt += [(c, "u1") for c in ("red", "green", "blue", "alpha")] + [("noise", "<f4")]
    vert = np.empty(n, dtype=vdt)
    vert["x"], vert["y"], vert["z"] = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    vert["red"] = vert["green"] = vert["blue"] = g
    vert["alpha"] = 255
    vert["noise"] = values
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment gabortex noise values per vertex",
        f"element vertex {n}",
        *[f"property {'float' if t == '<f4' else 'uchar'} {name}" for name, t in vdt],
    ]
    body = [vert.tobytes()]
    if faces is not None and len(faces):
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
        fdt = np.dtype([("n", "u1"), ("v", "<i4", (3,))])
        face = np.empty(len(faces), dtype=fdt)
        face["n"] = 3
        face["v"] = faces
        body.append(face.tobytes())
    header.append("end_header")
    return ("\n".join(header) + "\n").encode() + b"".join(body)


def glb_bytes(vertices, faces, values, sigma: float) -> bytes:
    """GLB: the mesh (or points) with COLOR_0 (grey map) and a `_NOISE` float attribute."""
    import trimesh

    g = np.round(grey(values, sigma) * 255).astype(np.uint8)
    colors = np.column_stack([g, g, g, np.full_like(g, 255)])
    if faces is not None and len(faces):
        geom = trimesh.Trimesh(vertices, faces, process=False, vertex_colors=colors)
        geom.vertex_attributes["_NOISE"] = values.astype(np.float32)
    else:
        geom = trimesh.PointCloud(vertices, colors=colors)
    return trimesh.Scene(geom).export(file_type="glb")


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


def textured_glb_bytes(vertices, faces, uvs, image: np.ndarray, normals=None) -> bytes:
    """GLB of a mesh whose PBR base colour is `image` (H, W, 3) uint8 over `uvs` (V, 2).

    Row 0 of the image is its top (v = 1 in trimesh's OpenGL-style uvs; the exporter flips
    v into glTF's top-left convention).
    """
    import trimesh
    from PIL import Image

    material = trimesh.visual.material.PBRMaterial(
        baseColorTexture=Image.fromarray(np.ascontiguousarray(image), mode="RGB"),
        metallicFactor=0.0,
        roughnessFactor=0.8,
    )
    visual = trimesh.visual.TextureVisuals(uv=np.asarray(uvs, dtype=np.float64), material=material)
    mesh = trimesh.Trimesh(vertices, faces, vertex_normals=normals, visual=visual, process=False)
    return trimesh.Scene(mesh).export(file_type="glb")

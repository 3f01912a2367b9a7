"""Helpers for the client tests: decoding what the server sent, and the core's values for
the same request computed here (mesh normals and footprints by this module's own numpy,
not the service's, so that a service bug cannot cancel out)."""

from __future__ import annotations

import io
import os
import struct
import tempfile

import numpy as np
import trimesh


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def read_image(data: bytes, suffix: str) -> dict[str, np.ndarray]:
    """Image bytes -> {channel name: (H, W) array in the file's own pixel type}."""
    import OpenImageIO as oiio

    fd, path = tempfile.mkstemp(suffix=suffix)
    with os.fdopen(fd, "wb") as f:
        f.write(bytes(data))
    try:
        inp = oiio.ImageInput.open(path)
        assert inp is not None, oiio.geterror()
        spec = inp.spec()
        pixels = np.asarray(inp.read_image(spec.format))
        inp.close()
    finally:
        os.remove(path)
    pixels = pixels.reshape(spec.height, spec.width, spec.nchannels)
    return {name: pixels[:, :, k] for k, name in enumerate(spec.channelnames)}


def grey(values, sigma: float, top: int) -> np.ndarray:
    """The documented grey map as integers: round(clamp(1/2 + x / (6 sigma), 0, 1) top)."""
    g = np.clip(0.5 + np.asarray(values, dtype=np.float64) / (6.0 * sigma), 0.0, 1.0)
    return np.round(g * top).astype(np.int64)


def load_mesh(source) -> trimesh.Trimesh:
    """A mesh file (path or bytes with a suffix) as the server reads it: unprocessed."""
    if isinstance(source, tuple):
        data, fmt = source
        return trimesh.load(io.BytesIO(data), file_type=fmt, process=False)
    return trimesh.load(source, process=False)


def area_weighted_normals(vertices, faces) -> np.ndarray:
    """(V, 3) unit vertex normals: the sum of the adjacent faces' area vectors."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    tri = vertices[faces]
    face = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def edge_footprints(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """(normals (V, 3), footprints (V, 3, 2)) of `"footprint": "edges"`: each vertex's
    tangent plane, 1-sigma radius half the mean length of its edges."""
    normals = area_weighted_normals(mesh.vertices, mesh.faces)
    edges, lengths = mesh.edges_unique, mesh.edges_unique_length
    n = len(mesh.vertices)
    total = np.bincount(edges.ravel(), np.repeat(lengths, 2), minlength=n)
    radius = 0.5 * total / np.bincount(edges.ravel(), minlength=n)
    axis = np.eye(3)[np.argmin(np.abs(normals), axis=1)]  # the least parallel axis
    t1 = np.cross(normals, axis)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    return normals, np.stack([t1, t2], axis=2) * radius.reshape(-1, 1, 1)


def texture_values(
    noise, width: int, height: int, extent=(0.0, 0.0, 1.0, 1.0), output: str = "value"
) -> np.ndarray:
    """(height, width) core values of /v1/texture ((height, width, 2) for the gradient):
    texel centres, half-texel footprints."""
    u0, v0, u1, v1 = extent
    du, dv = (u1 - u0) / width, (v1 - v0) / height
    j, i = np.mgrid[0:height, 0:width]
    points = np.column_stack([u0 + (i.ravel() + 0.5) * du, v0 + (j.ravel() + 0.5) * dv])
    footprint = np.zeros((len(points), 2, 2))
    footprint[:, 0, 0], footprint[:, 1, 1] = 0.5 * du, 0.5 * dv
    values = noise.evaluate(points, footprint=footprint, mode="planar", device="cpu", output=output)
    return values.reshape(height, width, *values.shape[1:])


def library_render(mesh: trimesh.Trimesh, noise, width: int, height: int, **kw):
    """The core's render of the mesh framed as the server frames it (no camera position)."""
    from warp_kernels import render
    from warp_kernels.camera import frame_mesh

    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    camera = frame_mesh(vertices, width, height)
    return render.render(
        vertices,
        np.asarray(mesh.faces),
        noise,
        camera,
        vertex_normals=area_weighted_normals(vertices, mesh.faces),
        device="cpu",
        **kw,
    )

"""Helpers for the integration suite: .npy bodies, problem+json checks, image decoding,
meshes in every upload format."""

from __future__ import annotations

import io
import os
import tempfile

import numpy as np

PROBLEM = "application/problem+json"
NPY = "application/x-npy"
NOISE = {"frequency": 6.0, "impulses": 8.0, "seed": 3}


def npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(arr))
    return buf.getvalue()


def from_npy(data: bytes) -> np.ndarray:
    return np.load(io.BytesIO(data), allow_pickle=False)


def assert_problem(response, status: int, field: str | None = None) -> dict:
    """An RFC 9457 problem+json body with this status, naming `field` among its errors."""
    assert response.status_code == status, (response.status_code, response.text[:500])
    assert response.headers["content-type"].startswith(PROBLEM), response.headers
    body = response.json()
    assert body["status"] == status
    assert body["title"] and body["detail"] and body["type"].startswith("https://")
    if field is not None:
        fields = [e.get("field") for e in body.get("errors", [])]
        assert field in fields, (field, body)
    return body


def rng_points(n: int, dim: int = 3, seed: int = 0, scale: float = 1.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale, scale, (n, dim))


def decode_image(data: bytes, suffix: str):
    """(format name, spec, pixels (H, W, C) float32) of an image, read by OpenImageIO."""
    import OpenImageIO as oiio

    fd, path = tempfile.mkstemp(suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        inp = oiio.ImageInput.open(path)
        assert inp is not None, oiio.geterror()
        try:
            spec = inp.spec()
            pixels = inp.read_image(format="float")
            name = inp.format_name()
        finally:
            inp.close()
    finally:
        os.unlink(path)
    return (
        name,
        spec,
        np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels),
    )


def sphere(subdivisions: int = 2):
    import trimesh

    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.8)


def area_weighted_normals(vertices, faces) -> np.ndarray:
    """(V, 3) unit vertex normals: the sum of the adjacent faces' area vectors."""
    vertices = np.asarray(vertices, dtype=np.float64)
    tri = vertices[np.asarray(faces)]
    face = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, np.asarray(faces)[:, k], face)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def half_mean_edges(mesh) -> np.ndarray:
    """(V,) half the mean length of the distinct edges at each vertex (`"footprint":
    "edges"`)."""
    edges, lengths = mesh.edges_unique, mesh.edges_unique_length
    total = np.bincount(edges.ravel(), np.repeat(lengths, 2), minlength=len(mesh.vertices))
    return 0.5 * total / np.bincount(edges.ravel(), minlength=len(mesh.vertices))


def tangent_footprints(normals, radius) -> np.ndarray:
    """(V, 3, 2) footprints spanning each vertex's tangent plane with 1-sigma `radius` (V,);
    any orthonormal tangent pair gives the same filter (J J^T = r^2 (I - n n^T))."""
    normals = np.asarray(normals, dtype=np.float64)
    axis = np.eye(3)[np.argmin(np.abs(normals), axis=1)]  # the least parallel axis
    t1 = np.cross(normals, axis)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    return np.stack([t1, t2], axis=2) * np.asarray(radius, dtype=np.float64).reshape(-1, 1, 1)


def mesh_bytes(mesh, fmt: str) -> bytes:
    """The mesh in an upload format: obj, ply (binary), stl (binary), off, glb."""
    data = mesh.export(file_type=fmt)
    return data.encode() if isinstance(data, str) else bytes(data)


def read_ply_vertices(data: bytes) -> np.ndarray:
    """The vertex element of a binary little-endian PLY as a structured array."""
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert header[0] == "ply" and header[1] == "format binary_little_endian 1.0", header[:2]
    types = {"float": "<f4", "double": "<f8", "uchar": "u1", "int": "<i4", "uint": "<u4"}
    count, fields, in_vertex = 0, [], False
    for line in header:
        words = line.split()
        if words[0] == "element":
            in_vertex = words[1] == "vertex"
            if in_vertex:
                count = int(words[2])
        elif words[0] == "property" and in_vertex:
            fields.append((words[2], types[words[1]]))
    return np.frombuffer(data, dtype=np.dtype(fields), count=count, offset=end)


def read_glb_attribute(data: bytes, name: str) -> np.ndarray:
    """One vertex attribute (float32 or normalised uint8) of the first primitive of a GLB."""
    import json
    import struct

    magic, version, _ = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2
    json_len, json_type = struct.unpack_from("<I4s", data, 12)
    assert json_type == b"JSON"
    doc = json.loads(data[20 : 20 + json_len])
    bin_start = 20 + json_len + 8
    prim = doc["meshes"][0]["primitives"][0]
    acc = doc["accessors"][prim["attributes"][name]]
    view = doc["bufferViews"][acc["bufferView"]]
    comps = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc["type"]]
    dtype = {5126: np.float32, 5121: np.uint8}[acc["componentType"]]
    offset = bin_start + view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    arr = np.frombuffer(data, dtype=dtype, count=acc["count"] * comps, offset=offset)
    return arr.reshape(acc["count"], comps) if comps > 1 else arr

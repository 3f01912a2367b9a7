"""A mesh file's vertex and face counts as its headers state them, read without decoding
the mesh: for PLY, OFF, binary STL and glTF / GLB (its parsed JSON), the one check of the
limits, made before any per-element work. Formats that state no counts (OBJ, ASCII STL), and headers
that cannot be read, are counted by their reader instead (`check_declared` says which)."""

from __future__ import annotations

import struct

from service.meshio.errors import Limits, check_counts


def _ply_counts(data: bytes) -> tuple[int, int]:
    end = data.find(b"end_header", 0, 1 << 16)
    if end < 0:
        raise ValueError("no end_header in the first 64 KiB")
    counts = {}
    for line in data[:end].decode("latin-1").splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element":
            counts[parts[1]] = int(parts[2])
    return counts.get("vertex", 0), counts.get("face", 0)


def _off_counts(data: bytes) -> tuple[int, int]:
    tokens = []
    for line in data[: 1 << 16].decode("latin-1").splitlines():
        line = line.split("#", 1)[0].split()
        tokens += line
        if len(tokens) >= 3 and tokens[0].upper().endswith("OFF") and len(tokens) >= 4:
            return int(tokens[1]), int(tokens[2])
        if len(tokens) >= 3 and not tokens[0].upper().endswith("OFF"):
            return int(tokens[0]), int(tokens[1])
    raise ValueError("no counts line")


def _stl_counts(data: bytes) -> tuple[int, int]:
    """Three corners per triangle: what the reader decodes before it welds them. Only a
    binary file whose length matches its count states it (the decoder reads exactly that
    many); an ASCII file is counted after decoding."""
    if len(data) >= 84:
        (n,) = struct.unpack_from("<I", data, 80)
        if 84 + 50 * n == len(data):  # binary: a header, then 50 bytes per triangle
            return 3 * n, n
    raise ValueError("no declared count")


def _gltf_triangles(mode, count: int) -> int:
    """Triangles of a primitive of `count` indices, as `meshio.gltf` assembles them."""
    if mode in (None, 4):
        return count // 3
    if mode in (5, 6):  # strips and fans
        return max(count - 2, 0)
    return 0  # points and lines


def _gltf_counts(doc) -> tuple[int, int]:
    """Vertices and faces of every mesh instance the default scene places (nodes that
    share a mesh, or sit under a parent that is placed, count once per placement), which
    is what `meshio.gltf` reads: one object per placement. `doc` is a parsed
    `gltf.Document`, its nodes a forest (`gltf.parse` checked that): one visit a node."""
    from service.meshio import gltf

    accessors = doc.entries("accessors")

    def count(index) -> int:
        return int(accessors[index]["count"])

    per_mesh = []
    for mesh in doc.entries("meshes"):
        v = f = 0
        for prim in mesh.get("primitives") or []:
            position = (prim.get("attributes") or {}).get("POSITION")
            n = count(position) if position is not None else 0
            v += n
            indices = prim.get("indices")
            f += _gltf_triangles(prim.get("mode"), count(indices) if indices is not None else n)
        per_mesh.append((v, f))
    nodes = doc.entries("nodes")
    vertices = faces = 0
    for i, _ in gltf.walk(doc):
        mesh = nodes[i].get("mesh")
        if mesh is not None:
            vertices += per_mesh[mesh][0]
            faces += per_mesh[mesh][1]
    return vertices, faces


_COUNTS = {"ply": _ply_counts, "off": _off_counts, "stl": _stl_counts}
_COUNTS["glb"] = _gltf_counts
_COUNTS["gltf"] = _gltf_counts


def declared_counts(data, fmt: str) -> tuple[int, int] | None:
    """(vertices, faces) as the file's headers state them, instances included, read
    without decoding the mesh; None for a format that states no counts, or a header that
    cannot be read (the reader then counts, and the decoder says what is wrong). For
    glTF / GLB `data` is the parsed `gltf.Document`."""
    if fmt not in _COUNTS:
        return None
    try:
        return _COUNTS[fmt](data)
    except Exception:
        return None


def check_declared(limits: Limits, data, fmt: str) -> bool:
    """413 when the counts the headers state exceed the limits; True when they were
    checked here (the reader then checks nothing), False when the reader must count."""
    counts = declared_counts(data, fmt)
    if counts is None:
        return False
    check_counts(limits, *counts, declared=True)
    return True

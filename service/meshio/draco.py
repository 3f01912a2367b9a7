"""Draco-compressed glTF primitives (KHR_draco_mesh_compression) through DracoPy.

Each triangle primitive is one Draco mesh holding its POSITION, NORMAL, TEXCOORD_0 and
TANGENT attributes and its triangles; the primitive's accessors keep their counts, types
and (POSITION) bounds but no buffer view, and the extension names the compressed buffer
view and each attribute's Draco unique id, as the extension's specification asks. Draco
may reorder and merge vertices, so the counts and bounds are those of the decoded mesh
(decoded once here, as a viewer will): the accessors describe what a reader gets.

Quantization (Draco's bits per component): positions 14 (1/16384 of the mesh's largest
extent), normals 12 (octahedral; decoded unit length), texture coordinates 16 (1/65536
of their range: well below a texel of the largest bake); tangents are kept as float32,
so that their w stays exactly +1 or -1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EXTENSION = "KHR_draco_mesh_compression"
POSITION_BITS, NORMAL_BITS, TEXCOORD_BITS = 14, 12, 16
COMPRESSION_LEVEL = 7  # Draco's 0 (fastest) to 10 (smallest); 7 is its tools' default
# DracoPy's attribute_type of the named attributes (Draco's GeometryAttribute::Type)
_TYPES = {0: "POSITION", 1: "NORMAL", 3: "TEXCOORD_0"}


@dataclass
class Compressed:
    """One primitive's Draco bytes and what its accessors must say of the decoded mesh."""

    data: bytes
    vertex_count: int
    index_count: int
    ids: dict[str, int]  # glTF attribute -> Draco unique id
    position_min: list[float]
    position_max: list[float]


def compress(
    positions: np.ndarray,
    triangles: np.ndarray,
    normals: np.ndarray,
    uvs: np.ndarray,
    tangents: np.ndarray | None = None,
) -> Compressed:
    """One triangle mesh (glTF's attributes: uvs already v down) as Draco bytes."""
    import DracoPy

    data = DracoPy.encode(
        np.asarray(positions, dtype=np.float64),
        np.asarray(triangles, dtype=np.uint32).reshape(-1, 3),
        quantization_bits=POSITION_BITS,
        compression_level=COMPRESSION_LEVEL,
        normals=np.asarray(normals, dtype=np.float64),
        tex_coord=np.asarray(uvs, dtype=np.float64),
        normal_quantization_bits=NORMAL_BITS,
        tex_coord_quantization_bits=TEXCOORD_BITS,
        generic_attributes=(
            None if tangents is None else {"TANGENT": np.asarray(tangents, dtype=np.float32)}
        ),
    )
    decoded = DracoPy.decode(data)
    ids = {}
    for attribute in decoded.attributes:
        name = attribute.get("name") or _TYPES.get(attribute["attribute_type"])
        if name is not None:
            ids[name] = int(attribute["unique_id"])
    points = np.asarray(decoded.points, dtype=np.float32).reshape(-1, 3)
    return Compressed(
        data=data,
        vertex_count=len(points),
        index_count=int(np.asarray(decoded.faces).size),
        ids=ids,
        position_min=points.min(axis=0).astype(float).tolist() if len(points) else [],
        position_max=points.max(axis=0).astype(float).tolist() if len(points) else [],
    )


# -- reading ------------------------------------------------------------------------------

METADATA_FLAG = 0x8000  # the header's flag: a metadata block follows it
EDGEBREAKER = 1  # the header's encoder method (0: sequential connectivity)


def _varint(data: bytes, i: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if i >= len(data) or shift > 35:
            raise ValueError("a Draco count runs past its header")
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return value, i


MAX_METADATA_DEPTH = 16  # nested metadata elements read at most (names need one or two)


def _skip_metadata(data: bytes, i: int) -> int:
    """The offset past a Draco metadata block: per attribute (a count, then each one's id
    and element) and the file's element; an element is its entries (a byte-long key and a
    byte-long value each) and its named sub-elements."""

    def skip_bytes(i: int) -> int:
        if i >= len(data) or i + 1 + data[i] > len(data):
            raise ValueError("Draco metadata runs past the data")
        return i + 1 + data[i]

    def element(i: int, depth: int) -> int:
        if depth > MAX_METADATA_DEPTH:
            raise ValueError("Draco metadata nested too deep")
        entries, i = _varint(data, i)
        for _ in range(entries):
            i = skip_bytes(skip_bytes(i))  # key, value
        subs, i = _varint(data, i)
        for _ in range(subs):
            i = element(skip_bytes(i), depth + 1)  # its name, then it
        return i

    attributes, i = _varint(data, i)
    for _ in range(attributes):
        _, i = _varint(data, i)  # the attribute's id
        i = element(i, 0)
    return element(i, 0)


def header_counts(data: bytes) -> tuple[int, int]:
    """(vertices, faces) a Draco mesh's header declares, before anything is decoded.

    Written here because DracoPy only decodes whole meshes, and the limits must hold
    before a decoder allocates: a few bytes of Draco can stand for millions of regular
    triangles. The bitstream (Draco's specification, version 2.2, what every Draco encoder
    since 2018 writes): "DRACO", major and minor version, encoder type (1: a triangle
    mesh), method (0: sequential, 1: edgebreaker), 16-bit flags; then the connectivity
    header, its counts as varints: sequential, faces then points; edgebreaker, the
    traversal type, then encoded vertices and faces. An edgebreaker mesh may split
    vertices where its attributes have seams, to at most three a face. A metadata block
    (flag 0x8000: attribute names and such) sits between the two and is stepped over
    (`_skip_metadata`). Older bitstreams are refused.
    """
    if len(data) < 11 or data[:5] != b"DRACO":
        raise ValueError("not Draco data (no DRACO header)")
    major, minor, kind, method = data[5], data[6], data[7], data[8]
    flags = int.from_bytes(data[9:11], "little")
    if (major, minor) != (2, 2):
        raise ValueError(f"Draco bitstream {major}.{minor} is not supported (2.2 is)")
    if kind != 1:
        raise ValueError("the Draco data is not a triangle mesh")
    i = 11
    if flags & METADATA_FLAG:
        i = _skip_metadata(data, i)
    if method == EDGEBREAKER:
        i += 1  # the traversal decoder's type
    first, i = _varint(data, i)
    second, i = _varint(data, i)
    if method == EDGEBREAKER:
        return first, second  # encoded vertices, faces
    return second, first  # points, faces


def _decode_errors() -> tuple[type[BaseException], ...]:
    """What DracoPy raises for bytes it cannot decode (its FileTypeException and
    EncodingFailedException, and plain value errors of a mesh that makes no sense)."""
    import DracoPy

    return (DracoPy.FileTypeException, ValueError, RuntimeError, TypeError)


def decode(data: bytes, ids: dict[str, int]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """({glTF attribute: (points, width) array}, (faces, 3) int64) of a Draco mesh, each
    named attribute found by its Draco unique id (`ids`, the extension's `attributes`)."""
    import DracoPy

    mesh = DracoPy.decode(data)
    out = {}
    for name, unique_id in ids.items():
        attribute = mesh.get_attribute_by_unique_id(unique_id)
        if attribute is None:
            raise ValueError(f"{name}: no Draco attribute of unique id {unique_id}")
        out[name] = np.asarray(attribute["data"], dtype=np.float64).reshape(
            -1, int(attribute["num_components"])
        )
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    return out, faces


DECODE_ERRORS = _decode_errors()

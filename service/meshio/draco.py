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

"""STL (through trimesh) welded into shared vertices, and OFF polygons.

STL stores three corners per triangle and no shared vertices: corners at equal positions
(bit for bit) are welded into one file vertex, numbered in order of first appearance, so
that normals are smooth and every position has one value. OFF is read here (trimesh fans
its polygons): `OFF` / `COFF` header, counts, vertices, then `n i1 ... in` faces.
"""

from __future__ import annotations

import io

import numpy as np

from service.meshio.errors import MeshError, check_corners, check_counts
from service.meshio.polygons import triangulate, weld
from service.meshio.scene import MeshObject, Node, Scene
from service.meshio.tokens import (
    integers,
    line_starts,
    list_items,
    list_sizes,
    numbers_by_line,
    strip_comments,
)


def read_stl(data: bytes, limits, up: str) -> Scene:
    import trimesh.exchange.stl

    try:
        loaded = trimesh.exchange.stl.load_stl(io.BytesIO(data))
    except Exception as exc:
        raise MeshError("STL: not a readable file (neither binary nor ASCII STL)") from exc
    # a binary STL (or one ASCII solid) is one dict; several ASCII solids: one each
    solids = list(loaded["geometry"].values()) if "geometry" in loaded else [loaded]
    corners = [np.asarray(g["vertices"])[np.asarray(g["faces"])] for g in solids]
    corners = [c.reshape(-1, 3) for c in corners if c.size]
    if not corners:
        raise MeshError("STL: no triangles")
    flat = corners[0] if len(corners) == 1 else np.concatenate(corners)
    if not limits.counted:  # ASCII (a binary file's count was checked from its header)
        check_counts(limits, len(flat), len(flat) // 3)
    if not np.isfinite(flat).all():
        raise MeshError("STL: vertices contain NaN or infinite values")
    positions, index = weld(flat)
    triangles = index.reshape(-1, 3).astype(np.int32)
    obj = MeshObject.whole("mesh", positions, triangles)
    scene = Scene(positions, [obj], [Node("mesh", np.eye(4), obj=0)], [0], up, "stl")
    scene.note("welded")
    return scene


def read_off(data: bytes, limits, up: str) -> Scene:
    """OFF over its bytes (`meshio.tokens`): the counts checked against the limits and
    against the lines the file holds before a vertex or face array is made."""
    text = strip_comments(data)  # any byte that is not text fails as "not numbers"
    head = text.lstrip()
    word = head.split(None, 1)[0] if head else b""
    if not word.upper().endswith(b"OFF"):
        raise MeshError("OFF: the file does not start with OFF")
    body = memoryview(text)[len(text) - len(head) + len(word) :]
    # the count line, then nv vertex lines and nf face lines; later lines are not read
    first, _ = numbers_by_line(body, "OFF", max_lines=1)
    if len(first) < 2:
        raise MeshError("OFF: a bad count line")
    nv, nf = integers(first[:2], "OFF count line")
    if not limits.counted:  # a count line `meshio.counts` could not read
        check_counts(limits, nv, nf)
    if nv < 1 or nf < 0:
        raise MeshError("OFF: a bad count line")
    values, counts = numbers_by_line(body, "OFF", max_lines=1 + nv + nf)
    if len(counts) < 1 + nv + nf:
        raise MeshError(f"OFF: {nv} vertices and {nf} faces declared, fewer lines given")
    starts = line_starts(counts)
    vs, fs = starts[1 : 1 + nv], starts[1 + nv :]
    if counts[1 : 1 + nv].min() < 3:
        raise MeshError("OFF: vertices need three finite coordinates")
    positions = values[vs[:, None] + np.arange(3)]
    if not np.isfinite(positions).all():
        raise MeshError("OFF: vertices need three finite coordinates")
    sizes = list_sizes(values, fs, 0, "OFF faces")
    if len(sizes) and sizes.min() < 3:
        raise MeshError("OFF: a face needs at least 3 corners")
    check_corners(limits, sizes, "OFF: face")
    corners = list_items(values, counts[1 + nv :], fs, sizes, 0, None, "OFF faces")
    del values
    if len(corners) and (corners.min() < 0 or corners.max() >= nv):
        raise MeshError("OFF: face indices out of range")
    triangles = triangulate(positions, sizes, corners, limits)
    obj = MeshObject.whole("mesh", positions, triangles, sizes=sizes, corners=corners)
    scene = Scene(positions, [obj], [Node("mesh", np.eye(4), obj=0)], [0], up, "off")
    if len(sizes) and sizes.max() > 3:
        scene.note("triangulated")
    return scene

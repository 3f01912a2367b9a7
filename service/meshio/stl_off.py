"""STL (through trimesh) welded into shared vertices, and OFF polygons.

STL stores three corners per triangle and no shared vertices: corners at equal positions
(bit for bit) are welded into one file vertex, numbered in order of first appearance, so
that normals are smooth and every position has one value. OFF is read here (trimesh fans
its polygons): `OFF` / `COFF` header, counts, vertices, then `n i1 ... in` faces.
"""

from __future__ import annotations

import io

import numpy as np

from service.meshio.errors import MeshError, check_counts
from service.meshio.polygons import triangulate, weld
from service.meshio.scene import MeshObject, Node, Scene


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
    if limits is not None:  # ASCII (a binary file's count was checked from its header)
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
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MeshError("OFF: not a text file") from exc
    tokens = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            tokens.append(line.split())
    if not tokens or not tokens[0][0].upper().endswith("OFF"):
        raise MeshError("OFF: the file does not start with OFF")
    head = tokens[0][1:] or (tokens.pop(1) if len(tokens) > 1 else [])
    try:
        nv, nf = int(head[0]), int(head[1])
    except (IndexError, ValueError) as exc:
        raise MeshError("OFF: a bad count line") from exc
    if limits is not None:  # a count line `meshio.counts` could not read
        check_counts(limits, nv, nf)
    body = tokens[1:]
    if len(body) < nv + nf or nv < 1 or nf < 0:
        raise MeshError(f"OFF: {nv} vertices and {nf} faces declared, fewer lines given")
    try:
        positions = np.array([r[:3] for r in body[:nv]], dtype=np.float64)
        faces = [[int(x) for x in r[1 : 1 + int(r[0])]] for r in body[nv : nv + nf]]
    except ValueError as exc:
        raise MeshError("OFF: a vertex or face line holds something other than numbers") from exc
    if positions.shape != (nv, 3) or not np.isfinite(positions).all():
        raise MeshError("OFF: vertices need three finite coordinates")
    sizes = np.array([len(f) for f in faces], dtype=np.int64)
    corners = np.array([i for f in faces for i in f], dtype=np.int64)
    if len(corners) and (corners.min() < 0 or corners.max() >= nv):
        raise MeshError("OFF: face indices out of range")
    triangles = triangulate(positions, sizes, corners)
    obj = MeshObject.whole("mesh", positions, triangles, sizes=sizes, corners=corners)
    scene = Scene(positions, [obj], [Node("mesh", np.eye(4), obj=0)], [0], up, "off")
    if len(sizes) and sizes.max() > 3:
        scene.note("triangulated")
    return scene

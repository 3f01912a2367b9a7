"""PLY: the header through plyfile, binary bodies decoded as numpy views of the buffer.

plyfile reads variable-length lists (faces that mix triangles, quads and n-gons) one
element at a time in Python; Blender writes exactly those. Binary bodies are therefore
decoded here from plyfile's parsed header: elements without lists are one structured
`np.frombuffer`; an element with one list property (the faces) is walked in *runs* of
records with the same list length, each run one strided view (a triangle mesh is one run,
found by galloping over the counts, so 1.3 M faces decode at memory speed). ASCII bodies
go through plyfile itself.

File vertices are the `vertex` elements in order. Vertex normals (nx, ny, nz) and texture
coordinates (s, t / u, v / texture_u, texture_v, as exporters name them) are kept.
"""

from __future__ import annotations

import io

import numpy as np
import plyfile

from service.meshio.errors import MeshError, check_counts
from service.meshio.polygons import triangulate
from service.meshio.scene import MeshObject, Node, Scene

UV_NAMES = (("s", "t"), ("u", "v"), ("texture_u", "texture_v"), ("texture_s", "texture_t"))
FACE_LISTS = ("vertex_indices", "vertex_index")


def read_ply(data: bytes, limits, up: str) -> Scene:
    stream = io.BytesIO(data)
    try:
        header = plyfile.PlyData._parse_header(stream)
    except plyfile.PlyParseError as exc:
        raise MeshError(f"PLY header: {exc}") from exc
    for element in header.elements:
        if element.count < 0:
            raise MeshError(f"PLY header: element {element.name} has a negative count")
    elements = {e.name: e for e in header.elements}
    if "vertex" not in elements:
        raise MeshError("PLY: no vertex element")
    if limits is not None:  # a header `meshio.counts` could not read
        n_faces = elements["face"].count if "face" in elements else 0
        check_counts(limits, elements["vertex"].count, n_faces)
    if header.text:
        arrays = _read_ascii(data)
    else:
        arrays = _read_binary(data, stream.tell(), header)
    vert = arrays["vertex"]
    names = vert.dtype.names or ()
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise MeshError(f"PLY: the vertex element has no {axis} property")
    positions = np.column_stack([vert["x"], vert["y"], vert["z"]]).astype(np.float64)
    normals = None
    if all(k in names for k in ("nx", "ny", "nz")):
        normals = np.column_stack([vert["nx"], vert["ny"], vert["nz"]]).astype(np.float64)
    uvs = None
    for su, sv in UV_NAMES:
        if su in names and sv in names:
            uvs = np.column_stack([vert[su], vert[sv]]).astype(np.float64)
            break
    sizes, corners = arrays.get("face", (np.zeros(0, np.int64), np.zeros(0, np.int64)))
    if len(corners) and (corners.min() < 0 or corners.max() >= len(positions)):
        raise MeshError("PLY: face indices out of range")
    for name, arr in (("vertices", positions), ("normals", normals), ("uvs", uvs)):
        if arr is not None and not np.isfinite(arr).all():
            raise MeshError(f"PLY: {name} contain NaN or infinite values")
    triangles = triangulate(positions, sizes, corners)
    obj = MeshObject.whole(
        _object_name(header),
        positions,
        triangles,
        sizes=sizes,
        corners=corners,
        normals=normals,
        uvs=uvs,
    )
    scene = Scene(positions, [obj], [Node(obj.name, np.eye(4), obj=0)], [0], up, "ply")
    if len(sizes) and sizes.max() > 3:
        scene.note("triangulated")
    return scene


def _object_name(header) -> str:
    for c in list(header.obj_info) + list(header.comments):
        if c.lower().startswith("name "):
            return c[5:].strip() or "mesh"
    return "mesh"


def _read_ascii(data: bytes) -> dict:
    try:
        ply = plyfile.PlyData.read(io.BytesIO(data))
    except (plyfile.PlyParseError, ValueError, IndexError) as exc:
        raise MeshError(f"PLY: {exc}") from exc
    out = {"vertex": ply["vertex"].data}
    if "face" in ply:
        face = ply["face"].data
        key = _face_key(face.dtype.names)
        lists = face[key]
        sizes = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
        corners = np.concatenate(lists).astype(np.int64) if len(lists) else np.zeros(0, int)
        out["face"] = (sizes, corners)
    return out


def _face_key(names) -> str:
    for key in FACE_LISTS:
        if key in (names or ()):
            return key
    raise MeshError("PLY: the face element has no vertex_indices list")


def _read_binary(data: bytes, offset: int, header) -> dict:
    order = "<" if header.byte_order in ("<", "=") else ">"
    out = {}
    for el in header.elements:
        props = el.properties
        lists = [p for p in props if isinstance(p, plyfile.PlyListProperty)]
        if not lists:
            dtype = np.dtype([(p.name, order + p.val_dtype.lstrip("<>=|")) for p in props])
            end = offset + dtype.itemsize * el.count
            if end > len(data):
                raise MeshError(f"PLY: the {el.name} element is truncated")
            out[el.name] = np.frombuffer(data, dtype=dtype, count=el.count, offset=offset)
            offset = end
            continue
        if len(lists) > 1:
            raise MeshError(f"PLY: element {el.name} has more than one list property")
        sizes, corners, offset = _walk_lists(data, offset, el, order)
        if el.name == "face":
            if lists[0].name not in FACE_LISTS:
                raise MeshError("PLY: the face element has no vertex_indices list")
            out["face"] = (sizes, corners)
    return out


def _by_offsets(data, offset, count, before, after, len_dt, val_dt):
    """(sizes, items, end offset) of `count` list records from `offset`, their starts found
    by one pass of integer additions (the only per-record Python; no item is touched)."""
    if len_dt.itemsize != 1:
        unpack = np.frombuffer  # multi-byte counts: read each through a 1-element view

        def size_at(pos):
            return int(unpack(data, len_dt, 1, pos)[0])
    else:

        def size_at(pos):
            return data[pos]

    fixed = before + len_dt.itemsize + after
    starts = np.empty(count, dtype=np.int64)
    pos, total = offset, len(data)
    step = val_dt.itemsize
    for k in range(count):
        if pos + fixed > total:
            raise MeshError("PLY: a list element is truncated")
        starts[k] = pos
        n = size_at(pos + before)
        if n < 0:
            raise MeshError("PLY: a negative list length")
        pos += fixed + step * n
    if pos > total:
        raise MeshError("PLY: a list element is truncated")
    buf = np.frombuffer(data, dtype=np.uint8)
    head = starts + before
    sizes = buf[head[:, None] + np.arange(len_dt.itemsize)].copy().view(len_dt).reshape(-1)
    sizes = sizes.astype(np.int64)
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    items = np.empty(int(sizes.sum()), dtype=np.int32)
    for n in np.unique(sizes):
        rows = np.flatnonzero(sizes == n)
        if n == 0:
            continue
        at = (head[rows] + len_dt.itemsize)[:, None] + step * np.arange(n)
        raw = buf[at[..., None] + np.arange(step)].reshape(len(rows), n, step)
        values = raw.copy().view(val_dt).reshape(len(rows), n)
        items[first[rows, None] + np.arange(n)] = values
    return sizes, items, pos


def _walk_lists(data: bytes, offset: int, el, order: str):
    """(sizes (N,), items (sum sizes,), end offset) of an element with one list property.

    Records are [fixed before][count][count items][fixed after]; runs of records with the
    same count are read as one strided view each.
    """
    before = after = 0
    seen = False
    lst = None
    for p in el.properties:
        if isinstance(p, plyfile.PlyListProperty):
            seen, lst = True, p
        elif seen:
            after += np.dtype(p.val_dtype).itemsize
        else:
            before += np.dtype(p.val_dtype).itemsize
    len_dt = np.dtype(order + lst.len_dtype.lstrip("<>=|"))
    val_dt = np.dtype(order + lst.val_dtype.lstrip("<>=|"))
    if len_dt.kind not in "iu" or val_dt.kind not in "iu":
        raise MeshError(f"PLY: the {el.name} list must hold integers")
    buf = np.frombuffer(data, dtype=np.uint8)
    total = len(data)
    count = el.count
    size_runs, item_runs = [], []
    i = 0
    while i < count:
        if len(size_runs) >= 64 and i < 32 * len(size_runs):
            # short runs (sizes mixed at random): find every record's offset in one plain
            # loop over the counts, then read the items as views grouped by size
            sizes, items, offset = _by_offsets(
                data, offset, count - i, before, after, len_dt, val_dt
            )
            size_runs.append(sizes)
            item_runs.append(items)
            break
        head = offset + before
        if head + len_dt.itemsize > total:
            raise MeshError(f"PLY: the {el.name} element is truncated")
        n = int(buf[head : head + len_dt.itemsize].view(len_dt)[0])
        if n < 0:
            raise MeshError(f"PLY: a negative list length in the {el.name} element")
        rec = before + len_dt.itemsize + n * val_dt.itemsize + after
        fit = (total - offset) // rec  # records of this length that still fit the buffer
        if fit == 0:
            raise MeshError(f"PLY: the {el.name} element is truncated")
        # gallop: the run of records with count n starting here
        run, step = 0, 64
        while True:
            m = min(step, count - i, fit)
            counts = np.ndarray(
                (m - run,), dtype=len_dt, buffer=data, offset=head + run * rec, strides=(rec,)
            )
            bad = np.flatnonzero(counts != n)
            if len(bad):
                run += int(bad[0])
                break
            run = m
            if m == count - i or m == fit:
                break
            step *= 4
        items = np.ndarray(
            (run, n),
            dtype=val_dt,
            buffer=data,
            offset=head + len_dt.itemsize,
            strides=(rec, val_dt.itemsize),
        )
        size_runs.append(np.full(run, n, dtype=np.int64))
        item_runs.append(items.reshape(-1).astype(np.int32))
        offset += run * rec
        i += run
    if not size_runs:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), offset
    sizes = size_runs[0] if len(size_runs) == 1 else np.concatenate(size_runs)
    items = item_runs[0] if len(item_runs) == 1 else np.concatenate(item_runs)
    return sizes, items, offset  # items int32: indices of at most 2^31 vertices

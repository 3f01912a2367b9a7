"""PLY: the header through plyfile, binary bodies decoded as numpy views of the buffer.

plyfile reads variable-length lists (faces that mix triangles, quads and n-gons) one
element at a time in Python; Blender writes exactly those. Binary bodies are therefore
decoded here from plyfile's parsed header: elements without lists are one structured
`np.frombuffer`; an element with one list property (the faces) is walked in *runs* of
records with the same list length, each run one strided view (a triangle mesh is one run,
found by galloping over the counts, so 1.3 M faces decode at memory speed). ASCII bodies
are read over their bytes too (`meshio.tokens`: plyfile's ASCII reader makes Python
objects per number). Only the `vertex` and `face` elements are kept; every element's
count is checked against the bytes (or lines) it needs before anything of it is made.

File vertices are the `vertex` elements in order. Vertex normals (nx, ny, nz) and texture
coordinates (s, t / u, v / texture_u, texture_v, as exporters name them) are kept.
"""

from __future__ import annotations

import io

import numpy as np
import plyfile

from service.meshio.clock import checkpoint
from service.meshio.errors import MeshError, check_corners, check_counts
from service.meshio.polygons import triangulate
from service.meshio.scene import MeshObject, Node, Scene
from service.meshio.tokens import line_starts, list_items, list_sizes, numbers_by_line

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
    if not limits.counted:  # a header `meshio.counts` could not read
        n_faces = elements["face"].count if "face" in elements else 0
        check_counts(limits, elements["vertex"].count, n_faces)
    if header.text:
        arrays = _read_ascii(data, stream.tell(), header, limits)
    else:
        arrays = _read_binary(data, stream.tell(), header, limits)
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
    if len(sizes) and sizes.min() < 3:
        raise MeshError("PLY: a face has fewer than 3 corners")
    if len(corners) and (corners.min() < 0 or corners.max() >= len(positions)):
        raise MeshError("PLY: face indices out of range")
    for name, arr in (("vertices", positions), ("normals", normals), ("uvs", uvs)):
        if arr is not None and not np.isfinite(arr).all():
            raise MeshError(f"PLY: {name} contain NaN or infinite values")
    triangles = triangulate(positions, sizes, corners, limits)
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


def _read_ascii(data: bytes, offset: int, header, limits) -> dict:
    """The `vertex` and `face` elements of an ASCII body, one record a line: the lines of
    those two read over the bytes (`meshio.tokens`), the lines of other elements counted
    and stepped over, nothing after the last of the two read. Every element's lines
    must be there."""
    wanted = [e for e in header.elements if e.name in ("vertex", "face")]
    last = max(header.elements.index(e) for e in wanted)
    view = memoryview(data).cast("B")
    out = {}
    at = offset
    for el in header.elements[: last + 1]:
        end = _after_lines(view, at, el.count)
        if end is None:
            raise MeshError(f"PLY: the {el.name} element declares {el.count} lines, fewer given")
        if el.name not in ("vertex", "face"):
            at = end
            continue
        values, counts = numbers_by_line(view[at:end], "PLY")
        at = end
        if len(counts) != el.count:
            raise MeshError(f"PLY: the {el.name} element has an empty line")
        starts = line_starts(counts)
        props = el.properties
        lists = [k for k, p in enumerate(props) if isinstance(p, plyfile.PlyListProperty)]
        if el.name == "vertex":
            if lists:
                raise MeshError("PLY: the vertex element has a list property")
            if len(counts) and np.any(counts != len(props)):
                raise MeshError("PLY: a vertex line does not hold one number per property")
            table = values.reshape(el.count, len(props))
            vert = np.empty(el.count, dtype=[(p.name, "f8") for p in props])
            for k, p in enumerate(props):
                vert[p.name] = table[:, k]
            out["vertex"] = vert
            continue
        if len(lists) != 1:
            raise MeshError("PLY: the face element needs one vertex_indices list")
        _face_key([props[lists[0]].name])
        before, after = lists[0], len(props) - lists[0] - 1
        sizes = list_sizes(values, starts, before, "PLY faces")
        if len(sizes) and sizes.min() < 3:
            raise MeshError("PLY: a face has fewer than 3 corners")
        check_corners(limits, sizes, "PLY: face")
        out["face"] = (sizes, list_items(values, counts, starts, sizes, before, after, "PLY"))
    return out


def _after_lines(view, at: int, lines: int) -> int | None:
    """The offset after `lines` more line ends from `at` (the body's end counts as one
    for a last line without it); None when the body holds fewer lines."""
    step = 1 << 20
    while lines > 0:
        if at >= len(view):
            return None
        chunk = bytes(view[at : at + step])
        n = chunk.count(b"\n")
        if n < lines:
            lines -= n
            at += len(chunk)
            if at >= len(view) and lines == 1 and not chunk.endswith(b"\n"):
                return at
            continue
        ends = np.flatnonzero(np.frombuffer(chunk, dtype=np.uint8) == 10)
        return at + int(ends[lines - 1]) + 1
    return at


def _face_key(names) -> str:
    for key in FACE_LISTS:
        if key in (names or ()):
            return key
    raise MeshError("PLY: the face element has no vertex_indices list")


def _read_binary(data: bytes, offset: int, header, limits) -> dict:
    """The `vertex` and `face` elements of a binary body. Each element's count is checked
    against the bytes left (a record is at least its fixed part) before anything of it is
    made; other elements are stepped over without being kept, and nothing after the last
    of those two is read."""
    order = "<" if header.byte_order in ("<", "=") else ">"
    wanted = [e for e in header.elements if e.name in ("vertex", "face")]
    last = max(header.elements.index(e) for e in wanted)
    out = {}
    for el in header.elements[: last + 1]:
        props = el.properties
        lists = [p for p in props if isinstance(p, plyfile.PlyListProperty)]
        keep = el.name in ("vertex", "face")
        if not lists:
            dtype = np.dtype([(p.name, order + p.val_dtype.lstrip("<>=|")) for p in props])
            end = offset + dtype.itemsize * el.count
            if end > len(data):
                raise MeshError(f"PLY: the {el.name} element is truncated")
            if keep:
                out[el.name] = np.frombuffer(data, dtype=dtype, count=el.count, offset=offset)
            offset = end
            continue
        if len(lists) > 1:
            raise MeshError(f"PLY: element {el.name} has more than one list property")
        if el.name == "face" and lists[0].name not in FACE_LISTS:
            raise MeshError("PLY: the face element has no vertex_indices list")
        if el.name == "vertex":
            raise MeshError("PLY: the vertex element has a list property")
        sizes, corners, offset = _walk_lists(data, offset, el, order, limits, keep)
        if keep:
            out["face"] = (sizes, corners)
    return out


def _layout(el, order: str):
    """(bytes before the list, after it, count dtype, item dtype) of an element's records."""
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
    return before, after, len_dt, val_dt


def _by_offsets(data, offset, count, before, after, len_dt, val_dt, limits, keep):
    """(sizes, items, end offset) of `count` list records from `offset`, their starts found
    by one pass of integer additions (the only per-record Python; no item is touched).
    keep False: only the end offset (an element no one reads). Items are gathered per
    byte of an item (one index per item, not one per byte)."""
    if len_dt.itemsize != 1:
        unpack = np.frombuffer  # multi-byte counts: read each through a 1-element view

        def size_at(pos):
            return int(unpack(data, len_dt, 1, pos)[0])
    else:

        def size_at(pos):
            return data[pos]

    fixed = before + len_dt.itemsize + after
    pos_dt = np.int32 if len(data) < 2**31 else np.int64
    starts = np.empty(count if keep else 0, dtype=pos_dt)
    pos, total = offset, len(data)
    step = val_dt.itemsize
    for k in range(count):
        if k % 65536 == 0:
            checkpoint()
        if pos + fixed > total:
            raise MeshError("PLY: a list element is truncated")
        if keep:
            starts[k] = pos
        n = size_at(pos + before)
        if n < 0:
            raise MeshError("PLY: a negative list length")
        pos += fixed + step * n
    if pos > total:
        raise MeshError("PLY: a list element is truncated")
    if not keep:
        return None, None, pos
    buf = np.frombuffer(data, dtype=np.uint8)
    head = starts + before
    del starts
    raw = np.empty((count, len_dt.itemsize), dtype=np.uint8)
    for b in range(len_dt.itemsize):
        raw[:, b] = buf[head + b]
    sizes = raw.view(len_dt).reshape(-1).astype(np.int64)
    del raw
    if len(sizes) and sizes.min() < 3:
        raise MeshError("PLY: a face has fewer than 3 corners")
    check_corners(limits, sizes, "PLY: face")
    total_items = int(sizes.sum())
    # each item's byte offset: its record's first item, then `step` bytes per item
    at = np.repeat((head + len_dt.itemsize).astype(np.int64), sizes)
    del head
    at += step * (np.arange(total_items) - np.repeat(np.cumsum(sizes) - sizes, sizes))
    raw = np.empty((total_items, step), dtype=np.uint8)
    for b in range(step):
        raw[:, b] = buf[at + b]
    del at
    items = raw.view(val_dt).reshape(-1).astype(np.int32)
    return sizes, items, pos


def _walk_lists(data: bytes, offset: int, el, order: str, limits, keep: bool = True):
    """(sizes (N,), items (sum sizes,), end offset) of an element with one list property.

    Records are [fixed before][count][count items][fixed after]; runs of records with the
    same count are read as one strided view each. The element's count is checked against
    the bytes left first (each record holds at least its fixed part and its count).
    """
    before, after, len_dt, val_dt = _layout(el, order)
    rec_min = before + len_dt.itemsize + after
    if el.count * rec_min > len(data) - offset:
        raise MeshError(
            f"PLY: the {el.name} element declares {el.count} records, more than its "
            f"{len(data) - offset} bytes can hold"
        )
    buf = np.frombuffer(data, dtype=np.uint8)
    total = len(data)
    count = el.count
    size_runs, item_runs = [], []
    i = 0
    while i < count:
        if len(size_runs) >= 64 and i < 32 * len(size_runs):
            # short runs (sizes mixed at random): find every record's offset in one plain
            # loop over the counts, then read the items grouped by item byte
            sizes, items, offset = _by_offsets(
                data, offset, count - i, before, after, len_dt, val_dt, limits, keep
            )
            size_runs.append(sizes)
            item_runs.append(items)
            break
        if len(size_runs) % 64 == 0:
            checkpoint()
        head = offset + before
        if head + len_dt.itemsize > total:
            raise MeshError(f"PLY: the {el.name} element is truncated")
        n = int(buf[head : head + len_dt.itemsize].view(len_dt)[0])
        if n < 0:
            raise MeshError(f"PLY: a negative list length in the {el.name} element")
        if keep and (n < 3 or n > limits.max_corners):
            check_corners(limits, np.array([n]), "PLY: face")
            raise MeshError("PLY: a face has fewer than 3 corners")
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
        if keep:
            items = np.ndarray(
                (run, n),
                dtype=val_dt,
                buffer=data,
                offset=head + len_dt.itemsize,
                strides=(rec, val_dt.itemsize),
            )
            size_runs.append(np.full(run, n, dtype=np.int64))
            item_runs.append(items.reshape(-1).astype(np.int32))
        else:
            size_runs.append(None)
        offset += run * rec
        i += run
    if not keep:
        return None, None, offset
    if not size_runs:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), offset
    sizes = size_runs[0] if len(size_runs) == 1 else np.concatenate(size_runs)
    items = item_runs[0] if len(item_runs) == 1 else np.concatenate(item_runs)
    return sizes, items, offset  # items int32: indices of at most 2^31 vertices

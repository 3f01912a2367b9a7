"""Wavefront OBJ: file vertices are the `v` lines, objects the `o` statements.

Read here rather than by trimesh, whose loader splits vertices per (v, vt, vn) before
anything else can see the file's order and fans every polygon. Each object's split vertices
are its distinct (v, vt, vn) corners, in order of first use, each mapped back to its `v`
line. `g` names objects only in a file without `o`. Materials (`mtllib`, `usemtl`) are not
followed: no file next to the upload is ever opened.

The file is read over its bytes with numpy, a block of lines at a time (`_scan`): each
line's keyword from its first bytes, the numbers of `v`/`vt`/`vn` lines and the corners of
`f` lines (`v`, `v/vt`, `v//vn`, `v/vt/vn`, mixed freely, negative indices relative) as
arrays, never a Python object per line or token; names are decoded only for the objects
that have faces. The counts are checked (vertices, faces, corners per face, objects)
before the arrays that hold them are made.
"""

from __future__ import annotations

import numpy as np

from service.meshio.clock import checkpoint
from service.meshio.errors import MeshError, check_corners, check_counts
from service.meshio.polygons import groups, triangulate
from service.meshio.scene import MeshObject, Node, Scene
from service.meshio.tokens import line_blocks, numbers_by_line

V, VT, VN, F, O, G = 1, 2, 3, 4, 5, 6
KEYWORD = {V: 1, VT: 2, VN: 2, F: 1}  # bytes of each keyword before its numbers


class _Scan:
    """What `_scan` gathers: the numbers' text of each kind, the faces, the objects."""

    def __init__(self):
        self.text = {V: [], VT: [], VN: []}  # content bytes, one line each
        self.lines = {V: 0, VT: 0, VN: 0, F: 0}
        self.sizes, self.segment = [], []  # per face
        # per corner: v, vt and vn indices, a block at a time (None: none in the block)
        self.corners = ([], [], [])
        # o lines, and g lines before any o: their kinds and where their names start, a
        # block at a time (arrays: a file of a million `o` lines makes no million tuples)
        self.boundaries = ([], [])
        self.has_o = False


def _scan(data, limits) -> _Scan:
    out = _Scan()
    view = memoryview(data).cast("B")
    before = {V: 0, VT: 0, VN: 0}
    segments = 0  # boundaries so far
    for offset, block in line_blocks(view):
        checkpoint()
        b = np.frombuffer(block, dtype=np.uint8)
        ends = np.flatnonzero(b == 10)
        line_starts = np.concatenate([[0], ends + 1])
        line_ends = np.concatenate([ends, [len(b)]])
        space = b <= 32
        tok = ~space
        tok[1:] &= space[:-1]
        tokens = np.flatnonzero(tok)
        del tok
        k = np.searchsorted(tokens, line_starts)
        first = np.append(tokens, len(b))[k]  # each line's first token (or past its end)
        has = first < line_ends
        pad = np.concatenate([b, np.full(3, 32, np.uint8)])
        c0, c1, c2 = pad[first], pad[first + 1], pad[first + 2]
        kind = np.zeros(len(line_starts), dtype=np.int8)
        kind[has & (c0 == ord("v")) & (c1 <= 32)] = V
        kind[has & (c0 == ord("v")) & (c1 == ord("t")) & (c2 <= 32)] = VT
        kind[has & (c0 == ord("v")) & (c1 == ord("n")) & (c2 <= 32)] = VN
        kind[has & (c0 == ord("f")) & (c1 <= 32)] = F
        kind[has & (c0 == ord("o")) & (c1 <= 32)] = O
        kind[has & (c0 == ord("g")) & (c1 <= 32)] = G
        del pad, c0, c1, c2, has, k
        counts = {key: np.cumsum(kind == key, dtype=np.int64) for key in (V, VT, VN)}
        n_f = int(np.count_nonzero(kind == F))
        for key in (V, VT, VN):
            out.lines[key] += int(counts[key][-1]) if len(kind) else 0
        out.lines[F] += n_f
        if out.lines[V] > limits.max_vertices or out.lines[F] > limits.max_faces:
            _refuse(limits, view[offset + len(block) :], out.lines[V], out.lines[F])
        # objects: o lines, and g lines before the first o, start one each
        is_o = kind == O
        o_before = np.cumsum(is_o) - is_o + out.has_o
        boundary = is_o | ((kind == G) & (o_before == 0))
        lines = np.flatnonzero(boundary)
        out.boundaries[0].append(kind[lines])
        out.boundaries[1].append(first[lines] + (offset + 1))
        seg = np.cumsum(boundary) + segments
        segments = int(seg[-1]) if len(seg) else segments
        out.has_o |= bool(is_o.any())
        for key in (V, VT, VN):
            rows = np.flatnonzero(kind == key)
            if len(rows):
                start = first[rows] + KEYWORD[key]
                out.text[key].append(_cut(b, start, line_ends[rows]))
        rows = np.flatnonzero(kind == F)
        if len(rows):
            text = _cut(b, first[rows] + 1, line_ends[rows])
            rel = [counts[key][rows] + before[key] for key in (V, VT, VN)]
            sizes, corners = _face_corners(text, len(rows), rel, limits)
            out.sizes.append(sizes)
            for k in range(3):
                column = corners[:, k]
                out.corners[k].append(column.copy() if k == 0 or column.max() >= 0 else None)
            out.segment.append(seg[rows].astype(np.int64))
        for key in (V, VT, VN):
            before[key] = out.lines[key]
    return out


def _cut(b: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> bytes:
    """The bytes [starts, ends) of each line, each ending in a line end, as one string."""
    lengths = ends - starts
    total = int(lengths.sum())
    idx = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths) + np.arange(total)
    text = np.empty(total + len(starts), dtype=np.uint8)
    where = np.arange(total) + np.repeat(np.arange(len(starts)), lengths)
    text[where] = b[idx]
    text[np.cumsum(lengths) + np.arange(len(starts))] = 10
    return text.tobytes()


def _face_corners(text: bytes, n_lines: int, rel, limits):
    """(sizes (F,) int64, corners (sum sizes, 3) int64 zero-based (v, vt, vn), -1 where
    absent) of `n_lines` face lines' text (after `f`, one a line); rel : per line, the v,
    vt and vn lines before it (what negative indices count back from)."""
    c = np.frombuffer(text, dtype=np.uint8)
    space = c <= 32
    slash = c == ord("/")
    corner = ~space
    corner[1:] &= space[:-1]
    corner_at = np.flatnonzero(corner)
    inside = ~space & ~slash  # a number's bytes
    number = inside.copy()
    number[1:] &= ~inside[:-1]
    number_at = np.flatnonzero(number)
    last = inside.copy()
    last[:-1] &= ~inside[1:]
    number_end = np.flatnonzero(last) + 1
    del corner, number, inside, last
    line_end = np.flatnonzero(c == 10)
    line_of = np.searchsorted(line_end, corner_at)
    sizes = np.bincount(line_of, minlength=n_lines)[:n_lines].astype(np.int64)
    if len(sizes) and sizes.min() < 3:
        raise MeshError("OBJ: a face needs at least 3 corners")
    check_corners(limits, sizes, "OBJ: face")
    slash_at = np.flatnonzero(slash)
    of = np.searchsorted(corner_at, number_at, side="right") - 1  # each number's corner
    comp = np.searchsorted(slash_at, number_at) - np.searchsorted(slash_at, corner_at[of])
    per_corner = np.searchsorted(slash_at, np.append(corner_at[1:], len(c)))
    per_corner -= np.searchsorted(slash_at, corner_at)
    if len(per_corner) and per_corner.max() > 2 or (len(comp) and comp.max() > 2):
        raise MeshError("OBJ: a face corner has more than three indices")
    index = _integers_at(c, number_at, number_end)
    corners = np.full((len(corner_at), 3), -1, dtype=np.int32)
    has_v = np.zeros(len(corner_at), dtype=bool)
    has_v[of[comp == 0]] = True
    if not has_v.all():
        raise MeshError("OBJ: a face corner has no vertex index")
    line = line_of[of]
    for k in range(3):
        pick = comp == k
        i = index[pick]
        # negative: counted back from the lines read so far (-1 the last); 0 is no index
        i = np.where(i < 0, rel[k][line[pick]] + i, i - 1)
        if k:
            i[i < 0] = -1  # 0 (absent) and below: no vt / vn
        corners[of[pick], k] = i
    return sizes, corners


def _integers_at(c: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(N,) int64 of the decimal integers c[starts:ends] (an optional sign, then at most
    18 digits), digit position by digit position over all of them at once (strtod, a
    number at a time, is ten times slower); anything else is a `MeshError`."""
    if not len(starts):
        return np.zeros(0, dtype=np.int64)
    sign = c[starts]
    negative = sign == ord("-")
    starts = starts + (negative | (sign == ord("+")))
    length = ends - starts
    if length.min() < 1 or length.max() > 18:
        raise MeshError("OBJ: a face corner is not an index (a whole number)")
    value = np.zeros(len(starts), dtype=np.int64)
    for k in range(int(length.max())):
        going = length > k
        digit = c[np.where(going, starts + k, 0)].astype(np.int64) - ord("0")
        if np.any(going & ((digit < 0) | (digit > 9))):
            raise MeshError("OBJ: a face corner is not an index (a whole number)")
        value = np.where(going, value * 10 + digit, value)
    return np.where(negative, -value, value)


def read_obj(data: bytes, limits, up: str) -> Scene:
    scan = _scan(data, limits)
    if not scan.lines[V]:
        raise MeshError("OBJ: no vertex (v) lines")
    positions = _floats(scan.text[V], 3, "v", scan.lines[V])
    uv_table = _floats(scan.text[VT], 2, "vt", scan.lines[VT])
    n_table = _floats(scan.text[VN], 3, "vn", scan.lines[VN])
    scan.text = None
    if scan.sizes:
        all_sizes = np.concatenate(scan.sizes)
        segment = np.concatenate(scan.segment)
    else:
        all_sizes = np.zeros(0, np.int64)
        segment = np.zeros(0, np.int64)
    columns = _columns(scan.corners)  # v, vt, vn per corner (vt, vn None: none given)
    scan.sizes = scan.corners = scan.segment = None
    used, face_start = np.unique(segment, return_index=True)
    if len(used) > limits.max_objects:
        raise MeshError(f"OBJ: {len(used)} objects with faces, more than the limit of "
                        f"{limits.max_objects}")  # fmt: skip
    names = _names(data, scan, used)
    corner_start = np.concatenate([[0], np.cumsum(all_sizes)])
    scene_objects, nodes = [], []
    changes = set()
    bounds = list(face_start) + [len(all_sizes)]
    for k, name in enumerate(names):
        checkpoint()
        f0, f1 = bounds[k], bounds[k + 1]
        sizes = all_sizes[f0:f1]
        cut = slice(corner_start[f0], corner_start[f1])
        corners = [None if c is None else c[cut] for c in columns]
        tables = (positions, uv_table, n_table)
        for c, table, what in zip(corners, tables, ("v", "vt", "vn"), strict=True):
            used_c = c if c is None or what == "v" else c[c >= 0]
            if used_c is not None and len(used_c):
                if used_c.min() < 0 or used_c.max() >= len(table):
                    raise MeshError(f"OBJ: face indices out of range ({what})")
        first, inverse = _distinct_corners(corners, len(positions), len(uv_table), len(n_table))
        order = np.argsort(first)  # split vertices in order of first use
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        pick = first[order]
        keys = np.column_stack(
            [np.full(len(pick), -1, np.int32) if c is None else c[pick] for c in corners]
        )
        local = rank[inverse]
        del inverse, corners
        uvs = uv_table[keys[:, 1]] if (keys[:, 1] >= 0).all() and len(uv_table) else None
        normals = n_table[keys[:, 2]] if (keys[:, 2] >= 0).all() and len(n_table) else None
        split_positions = positions[keys[:, 0]]
        size_arr = np.asarray(sizes, dtype=np.int32)
        if size_arr.max() > 3:
            changes.add("triangulated")
        scene_objects.append(
            MeshObject(
                name=_unique(name, [o.name for o in scene_objects]),
                world_from_object=np.eye(4),
                vertex=keys[:, 0].astype(np.int64),
                positions=split_positions,
                normals=normals,
                uvs=uvs,
                triangles=triangulate(split_positions, size_arr, local, limits),
                polygon_sizes=size_arr,
                polygon_corners=local.astype(np.int32),
                node=len(nodes),
            )
        )
        nodes.append(Node(scene_objects[-1].name, np.eye(4), obj=len(scene_objects) - 1))
    if not scene_objects:  # a point cloud: every v line, no faces
        scene_objects.append(MeshObject.whole("points", positions, np.zeros((0, 3), np.int32)))
        nodes.append(Node("points", np.eye(4), obj=0))
    scene = Scene(positions, scene_objects, nodes, list(range(len(nodes))), up, "obj")
    for c in sorted(changes):
        scene.note(c)
    return scene


def _names(data, scan: _Scan, used: np.ndarray) -> list[str]:
    """The names of the objects with faces (segments `used`): an `o` line's text, else
    object_<k> (k: objects started before it, with faces or not); a `g` line's text, else
    group; faces before any o or g: mesh."""
    kinds = np.concatenate(scan.boundaries[0]) if scan.boundaries[0] else np.zeros(0, np.int8)
    starts = np.concatenate(scan.boundaries[1]) if scan.boundaries[1] else np.zeros(0, int)
    has_faces = np.zeros(len(kinds) + 1, dtype=bool)
    has_faces[used] = True
    started = has_faces.copy()
    started[1:] |= kinds == O
    ordinal = np.cumsum(started) - started  # objects started before each segment
    names = []
    for s in used:
        if s == 0:
            names.append("mesh")
            continue
        a = int(starts[s - 1])
        end = data.find(b"\n", a)
        raw = bytes(data[a : len(data) if end < 0 else end])
        try:
            text = raw.decode("utf-8").strip()
        except UnicodeDecodeError:
            text = raw.decode("latin-1").strip()
        names.append(text or (f"object_{ordinal[s]}" if kinds[s - 1] == O else "group"))
    return names


def _refuse(limits, rest, vertices: int, faces: int) -> None:
    """The 413 of a file over the limits, with the whole file's `v` and `f` line counts
    (what the file states), counted over the bytes left without keeping them."""
    for _, block in line_blocks(rest):
        text = bytes(block)
        vertices += text.count(b"\nv ") + text.startswith(b"v ")
        faces += text.count(b"\nf ") + text.startswith(b"f ")
    check_counts(limits, vertices, faces, declared=True)


def _columns(blocks) -> list:
    """The v, vt and vn columns of every corner from their blocks (`_Scan.corners`): vt or
    vn None when no corner gives one, else -1 where a corner gives none."""
    out = []
    lengths = [len(p) for p in blocks[0]]
    for k, parts in enumerate(blocks):
        if not parts:
            out.append(np.zeros(0, np.int32) if k == 0 else None)
        elif k and all(p is None for p in parts):
            out.append(None)
        else:
            full = [
                np.full(n, -1, np.int32) if p is None else p
                for p, n in zip(parts, lengths, strict=True)
            ]
            out.append(full[0] if len(full) == 1 else np.concatenate(full))
        blocks[k].clear()
    return out


def _distinct_corners(corners: list, nv: int, nvt: int, nvn: int):
    """(first index of each distinct (v, vt, vn), group of each corner) of the columns
    `corners` (vt, vn None: absent): one integer key per corner (v, vt + 1, vn + 1 in
    mixed radix); where the keys span at most a few times the corners, a table over them
    (`np.minimum.at`: a few bytes a corner, no sort), else one sort; rows when keys
    overflow."""
    space = nv * (nvt + 1) * (nvn + 1)
    v, vt, vn = corners
    if space < 2**62:
        key = v.astype(np.int64)
        for c, n in ((vt, nvt), (vn, nvn)):
            key *= n + 1
            if c is not None:
                key += c
                key += 1
        if space <= max(4 * len(key), 1 << 20) and len(key) < 2**31:
            return _dense_groups(key, space)
        return groups(key)
    rows = np.column_stack([np.full(len(v), -1) if c is None else c for c in corners])
    _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


def _dense_groups(key: np.ndarray, space: int):
    """`polygons.groups` for keys in [0, space): the first index of each key that occurs
    (in key order) and each key's group, from a table over the keys."""
    n = len(key)
    first = np.full(space, n, dtype=np.int32)
    np.minimum.at(first, key, np.arange(n, dtype=np.int32))
    used = first < n
    rank = np.cumsum(used, dtype=np.int32) - 1
    return first[used], rank[key]


def _floats(texts: list[bytes], width: int, what: str, lines: int) -> np.ndarray:
    """(N, width) float64 from the text after `v`/`vt`/`vn` (extra columns such as w or
    vertex colours are dropped; a `vt` with one coordinate gets v = 0)."""
    if not lines:
        return np.zeros((0, width))
    values, counts = numbers_by_line(b"".join(texts), f"OBJ: a {what} line")
    if len(counts) != lines or (len(counts) and counts.min() < (1 if what == "vt" else width)):
        raise MeshError(f"OBJ: a {what} line has too few numbers")
    starts = np.zeros(len(counts), dtype=np.int64)
    np.cumsum(counts[:-1], out=starts[1:])
    cols = np.minimum(np.arange(width), counts[:, None] - 1)
    out = values[starts[:, None] + cols]
    out[np.arange(width) >= counts[:, None]] = 0.0
    if not np.isfinite(out).all():
        raise MeshError(f"OBJ: {what} values contain NaN or infinite values")
    return out


def _unique(name: str, taken: list[str]) -> str:
    if name not in taken:
        return name
    k = 1
    while f"{name}.{k:03d}" in taken:
        k += 1
    return f"{name}.{k:03d}"

"""Wavefront OBJ: file vertices are the `v` lines, objects the `o` statements.

Read here rather than by trimesh, whose loader splits vertices per (v, vt, vn) before
anything else can see the file's order and fans every polygon. Each object's split vertices
are its distinct (v, vt, vn) corners, in order of first use, each mapped back to its `v`
line. `g` names objects only in a file without `o`. Materials (`mtllib`, `usemtl`) are not
followed: no file next to the upload is ever opened.
"""

from __future__ import annotations

import warnings

import numpy as np

from service.meshio.errors import MeshError, check_counts
from service.meshio.polygons import groups, triangulate
from service.meshio.scene import MeshObject, Node, Scene


def _refuse(limits, rest: list[str], vertices: int, faces: int) -> None:
    """The 413 of a file over the limits, with the whole file's `v` and `f` line counts
    (what the file states), counted without keeping the lines."""
    for raw in rest:
        key = raw.split(None, 1)[:1]
        vertices += key == ["v"]
        faces += key == ["f"]
    check_counts(limits, vertices, faces, declared=True)


def read_obj(data: bytes, limits, up: str) -> Scene:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    v, vt, vn = [], [], []
    objects = []  # [name, face lines (their text after "f", indices made positive)]
    group_names = []
    has_o = False
    faces_seen = 0
    current = None

    def start(name: str):
        nonlocal current
        current = [name, []]
        objects.append(current)

    lines = text.splitlines()
    for lineno, raw in enumerate(lines, 1):
        parts = raw.split(None, 1)
        if not parts or parts[0][0] == "#":
            continue
        key, rest = parts[0], (parts[1] if len(parts) > 1 else "")
        if key == "v":
            v.append(rest)
            if len(v) > limits.max_vertices:
                _refuse(limits, lines[lineno:], len(v), faces_seen)
        elif key == "vt":
            vt.append(rest)
        elif key == "vn":
            vn.append(rest)
        elif key == "f":
            if current is None:
                start(group_names[-1] if (group_names and not has_o) else "mesh")
            if "-" in rest:  # relative indices count back from the lines read so far
                rest = _absolute(rest, len(v), len(vt), len(vn), lineno)
            current[1].append(rest)
            faces_seen += 1
            if faces_seen > limits.max_faces:
                _refuse(limits, lines[lineno:], len(v), faces_seen)
        elif key == "o":
            has_o = True
            start(rest.strip() or f"object_{len(objects)}")
        elif key == "g":
            group_names.append(rest.strip() or "group")
            if not has_o and current is not None:
                current = None
    if not v:
        raise MeshError("OBJ: no vertex (v) lines")
    positions = _floats(v, 3, "v")
    uv_table = _floats(vt, 2, "vt") if vt else np.zeros((0, 2))
    n_table = _floats(vn, 3, "vn") if vn else np.zeros((0, 3))

    scene_objects, nodes = [], []
    changes = set()
    for name, lines in objects:
        if not lines:
            continue
        sizes, corners = _faces(lines)
        for col, table, what in ((0, positions, "v"), (1, uv_table, "vt"), (2, n_table, "vn")):
            c = corners[:, col]
            used = c if col == 0 else c[c >= 0]
            if len(used) and (used.min() < 0 or used.max() >= len(table)):
                raise MeshError(f"OBJ: face indices out of range ({what})")
        first, inverse = _distinct_corners(corners, len(positions), len(uv_table), len(n_table))
        order = np.argsort(first)  # split vertices in order of first use
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        keys = corners[first[order]]
        local = rank[inverse]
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
                vertex=keys[:, 0].copy(),
                positions=split_positions,
                normals=normals,
                uvs=uvs,
                triangles=triangulate(split_positions, size_arr, local),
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


def _absolute(rest: str, nv: int, nvt: int, nvn: int, lineno: int) -> str:
    """A face line's corners with negative (relative) indices made absolute, 1-based."""
    out = []
    for tok in rest.split():
        parts = tok.split("/")
        fixed = []
        for part, count in zip(parts, (nv, nvt, nvn), strict=False):
            try:
                i = int(part) if part else 0
            except ValueError as exc:
                raise MeshError(f"OBJ line {lineno}: bad face corner {tok!r}") from exc
            fixed.append(str(count + 1 + i) if i < 0 else part)
        out.append("/".join(fixed))
    return " ".join(out)


def _faces(lines: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(sizes (P,), corners (sum sizes, 3) int64 zero-based (v, vt, vn), -1 where absent)
    of face lines with positive indices.

    Corners that all look alike (`v`, `v/vt`, `v/vt/vn` or `v//vn`) are parsed as one
    string of numbers; anything else corner by corner.
    """
    sizes = np.fromiter((len(ln.split()) for ln in lines), dtype=np.int64, count=len(lines))
    if sizes.min() < 3:
        raise MeshError("OBJ: a face needs at least 3 corners")
    n = int(sizes.sum())
    flat = " ".join(lines)
    slashes = flat.count("/")
    comps = {0: 1, n: 2, 2 * n: 3}.get(slashes)
    if comps is not None and comps > 1 and not _slashes_per_corner(flat, n, comps - 1):
        comps = None  # e.g. `v` corners beside `v/vt/vn` ones: corner by corner
    if comps is not None:
        text = flat.replace("//", "/0/").replace("/", " ")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # text that is not numbers: the slow path says
            arr = np.fromstring(text, dtype=np.int64, sep=" ")
        if arr.size == n * comps:
            arr = arr.reshape(n, comps) - 1
            corners = np.full((n, 3), -1, dtype=np.int64)
            corners[:, :comps] = arr
            corners[:, 1:][corners[:, 1:] < 0] = -1  # 0 (absent) and below: no vt / vn
            return sizes, corners
    corners = []
    for tok in flat.split():
        parts = tok.split("/")
        try:
            idx = [int(x) - 1 if x else -1 for x in parts[:3]]
        except ValueError as exc:
            raise MeshError(f"OBJ: bad face corner {tok!r}") from exc
        corners.append((idx + [-1, -1])[:3])
    return sizes, np.asarray(corners, dtype=np.int64).reshape(-1, 3)


def _distinct_corners(corners: np.ndarray, nv: int, nvt: int, nvn: int):
    """(first index of each distinct (v, vt, vn), group of each corner): one integer key
    per corner (v, vt + 1, vn + 1 in mixed radix) and one sort; rows when keys overflow."""
    if nv * (nvt + 1) * (nvn + 1) < 2**62:
        key = (corners[:, 0] * (nvt + 1) + corners[:, 1] + 1) * (nvn + 1) + corners[:, 2] + 1
        return groups(key)
    _, first, inverse = np.unique(corners, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


def _slashes_per_corner(flat: str, n: int, k: int) -> bool:
    """Whether each of the n whitespace-separated corners of `flat` holds exactly k '/'
    (counted over the characters at once, not corner by corner)."""
    b = np.frombuffer(flat.encode("utf-8", "replace"), dtype=np.uint8)
    space = b <= 32  # the separators split() knows in such text: spaces, tabs, CR...
    start = ~space
    start[1:] &= space[:-1]
    starts = np.flatnonzero(start)
    if len(starts) != n:
        return False
    token = np.searchsorted(starts, np.flatnonzero(b == ord("/")), side="right") - 1
    return bool(np.all(np.bincount(token, minlength=n) == k))


def _floats(lines: list[str], width: int, what: str) -> np.ndarray:
    """(N, width) float64 from the text after `v`/`vt`/`vn` (extra columns such as w or
    vertex colours are dropped; a `vt` with one coordinate gets v = 0)."""
    try:
        flat = np.array(" ".join(lines).split(), dtype=np.float64)
        if flat.size == width * len(lines):
            out = flat.reshape(-1, width)
        else:
            rows = [ln.split() for ln in lines]
            if min(len(r) for r in rows) < (1 if what == "vt" else width):
                raise MeshError(f"OBJ: a {what} line has too few numbers")
            out = np.array([(r + ["0"] * width)[:width] for r in rows], dtype=np.float64)
    except ValueError as exc:
        if isinstance(exc, MeshError):
            raise
        raise MeshError(f"OBJ: a {what} line holds something other than numbers") from exc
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

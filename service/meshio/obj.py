"""Wavefront OBJ: file vertices are the `v` lines, objects the `o` statements.

Read here rather than by trimesh, whose loader splits vertices per (v, vt, vn) before
anything else can see the file's order and fans every polygon. Each object's split vertices
are its distinct (v, vt, vn) corners, in order of first use, each mapped back to its `v`
line. `g` names objects only in a file without `o`. Materials (`mtllib`, `usemtl`) are not
followed: no file next to the upload is ever opened.
"""

from __future__ import annotations

import numpy as np

from .errors import MeshError, check_counts
from .polygons import triangulate
from .scene import MeshObject, Node, Scene


def read_obj(data: bytes, limits, up: str) -> Scene:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    v, vt, vn = [], [], []
    objects = []  # [name, sizes, flat corner (v, vt, vn) triples]
    group_names = []
    has_o = False
    faces_seen = 0
    current = None

    def start(name: str):
        nonlocal current
        current = [name, [], []]
        objects.append(current)

    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line[0] == "#":
            continue
        key, _, rest = line.partition(" ")
        if key == "v":
            v.append(rest)
        elif key == "vt":
            vt.append(rest)
        elif key == "vn":
            vn.append(rest)
        elif key == "f":
            if current is None:
                start(group_names[-1] if (group_names and not has_o) else "mesh")
            tokens = rest.split()
            if len(tokens) < 3:
                raise MeshError(f"OBJ line {lineno}: a face needs at least 3 corners")
            current[1].append(len(tokens))
            for tok in tokens:
                parts = tok.split("/")
                try:
                    iv = int(parts[0])
                    it = int(parts[1]) if len(parts) > 1 and parts[1] else 0
                    iN = int(parts[2]) if len(parts) > 2 and parts[2] else 0
                except ValueError as exc:
                    raise MeshError(f"OBJ line {lineno}: bad face corner {tok!r}") from exc
                # 1-based; negative counts back from the latest line of that kind
                current[2].append(
                    (
                        iv - 1 if iv > 0 else len(v) + iv,
                        (it - 1 if it > 0 else len(vt) + it) if it else -1,
                        (iN - 1 if iN > 0 else len(vn) + iN) if iN else -1,
                    )
                )
            faces_seen += 1
            if faces_seen > limits.max_faces:
                check_counts(limits, len(v), faces_seen)
        elif key == "o":
            has_o = True
            start(rest.strip() or f"object_{len(objects)}")
        elif key == "g":
            group_names.append(rest.strip() or "group")
            if not has_o and current is not None:
                current = None
        if len(v) > limits.max_vertices:
            check_counts(limits, len(v), 0)
    if not v:
        raise MeshError("OBJ: no vertex (v) lines")
    positions = _floats(v, 3, "v")
    uv_table = _floats(vt, 2, "vt") if vt else np.zeros((0, 2))
    n_table = _floats(vn, 3, "vn") if vn else np.zeros((0, 3))

    scene_objects, nodes = [], []
    changes = set()
    for name, sizes, triples in objects:
        if not sizes:
            continue
        corners = np.asarray(triples, dtype=np.int64).reshape(-1, 3)
        for col, table, what in ((0, positions, "v"), (1, uv_table, "vt"), (2, n_table, "vn")):
            c = corners[:, col]
            used = c if col == 0 else c[c >= 0]
            if len(used) and (used.min() < 0 or used.max() >= len(table)):
                raise MeshError(f"OBJ: face indices out of range ({what})")
        keys, first, inverse = np.unique(corners, axis=0, return_index=True, return_inverse=True)
        order = np.argsort(first, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        keys = keys[order]
        local = rank[inverse.reshape(-1)]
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
        scene_objects.append(
            MeshObject(
                "points",
                np.eye(4),
                np.arange(len(positions), dtype=np.int64),
                positions,
                None,
                None,
                np.zeros((0, 3), np.int32),
                np.zeros(0, np.int32),
                np.zeros(0, np.int32),
            )
        )
        nodes.append(Node("points", np.eye(4), obj=0))
    scene = Scene(positions, scene_objects, nodes, list(range(len(nodes))), up, "obj")
    for c in sorted(changes):
        scene.note(c)
    return scene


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

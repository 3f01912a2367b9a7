"""glTF 2.0, binary (GLB) or JSON (.gltf with data-URI buffers).

The container and the JSON are read here (`parse`): the GLB chunks by their lengths, the
JSON once by the standard library, after its size (data-URI payloads aside) is checked
against the JSON limit and its objects counted (each `{` of the text) against the object
limit, so that no upload makes more Python objects than those bounds allow (pygltflib
builds a dataclass per entry, at about a millisecond an accessor, and twice). Entries are
then read as plain dicts, each value's type checked where it is used (a 422 naming the
entry). The node hierarchy must be a forest, as the glTF spec says (no node with two
parents, no cycle, roots that are nobody's child): checked before it is walked, so that a
walk visits each node once (a DAG of shared children would cost 2^depth visits).

Accessors are decoded as numpy views of the buffers (byte strides, normalised integers
and sparse substitutions included). A buffer or image that points anywhere but into the
upload itself (a file name, a URL) is refused: the server never opens a file or a
connection on a client's behalf.

The scene's nodes are walked depth first from the default scene's roots; every node with a
mesh is one object (named after the node), its primitives merged, their world transform
the product of the node's and its parents' matrices (or TRS). File vertices are, object
after object, each primitive's POSITION accessor in order: an instanced mesh counts once
per instance. TEXCOORD_0 is read with v flipped to the OpenGL-style v up that baking uses.
Primitive modes: triangles, strips, fans and points; lines keep their vertices, no faces.
"""

from __future__ import annotations

import base64
import binascii
import json
import re
import struct
from dataclasses import dataclass

import numpy as np

from service.meshio.clock import checkpoint
from service.meshio.errors import Limits, MeshError, check_counts
from service.meshio.scene import MeshObject, Node, Scene

COMPONENT = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
# Draco primitives are decoded through DracoPy (`draco.py`); meshopt's buffers would need
# its decoder, of which PyPI holds no maintained build (the one binding is a young
# independent wrapper): a 422 naming the extension. Quantised (integer) attributes are
# read as floats.
DRACO = "KHR_draco_mesh_compression"
UNSUPPORTED = ("EXT_meshopt_compression",)
DATA_URI = re.compile(rb'"data:[^"\\]*"')
JSON_CHUNK, BIN_CHUNK = 0x4E4F534A, 0x004E4942
# JSON objects per object the limits allow (a mesh object is a node, a mesh, its
# primitives, their attributes and accessors, buffer views...)
OBJECTS_PER_OBJECT = 16


@dataclass
class Document:
    """A parsed glTF: its JSON (dicts and lists, checked as a forest of nodes) and the
    GLB's BIN chunk (None for a .gltf)."""

    json: dict
    blob: bytes | None
    binary: bool

    def entries(self, key: str) -> list:
        """The top-level array `key` ([] when absent; a 422 when it is no array)."""
        value = self.json.get(key, [])
        if not isinstance(value, list):
            raise MeshError(f"glTF: {key} must be an array")
        return value

    def entry(self, key: str, index, what: str) -> dict:
        """`key[index]` as a dict, or a 422 naming `what` when it does not exist."""
        items = self.entries(key)
        if not _is_int(index) or not 0 <= index < len(items):
            raise MeshError(f"glTF: {what}: {key}[{index}] does not exist")
        item = items[index]
        if not isinstance(item, dict):
            raise MeshError(f"glTF: {key}[{index}] must be an object")
        return item


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _int(d: dict, key: str, where: str, default=None, lo: int = 0):
    """d[key] as an int of at least `lo` (`default` when absent), else a 422."""
    v = d.get(key, default)
    if v is None and default is None:
        return None
    if not _is_int(v) or v < lo or v > 2**53:
        raise MeshError(f"glTF: {where}.{key} must be an integer of at least {lo}")
    return v


def _numbers(d: dict, key: str, where: str, n: int):
    v = d.get(key)
    if v is None:
        return None
    if (
        not isinstance(v, list)
        or len(v) != n
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
    ):
        raise MeshError(f"glTF: {where}.{key} must be {n} numbers")
    return v


def parse(data: bytes, binary: bool, limits: Limits) -> Document:
    """The upload as a `Document`: the GLB container (a .gltf that starts with the GLB
    magic is read as one), the JSON within the limits, the node forest checked."""
    blob = None
    if binary or data[:4] == b"glTF":
        text, blob = _glb_chunks(data)
        binary = True
    else:
        text = data
    payloads = sum(len(m) for m in DATA_URI.findall(text)) if b'"data:' in text else 0
    if len(text) - payloads > limits.max_json_bytes:
        raise MeshError(
            f"glTF: the JSON is {len(text) - payloads} bytes (data-URI payloads aside), "
            f"more than the limit of {limits.max_json_bytes}"
        )
    objects = text.count(b"{")
    if objects > OBJECTS_PER_OBJECT * limits.max_objects:
        raise MeshError(
            f"glTF: the JSON holds {objects} objects, more than the limit of "
            f"{OBJECTS_PER_OBJECT * limits.max_objects}"
        )
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MeshError(f"glTF: not JSON (line {exc.lineno}, column {exc.colno})") from exc
    except (ValueError, RecursionError) as exc:  # not UTF-8, or nested past Python's stack
        raise MeshError("glTF: not readable JSON (not UTF-8, or nested too deep)") from exc
    if not isinstance(doc, dict):
        raise MeshError("glTF: the JSON is not an object")
    out = Document(doc, blob, binary)
    _check_forest(out)
    return out


def _glb_chunks(data: bytes) -> tuple[bytes, bytes | None]:
    """(JSON chunk, BIN chunk or None) of a GLB, by the container's own lengths."""
    if len(data) < 20 or data[:4] != b"glTF":
        raise MeshError("glTF: not a GLB file (no glTF header)")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise MeshError(f"glTF: GLB version {version} is not supported")
    end = min(length, len(data))
    at, text, blob = 12, None, None
    while at + 8 <= end:
        size, kind = struct.unpack_from("<II", data, at)
        if at + 8 + size > end:
            raise MeshError("glTF: a GLB chunk reaches past the file")
        chunk = data[at + 8 : at + 8 + size]
        if kind == JSON_CHUNK and text is None:
            text = chunk
        elif kind == BIN_CHUNK and blob is None:
            blob = chunk
        at += 8 + size
    if text is None:
        raise MeshError("glTF: no JSON chunk")
    return text, blob


def _check_forest(doc: Document) -> None:
    """The nodes as a forest: every child an existing node with this one parent, no node
    its own ancestor, every scene root nobody's child (422 naming the entry)."""
    nodes = doc.entries("nodes")
    parent = [-1] * len(nodes)
    for i, node in enumerate(nodes):
        if not isinstance(node, dict):
            raise MeshError(f"glTF: nodes[{i}] must be an object")
        children = node.get("children", [])
        if not isinstance(children, list):
            raise MeshError(f"glTF: nodes[{i}].children must be an array")
        for c in children:
            if not _is_int(c) or not 0 <= c < len(nodes):
                raise MeshError(f"glTF: nodes[{i}].children: node {c!r} does not exist")
            if parent[c] >= 0 or c == i:
                first = "itself" if c == i else f"nodes[{parent[c]}]"
                raise MeshError(
                    f"glTF: nodes[{i}].children: node {c} already has a parent ({first}); "
                    "a glTF node has at most one parent"
                )
            parent[c] = i
    # a cycle: following the parents from some node comes back to it
    state = [0] * len(nodes)  # 0 not seen, 1 on the path followed now, 2 done
    for i in range(len(nodes)):
        path, j = [], i
        while j >= 0 and state[j] == 0:
            state[j] = 1
            path.append(j)
            j = parent[j]
        if j >= 0 and state[j] == 1:
            raise MeshError(f"glTF: nodes[{parent[j]}].children: node {j} is its own ancestor")
        for q in path:
            state[q] = 2
    for k, scene in enumerate(doc.entries("scenes")):
        if not isinstance(scene, dict):
            raise MeshError(f"glTF: scenes[{k}] must be an object")
        roots = scene.get("nodes", [])
        if not isinstance(roots, list):
            raise MeshError(f"glTF: scenes[{k}].nodes must be an array")
        seen = set()
        for r in roots:
            if not _is_int(r) or not 0 <= r < len(nodes):
                raise MeshError(f"glTF: scenes[{k}].nodes: node {r!r} does not exist")
            if parent[r] >= 0 or r in seen:
                raise MeshError(
                    f"glTF: scenes[{k}].nodes: node {r} is a root twice or another's child"
                )
            seen.add(r)


def scene_roots(doc: Document) -> list[int]:
    """The default scene's root nodes (every parentless node when there are no scenes)."""
    scenes = doc.entries("scenes")
    index = _int(doc.json, "scene", "glTF", 0)
    if scenes:
        if not 0 <= index < len(scenes):
            raise MeshError("glTF: the default scene does not exist")
        return list(scenes[index].get("nodes", []))
    nodes = doc.entries("nodes")
    children = {c for n in nodes for c in n.get("children", [])}
    return [i for i in range(len(nodes)) if i not in children]


def walk(doc: Document):
    """(node index, parent's position in the walk or -1) of every node under the default
    scene's roots, depth first, parents before children; each node once (a forest)."""
    nodes = doc.entries("nodes")
    stack = [(r, -1) for r in reversed(scene_roots(doc))]
    order = 0
    while stack:
        if order % 256 == 0:
            checkpoint()
        i, parent = stack.pop()
        yield i, parent
        stack.extend((c, order) for c in reversed(nodes[i].get("children", [])))
        order += 1


def read_gltf(doc: Document, limits, up: str) -> Scene:
    for ext in doc.json.get("extensionsRequired", None) or []:
        if not isinstance(ext, str):
            raise MeshError("glTF: extensionsRequired must hold names")
        if ext in UNSUPPORTED or (ext.startswith(("KHR_draco", "EXT_meshopt")) and ext != DRACO):
            raise MeshError(f"glTF: required extension {ext} is not supported")
    buffers = _buffers(doc)
    for k, image in enumerate(doc.entries("images")):
        uri = image.get("uri") if isinstance(image, dict) else None
        if uri is not None and not (isinstance(uri, str) and uri.startswith("data:")):
            raise MeshError(f"glTF: images[{k}] refers to an external file or URL")
    reader = _Accessors(doc, buffers)
    nodes: list[Node] = []
    objects: list[MeshObject] = []
    points: list[np.ndarray] = []
    count = [0, 0]  # file vertices, triangles so far (limits)
    worlds: list[np.ndarray] = []
    roots = []
    vertices = 0
    for i, parent in walk(doc):
        src = doc.entries("nodes")[i]
        local = _node_matrix(src, i)
        world = local if parent < 0 else worlds[parent] @ local
        worlds.append(world)
        me = len(nodes)
        name = src.get("name")
        nodes.append(Node(name if isinstance(name, str) and name else f"node_{i}", local))
        if parent < 0:
            roots.append(me)
        else:
            nodes[parent].children.append(me)
        if src.get("mesh") is not None:
            if len(objects) >= limits.max_objects:
                raise MeshError(
                    f"glTF: the scene places more than {limits.max_objects} meshes (the "
                    "limit of objects)"
                )
            obj = _mesh_object(reader, doc, src, i, world, count, limits, me)
            obj.vertex += vertices
            vertices += len(obj.positions)
            points.append(obj.world_positions())
            nodes[me].obj = len(objects)
            objects.append(obj)
    if not objects or not vertices:
        raise MeshError("glTF: the scene holds no mesh")
    fmt = "glb" if doc.binary else "gltf"
    return Scene(np.concatenate(points), objects, nodes, roots, up, fmt)


def _buffers(doc: Document) -> list[bytes]:
    out = []
    for k, buf in enumerate(doc.entries("buffers")):
        if not isinstance(buf, dict):
            raise MeshError(f"glTF: buffers[{k}] must be an object")
        uri = buf.get("uri")
        if uri is None:
            if k != 0 or doc.blob is None:
                raise MeshError(f"glTF: buffers[{k}] has no data")
            out.append(doc.blob)
        elif isinstance(uri, str) and uri.startswith("data:"):
            head, sep, payload = uri.partition(",")
            if not sep or not head.endswith(";base64"):
                raise MeshError(f"glTF: buffers[{k}] is a data URI without base64 data")
            try:
                out.append(base64.b64decode(payload, validate=True))
            except (binascii.Error, ValueError) as exc:
                raise MeshError(f"glTF: buffers[{k}] holds invalid base64") from exc
        else:
            raise MeshError(f"glTF: buffers[{k}] refers to an external file or URL")
        length = _int(buf, "byteLength", f"buffers[{k}]", 0)
        if len(out[-1]) < length:
            raise MeshError(f"glTF: buffers[{k}] is shorter than its byteLength")
    return out


def _node_matrix(node: dict, i: int) -> np.ndarray:
    where = f"nodes[{i}]"
    matrix = _numbers(node, "matrix", where, 16)
    if matrix is not None:
        m = np.asarray(matrix, dtype=np.float64).reshape(4, 4).T  # column-major
    else:
        t = np.asarray(_numbers(node, "translation", where, 3) or [0, 0, 0], dtype=np.float64)
        rotation = _numbers(node, "rotation", where, 4) or [0, 0, 0, 1]
        x, y, z, w = np.asarray(rotation, dtype=np.float64)
        s = np.asarray(_numbers(node, "scale", where, 3) or [1, 1, 1], dtype=np.float64)
        r = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        m = np.eye(4)
        m[:3, :3] = r * s[None, :]
        m[:3, 3] = t
    if not np.isfinite(m).all():
        raise MeshError(f"glTF: node {node.get('name')!r} has a non-finite transform")
    return m


class _Accessors:
    def __init__(self, doc: Document, buffers):
        self.doc, self.buffers = doc, buffers

    def accessor(self, index, what: str) -> dict:
        return self.doc.entry("accessors", index, what)

    def count(self, index, what: str) -> int:
        return _int(self.accessor(index, what), "count", f"accessors[{index}]", 0)

    def read(self, index: int, what: str, rows: int | None = None) -> np.ndarray:
        """(count, width) array of accessor `index` (float64 for floats and normalised
        ints); rows : the count it must have (checked before anything is made)."""
        acc = self.accessor(index, what)
        where = f"accessors[{index}]"
        ctype, kind = acc.get("componentType"), acc.get("type")
        if not _is_int(ctype) or ctype not in COMPONENT or kind not in WIDTH:
            raise MeshError(f"glTF: {what} accessor has an unknown component type")
        dt = np.dtype(COMPONENT[ctype])
        width, count = WIDTH[kind], _int(acc, "count", where, 0)
        if rows is not None and count != rows:
            raise MeshError(f"glTF: {what} has {count} entries, its POSITION {rows}")
        if acc.get("bufferView") is None:
            out = np.zeros((count, width), dtype=dt)
        else:
            out = self._view(acc, where, dt, width, count, what)
        sparse = acc.get("sparse")
        if sparse is not None:
            if not isinstance(sparse, dict):
                raise MeshError(f"glTF: {where}.sparse must be an object")
            n = _int(sparse, "count", f"{where}.sparse", 0)
            if n > count:
                raise MeshError(f"glTF: {what} has more sparse entries than entries")
            if n:
                out = out.copy()
                idx_part, val_part = sparse.get("indices"), sparse.get("values")
                if not isinstance(idx_part, dict) or not isinstance(val_part, dict):
                    raise MeshError(f"glTF: {where}.sparse needs indices and values")
                idx_dt = np.dtype(COMPONENT.get(idx_part.get("componentType"), "<u4"))
                idx = self._raw(idx_part, idx_dt, n, f"{where}.sparse.indices")
                vals = self._raw(val_part, dt, n * width, f"{where}.sparse.values")
                if idx.max() >= count:
                    raise MeshError(f"glTF: {what} sparse indices out of range")
                out[idx.astype(np.int64)] = vals.reshape(-1, width)
        if dt.kind == "f":
            return out.astype(np.float64)
        if acc.get("normalized"):
            top = float(np.iinfo(dt).max)
            return np.maximum(out.astype(np.float64) / top, -1.0)
        return out

    def _span(self, index, what: str) -> tuple[dict, bytes, int]:
        """(buffer view `index`, its buffer, its byteOffset)."""
        view = self.doc.entry("bufferViews", index, what)
        b = _int(view, "buffer", f"bufferViews[{index}]", 0)
        if not b < len(self.buffers):
            raise MeshError(f"glTF: {what} buffer does not exist")
        return view, self.buffers[b], _int(view, "byteOffset", f"bufferViews[{index}]", 0)

    def _view(self, acc, where, dt, width, count, what):
        view, buf, view_start = self._span(acc.get("bufferView"), what)
        vwhere = f"bufferViews[{acc.get('bufferView')}]"
        start = view_start + _int(acc, "byteOffset", where, 0)
        elem = dt.itemsize * width
        stride = _int(view, "byteStride", vwhere, 0) or elem
        if stride < elem:
            raise MeshError(f"glTF: {what} byteStride smaller than an element")
        end = start + (count - 1) * stride + elem if count else start
        view_end = view_start + _int(view, "byteLength", vwhere, 0)
        if end > min(len(buf), view_end):
            raise MeshError(f"glTF: {what} accessor reaches past its bufferView")
        return np.ndarray(
            (count, width), dtype=dt, buffer=buf, offset=start, strides=(stride, dt.itemsize)
        )

    def view_bytes(self, index, what: str) -> bytes:
        """The bytes of buffer view `index` (a compressed primitive's)."""
        view, buf, start = self._span(index, what)
        end = start + _int(view, "byteLength", f"bufferViews[{index}]", 0)
        if end > len(buf):
            raise MeshError(f"glTF: {what} bufferView reaches past its buffer")
        return bytes(memoryview(buf)[start:end])

    def _raw(self, part: dict, dt, n: int, where: str):
        _, buf, view_start = self._span(part.get("bufferView"), where)
        start = view_start + _int(part, "byteOffset", where, 0)
        if start + n * dt.itemsize > len(buf):
            raise MeshError(f"glTF: {where} reaches past its buffer")
        return np.frombuffer(buf, dtype=dt, count=n, offset=start)


def _mesh_object(reader, doc, node, i, world, count, limits, node_index) -> MeshObject:
    mesh_index = node.get("mesh")
    mesh = doc.entry("meshes", mesh_index, f"nodes[{i}].mesh")
    primitives = mesh.get("primitives", [])
    if not isinstance(primitives, list):
        raise MeshError(f"glTF: meshes[{mesh_index}].primitives must be an array")
    pos, nrm, uvs, tris, vertex_base = [], [], [], [], 0
    for k, prim in enumerate(primitives):
        what = f"meshes[{mesh_index}].primitives[{k}]"
        attrs = prim.get("attributes") if isinstance(prim, dict) else None
        if not isinstance(attrs, dict) or attrs.get("POSITION") is None:
            raise MeshError(f"glTF: {what} has no POSITION")
        if not limits.counted:  # a file `meshio.counts` could not count
            check_counts(limits, count[0] + reader.count(attrs["POSITION"], what), count[1])
        mode = _int(prim, "mode", what, 4)
        compressed = (prim.get("extensions") or {}).get(DRACO)
        if compressed is not None:
            p, normal, uv, idx = _draco_primitive(reader, compressed, attrs, what, count, limits)
        else:
            p = reader.read(attrs["POSITION"], what + " POSITION").astype(np.float64)
            normal = uv = None
            if attrs.get("NORMAL") is not None:
                normal = reader.read(attrs["NORMAL"], what + " NORMAL", len(p)) * 1.0
            if attrs.get("TEXCOORD_0") is not None:
                uv = reader.read(attrs["TEXCOORD_0"], what + " TEXCOORD_0", len(p))
            if prim.get("indices") is not None:
                idx = reader.read(prim["indices"], what + " indices").reshape(-1).astype(np.int64)
            else:
                idx = np.arange(len(p), dtype=np.int64)
        if p.shape[1] != 3:
            raise MeshError(f"glTF: {what} POSITION is not VEC3")
        pos.append(p)
        if normal is not None and normal.shape != (len(p), 3):
            raise MeshError(f"glTF: {what} NORMAL does not match POSITION")
        nrm.append(normal)
        if uv is not None:
            if uv.shape != (len(p), 2):
                raise MeshError(f"glTF: {what} TEXCOORD_0 does not match POSITION")
            uv = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])
        uvs.append(uv)
        t = _triangles(idx, mode, what)
        if len(t) and (t.min() < 0 or t.max() >= len(p)):
            raise MeshError(f"glTF: {what} indices out of range")
        count[0] += len(p)
        count[1] += len(t)
        if not limits.counted:
            check_counts(limits, count[0], count[1])
        tris.append(t + vertex_base)
        vertex_base += len(p)
    if not pos:
        raise MeshError(f"glTF: mesh {mesh_index} has no primitives")
    positions = np.concatenate(pos)
    if not np.isfinite(positions).all():
        raise MeshError("glTF: POSITION contains NaN or infinite values")
    normals = np.concatenate(nrm) if all(x is not None for x in nrm) else None
    uv_all = np.concatenate(uvs) if all(x is not None for x in uvs) else None
    if normals is not None and not np.isfinite(normals).all():
        normals = None
    if uv_all is not None and not np.isfinite(uv_all).all():
        raise MeshError("glTF: TEXCOORD_0 contains NaN or infinite values")
    triangles = np.concatenate(tris).astype(np.int32)
    name = node.get("name") or mesh.get("name") or f"mesh_{mesh_index}"
    return MeshObject.whole(
        name if isinstance(name, str) else f"mesh_{mesh_index}",
        positions,
        triangles,
        normals=normals,
        uvs=uv_all,
        world=world,
        node=node_index,
    )


def _draco_primitive(reader, ext, attrs, what: str, count, limits):
    """(positions, normals or None, uvs or None, indices) of a KHR_draco_mesh_compression
    primitive: its counts read from the Draco header and held to the limits before it is
    decoded (`draco.header_counts`), the decoded mesh held to its accessors' counts (the
    extension's rule), each attribute found by the unique id the extension names."""
    from service.meshio import draco

    where = f"{what} {DRACO}"
    if not isinstance(ext, dict) or not isinstance(ext.get("attributes"), dict):
        raise MeshError(f"glTF: {where} needs bufferView and attributes")
    ids = {}
    for name in ("POSITION", "NORMAL", "TEXCOORD_0"):
        if name in ext["attributes"] and name in attrs:
            ids[name] = _int(ext["attributes"], name, f"{where}.attributes", 0)
    if "POSITION" not in ids:
        raise MeshError(f"glTF: {where} compresses no POSITION")
    data = reader.view_bytes(ext.get("bufferView"), where)
    try:
        vertices, faces = draco.header_counts(data)
    except ValueError as exc:
        raise MeshError(f"glTF: {where}: {exc}") from exc
    # an edgebreaker mesh splits vertices at attribute seams: at most three a face
    check_counts(limits, count[0] + max(vertices, min(3 * faces, 3 * vertices)), count[1] + faces)
    checkpoint()
    try:
        decoded, triangles = draco.decode(data, ids)
    except draco.DECODE_ERRORS as exc:
        raise MeshError(f"glTF: {where}: the Draco data cannot be decoded") from exc
    p = decoded["POSITION"]
    declared = reader.count(attrs["POSITION"], what)
    if len(p) != declared or len(triangles) != faces:
        raise MeshError(
            f"glTF: {where} decodes to {len(p)} vertices and {len(triangles)} triangles; "
            f"its POSITION accessor says {declared}, its header {faces} triangles"
        )
    return p, decoded.get("NORMAL"), decoded.get("TEXCOORD_0"), triangles.reshape(-1)


def _triangles(idx: np.ndarray, mode: int, what: str) -> np.ndarray:
    if mode == 4:
        if len(idx) % 3:
            raise MeshError(f"glTF: {what} index count is not a multiple of 3")
        return idx.reshape(-1, 3)
    if mode == 5:  # strip: every other triangle turned to keep the winding
        if len(idx) < 3:
            return np.zeros((0, 3), np.int64)
        k = np.arange(len(idx) - 2)
        t = np.column_stack([idx[k], idx[k + 1], idx[k + 2]])
        odd = k % 2 == 1
        t[odd] = t[odd][:, [1, 0, 2]]
        return t
    if mode == 6:  # fan
        if len(idx) < 3:
            return np.zeros((0, 3), np.int64)
        k = np.arange(1, len(idx) - 1)
        return np.column_stack([np.full(len(k), idx[0]), idx[k], idx[k + 1]])
    if mode in (0, 1, 2, 3):  # points and lines: vertices without faces
        return np.zeros((0, 3), np.int64)
    raise MeshError(f"glTF: {what} has an unknown mode {mode}")

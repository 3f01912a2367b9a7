"""glTF 2.0, binary (GLB) or JSON (.gltf with data-URI buffers), through pygltflib.

pygltflib parses the container and the JSON; accessors are decoded here as numpy views of
the buffers (byte strides, normalised integers and sparse substitutions included). A buffer
or image that points anywhere but into the upload itself (a file name, a URL) is refused:
the server never opens a file or a connection on a client's behalf.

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
import warnings

import numpy as np
import pygltflib

from service.meshio.errors import MeshError, check_counts
from service.meshio.scene import MeshObject, Node, Scene

COMPONENT = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
# compressed buffers need their decoders; quantised (integer) attributes are read as floats
UNSUPPORTED = ("KHR_draco_mesh_compression", "EXT_meshopt_compression")


def read_gltf(data: bytes, limits, up: str, binary: bool) -> Scene:
    gltf = _parse(data, binary)
    for ext in gltf.extensionsRequired or []:
        if ext in UNSUPPORTED or ext.startswith(("KHR_draco", "EXT_meshopt")):
            raise MeshError(f"glTF: required extension {ext} is not supported")
    buffers = _buffers(gltf)
    for k, image in enumerate(gltf.images or []):
        if image.uri is not None and not image.uri.startswith("data:"):
            raise MeshError(f"glTF: images[{k}] refers to an external file or URL")
    reader = _Accessors(gltf, buffers)

    # the hierarchy: every node reachable from the scene's roots, depth first
    scene_index = gltf.scene if gltf.scene is not None else 0
    if gltf.scenes:
        if not 0 <= scene_index < len(gltf.scenes):
            raise MeshError("glTF: the default scene does not exist")
        roots_in = list(gltf.scenes[scene_index].nodes or [])
    else:
        roots_in = list(range(len(gltf.nodes or [])))
    nodes: list[Node] = []
    objects: list[MeshObject] = []
    points: list[np.ndarray] = []
    count = [0, 0]  # file vertices, triangles so far (limits)
    visiting: set[int] = set()

    def visit(i: int, parent_world: np.ndarray) -> int:
        if not 0 <= i < len(gltf.nodes or []) or i in visiting:
            raise MeshError(f"glTF: node {i} does not exist or is its own ancestor")
        visiting.add(i)
        src = gltf.nodes[i]
        local = _node_matrix(src)
        world = parent_world @ local
        me = len(nodes)
        nodes.append(Node(src.name or f"node_{i}", local))
        if src.mesh is not None:
            obj = _mesh_object(reader, gltf, src, world, count, limits, len(nodes) - 1)
            obj.vertex += sum(len(p) for p in points)
            points.append(obj.world_positions())
            nodes[me].obj = len(objects)
            objects.append(obj)
        for c in src.children or []:
            nodes[me].children.append(visit(c, world))
        visiting.discard(i)
        return me

    roots = [visit(i, np.eye(4)) for i in roots_in]
    if not objects or not sum(len(p) for p in points):
        raise MeshError("glTF: the scene holds no mesh")
    return Scene(np.concatenate(points), objects, nodes, roots, up, "glb" if binary else "gltf")


def _parse(data: bytes, binary: bool) -> pygltflib.GLTF2:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pygltflib warns about unknown chunks
        try:
            if binary or data[:4] == b"glTF":
                gltf = pygltflib.GLTF2.load_from_bytes(data)
            else:
                text = data.decode("utf-8")
                json.loads(text)  # a clear error for text that is no JSON at all
                gltf = pygltflib.GLTF2.gltf_from_json(text)
        except Exception as exc:
            what = "not glTF JSON" if not binary else "not a GLB container"
            raise MeshError(f"glTF: not a readable file ({what})") from exc
    if gltf is None:
        raise MeshError("glTF: no JSON chunk")
    return gltf


def _buffers(gltf) -> list[bytes]:
    out = []
    for k, buf in enumerate(gltf.buffers or []):
        if buf.uri is None:
            blob = gltf.binary_blob() if k == 0 else None
            if blob is None:
                raise MeshError(f"glTF: buffers[{k}] has no data")
            out.append(bytes(blob))
        elif buf.uri.startswith("data:"):
            head, sep, payload = buf.uri.partition(",")
            if not sep or not head.endswith(";base64"):
                raise MeshError(f"glTF: buffers[{k}] is a data URI without base64 data")
            try:
                out.append(base64.b64decode(payload, validate=True))
            except (binascii.Error, ValueError) as exc:
                raise MeshError(f"glTF: buffers[{k}] holds invalid base64") from exc
        else:
            raise MeshError(f"glTF: buffers[{k}] refers to an external file or URL")
        if buf.byteLength is not None and len(out[-1]) < buf.byteLength:
            raise MeshError(f"glTF: buffers[{k}] is shorter than its byteLength")
    return out


def _node_matrix(node) -> np.ndarray:
    if node.matrix is not None and len(node.matrix) == 16:
        m = np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T  # column-major
    else:
        t = np.asarray(node.translation or [0, 0, 0], dtype=np.float64)
        x, y, z, w = np.asarray(node.rotation or [0, 0, 0, 1], dtype=np.float64)
        s = np.asarray(node.scale or [1, 1, 1], dtype=np.float64)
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
        raise MeshError(f"glTF: node {node.name!r} has a non-finite transform")
    return m


class _Accessors:
    def __init__(self, gltf, buffers):
        self.gltf, self.buffers = gltf, buffers

    def count(self, index) -> int:
        acc_list = self.gltf.accessors or []
        if isinstance(index, int) and 0 <= index < len(acc_list):
            return int(acc_list[index].count or 0)
        return 0

    def read(self, index: int, what: str) -> np.ndarray:
        """(count, width) array of accessor `index` (float64 for floats and normalised ints)."""
        acc_list = self.gltf.accessors or []
        if index is None or not 0 <= index < len(acc_list):
            raise MeshError(f"glTF: {what} accessor {index} does not exist")
        acc = acc_list[index]
        if acc.componentType not in COMPONENT or acc.type not in WIDTH:
            raise MeshError(f"glTF: {what} accessor has an unknown component type")
        dt = np.dtype(COMPONENT[acc.componentType])
        width, count = WIDTH[acc.type], int(acc.count or 0)
        if acc.bufferView is None:
            out = np.zeros((count, width), dtype=dt)
        else:
            out = self._view(acc, dt, width, count, what)
        if acc.sparse is not None and acc.sparse.count:
            out = out.copy()
            sp = acc.sparse
            idx_dt = np.dtype(COMPONENT.get(sp.indices.componentType, "<u4"))
            idx = self._raw(sp.indices.bufferView, sp.indices.byteOffset or 0, idx_dt, sp.count)
            vals = self._raw(sp.values.bufferView, sp.values.byteOffset or 0, dt, sp.count * width)
            if len(idx) and (idx.max() >= count):
                raise MeshError(f"glTF: {what} sparse indices out of range")
            out[idx.astype(np.int64)] = vals.reshape(-1, width)
        if dt.kind == "f":
            return out.astype(np.float64)
        if acc.normalized:
            top = float(np.iinfo(dt).max)
            return np.maximum(out.astype(np.float64) / top, -1.0)
        return out

    def _view(self, acc, dt, width, count, what):
        views = self.gltf.bufferViews or []
        if not 0 <= acc.bufferView < len(views):
            raise MeshError(f"glTF: {what} bufferView does not exist")
        view = views[acc.bufferView]
        if not 0 <= (view.buffer or 0) < len(self.buffers):
            raise MeshError(f"glTF: {what} buffer does not exist")
        buf = self.buffers[view.buffer or 0]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        elem = dt.itemsize * width
        stride = view.byteStride or elem
        if stride < elem:
            raise MeshError(f"glTF: {what} byteStride smaller than an element")
        end = start + (count - 1) * stride + elem if count else start
        view_end = (view.byteOffset or 0) + (view.byteLength or 0)
        if start < 0 or end > min(len(buf), view_end):
            raise MeshError(f"glTF: {what} accessor reaches past its bufferView")
        return np.ndarray(
            (count, width), dtype=dt, buffer=buf, offset=start, strides=(stride, dt.itemsize)
        )

    def _raw(self, view_index, offset, dt, n):
        views = self.gltf.bufferViews or []
        if view_index is None or not 0 <= view_index < len(views):
            raise MeshError("glTF: sparse bufferView does not exist")
        view = views[view_index]
        buf = self.buffers[view.buffer or 0]
        start = (view.byteOffset or 0) + offset
        if start + n * dt.itemsize > len(buf):
            raise MeshError("glTF: sparse data reaches past its buffer")
        return np.frombuffer(buf, dtype=dt, count=n, offset=start)


def _mesh_object(reader, gltf, node, world, count, limits, node_index) -> MeshObject:
    meshes = gltf.meshes or []
    if not 0 <= node.mesh < len(meshes):
        raise MeshError(f"glTF: node {node.name!r} refers to a missing mesh")
    mesh = meshes[node.mesh]
    pos, nrm, uvs, tris, vertex_base = [], [], [], [], 0
    for k, prim in enumerate(mesh.primitives or []):
        what = f"meshes[{node.mesh}].primitives[{k}]"
        attrs = prim.attributes
        if attrs is None or attrs.POSITION is None:
            raise MeshError(f"glTF: {what} has no POSITION")
        if limits is not None:  # a file `meshio.counts` could not count
            check_counts(limits, count[0] + reader.count(attrs.POSITION), count[1])
        p = reader.read(attrs.POSITION, what + " POSITION").astype(np.float64)
        if p.shape[1] != 3:
            raise MeshError(f"glTF: {what} POSITION is not VEC3")
        pos.append(p)
        nrm.append(
            None if attrs.NORMAL is None else reader.read(attrs.NORMAL, what + " NORMAL") * 1.0
        )
        uv = None
        if attrs.TEXCOORD_0 is not None:
            uv = reader.read(attrs.TEXCOORD_0, what + " TEXCOORD_0").astype(np.float64)
        if uv is not None:
            if uv.shape != (len(p), 2):
                raise MeshError(f"glTF: {what} TEXCOORD_0 does not match POSITION")
            uv = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])
        uvs.append(uv)
        if nrm[-1] is not None and nrm[-1].shape != (len(p), 3):
            raise MeshError(f"glTF: {what} NORMAL does not match POSITION")
        mode = 4 if prim.mode is None else prim.mode
        if prim.indices is not None:
            idx = reader.read(prim.indices, what + " indices").reshape(-1).astype(np.int64)
        else:
            idx = np.arange(len(p), dtype=np.int64)
        t = _triangles(idx, mode, what)
        if len(t) and (t.min() < 0 or t.max() >= len(p)):
            raise MeshError(f"glTF: {what} indices out of range")
        count[0] += len(p)
        count[1] += len(t)
        if limits is not None:
            check_counts(limits, count[0], count[1])
        tris.append(t + vertex_base)
        vertex_base += len(p)
    if not pos:
        raise MeshError(f"glTF: mesh {node.mesh} has no primitives")
    positions = np.concatenate(pos)
    for arr, name in ((positions, "POSITION"),):
        if not np.isfinite(arr).all():
            raise MeshError(f"glTF: {name} contains NaN or infinite values")
    normals = np.concatenate(nrm) if all(x is not None for x in nrm) else None
    uv_all = np.concatenate(uvs) if all(x is not None for x in uvs) else None
    if normals is not None and not np.isfinite(normals).all():
        normals = None
    if uv_all is not None and not np.isfinite(uv_all).all():
        raise MeshError("glTF: TEXCOORD_0 contains NaN or infinite values")
    triangles = np.concatenate(tris).astype(np.int32)
    return MeshObject.whole(
        node.name or mesh.name or f"mesh_{node.mesh}",
        positions,
        triangles,
        normals=normals,
        uvs=uv_all,
        world=world,
        node=node_index,
    )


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

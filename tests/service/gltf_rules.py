"""The glTF 2.0 validation rules every GLB the service writes must pass, as the tests'
own reading of the specification (no maintained Python validator exists; the Khronos
glTF-Validator is a Dart/JavaScript program).

`problems(glb)` reads a GLB from its bytes with nothing but the standard library, numpy
and (for Draco primitives) DracoPy, and returns one `RULE: where: what` line per broken
rule; an empty list is a valid file. The rules, each named as the Khronos validator's
issue codes name them where one exists:

- GLB_*: the container: magic, version 2, total length, a JSON chunk then a BIN chunk,
  each 4-byte aligned, the buffer's byteLength within the BIN chunk's padding.
- EXTENSION_*: every extension used is in extensionsUsed, extensionsRequired within
  extensionsUsed, neither list empty nor repeated.
- BUFFER_VIEW_*: views inside their buffer; image views without target or stride.
- ACCESSOR_*: each accessor inside its view, its offset aligned to its component size
  (vertex attributes to 4 bytes), POSITION with min and max, and min and max, where
  present, equal to the data (ACCESSOR_MIN_MISMATCH / MAX_MISMATCH); finite floats.
- MESH_PRIMITIVE_*: attribute types and component types as the spec's table, one count
  for every attribute, indices below the vertex count and not the primitive restart
  value, triangle index counts a multiple of 3, index views ELEMENT_ARRAY_BUFFER.
- ACCESSOR_NON_UNIT / ACCESSOR_INVALID_SIGN: NORMAL and TANGENT xyz of unit length
  (|1 - |v|| <= 0.00047, the validator's threshold), TANGENT w exactly +1 or -1.
- MATERIAL_*/TEXTURE_*: texture indices valid, each texture's TEXCOORD_n on every
  primitive that uses the material.
- IMAGE_MIME_TYPE_INVALID: an image's mimeType the type its bytes begin with.
- KHR_draco_mesh_compression: the extension required when its accessors have no buffer
  view, its buffer view valid, its attributes the primitive's, and the decoded mesh held
  to the accessor rules above (counts, bounds, unit normals).
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np

GLB_MAGIC, JSON_CHUNK, BIN_CHUNK = 0x46546C67, 0x4E4F534A, 0x004E4942
COMPONENT = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
RESTART = {5121: 0xFF, 5123: 0xFFFF, 5125: 0xFFFFFFFF}
UNIT_THRESHOLD = 0.00047
DRACO = "KHR_draco_mesh_compression"
# allowed (types, component types) of the core attribute semantics
SEMANTICS = {
    "POSITION": ({"VEC3"}, {5126}),
    "NORMAL": ({"VEC3"}, {5126}),
    "TANGENT": ({"VEC4"}, {5126}),
    "TEXCOORD": ({"VEC2"}, {5126, 5121, 5123}),
    "COLOR": ({"VEC3", "VEC4"}, {5126, 5121, 5123}),
}
MIME = {"image/png": b"\x89PNG\r\n\x1a\n", "image/jpeg": b"\xff\xd8\xff"}


def split(glb: bytes) -> tuple[dict, bytes]:
    """(JSON document, BIN chunk) of a well-formed GLB (for tests that break one)."""
    (json_len,) = struct.unpack_from("<I", glb, 12)
    doc = json.loads(glb[20 : 20 + json_len])
    rest = glb[20 + json_len :]
    (bin_len,) = struct.unpack_from("<I", rest, 0) if rest else (0,)
    return doc, rest[8 : 8 + bin_len]


def join(doc: dict, blob: bytes) -> bytes:
    """A GLB of a JSON document and a BIN chunk, both padded as the container asks."""
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob = blob + b"\0" * (-len(blob) % 4)
    chunks = struct.pack("<II", len(text), JSON_CHUNK) + text
    if blob:
        chunks += struct.pack("<II", len(blob), BIN_CHUNK) + blob
    return struct.pack("<III", GLB_MAGIC, 2, 12 + len(chunks)) + chunks


class _Reader:
    def __init__(self, glb: bytes):
        self.out: list[str] = []
        self.doc, self.blob = self._container(glb)

    def fail(self, rule: str, where: str, what: str) -> None:
        self.out.append(f"{rule}: {where}: {what}")

    # -- the container ---------------------------------------------------------------------

    def _container(self, glb: bytes):
        if len(glb) < 20:
            self.fail("GLB_UNEXPECTED_END_OF_HEADER", "header", f"{len(glb)} bytes")
            return {}, b""
        magic, version, length = struct.unpack_from("<III", glb, 0)
        if magic != GLB_MAGIC:
            self.fail("GLB_INVALID_MAGIC", "header", hex(magic))
        if version != 2:
            self.fail("GLB_INVALID_VERSION", "header", str(version))
        if length != len(glb):
            self.fail("GLB_LENGTH_MISMATCH", "header", f"says {length}, has {len(glb)}")
        json_len, json_type = struct.unpack_from("<II", glb, 12)
        if json_type != JSON_CHUNK:
            self.fail("GLB_UNEXPECTED_FIRST_CHUNK", "chunk 0", hex(json_type))
        if json_len % 4:
            self.fail("GLB_CHUNK_LENGTH_UNALIGNED", "JSON chunk", str(json_len))
        try:
            doc = json.loads(glb[20 : 20 + json_len])
        except ValueError as exc:
            self.fail("INVALID_JSON", "JSON chunk", str(exc))
            return {}, b""
        blob = b""
        at = 20 + json_len
        if at < len(glb):
            bin_len, bin_type = struct.unpack_from("<II", glb, at)
            if bin_type != BIN_CHUNK:
                self.fail("GLB_UNKNOWN_CHUNK_TYPE", "chunk 1", hex(bin_type))
            if bin_len % 4:
                self.fail("GLB_CHUNK_LENGTH_UNALIGNED", "BIN chunk", str(bin_len))
            blob = glb[at + 8 : at + 8 + bin_len]
        buffers = doc.get("buffers", [])
        if buffers and "uri" not in buffers[0]:
            size = buffers[0].get("byteLength", 0)
            if not size <= len(blob) <= size + 3:
                self.fail(
                    "BUFFER_GLB_CHUNK_TOO_BIG" if len(blob) > size else "GLB_BUFFER_TOO_SHORT",
                    "buffers[0]", f"byteLength {size}, BIN chunk {len(blob)}",
                )  # fmt: skip
        return doc, blob

    # -- extensions --------------------------------------------------------------------------

    def extensions(self) -> None:
        used = self.doc.get("extensionsUsed")
        required = self.doc.get("extensionsRequired")
        for name, value in (("extensionsUsed", used), ("extensionsRequired", required)):
            if value is not None and (not value or len(set(value)) != len(value)):
                self.fail("ARRAY_LENGTH_OR_DUPLICATES", name, repr(value))
        found = set()

        def walk(node):
            if isinstance(node, dict):
                found.update((node.get("extensions") or {}).keys())
                for v in node.values():
                    walk(v)
            elif isinstance(node, list):
                for v in node:
                    walk(v)

        walk({k: v for k, v in self.doc.items() if k not in ("extensionsUsed",)})
        for name in sorted(found - set(used or [])):
            self.fail("UNDECLARED_EXTENSION", name, "used but not in extensionsUsed")
        for name in sorted(set(required or []) - set(used or [])):
            self.fail("NOT_IN_USED_EXTENSIONS", name, "required but not in extensionsUsed")

    # -- buffer views and accessors ----------------------------------------------------------

    def views(self) -> None:
        image_views = {im.get("bufferView") for im in self.doc.get("images", [])}
        for k, view in enumerate(self.doc.get("bufferViews", [])):
            where = f"bufferViews[{k}]"
            size = self.doc["buffers"][view.get("buffer", 0)]["byteLength"]
            end = view.get("byteOffset", 0) + view["byteLength"]
            if end > size:
                self.fail("BUFFER_VIEW_TOO_LONG", where, f"ends at {end} > {size}")
            if k in image_views and ("target" in view or "byteStride" in view):
                self.fail("BUFFER_VIEW_TARGET_OVERRIDE", where, "an image's view has a target")

    def array(self, index: int, where: str) -> np.ndarray | None:
        """An accessor's values (count, width) as stored, after its layout checks."""
        acc = self.doc["accessors"][index]
        width = WIDTH[acc["type"]]
        dtype = np.dtype(COMPONENT[acc["componentType"]])
        if acc.get("count", 0) < 1:
            self.fail("ACCESSOR_COUNT", where, "count < 1")
        if "bufferView" not in acc:
            return None
        view = self.doc["bufferViews"][acc["bufferView"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        if start % dtype.itemsize:
            self.fail("ACCESSOR_TOTAL_OFFSET_ALIGNMENT", where, f"offset {start}")
        element = dtype.itemsize * width
        stride = view.get("byteStride", element)
        need = acc.get("byteOffset", 0) + stride * (acc["count"] - 1) + element
        if need > view["byteLength"]:
            self.fail("ACCESSOR_TOO_LONG", where, f"needs {need} > {view['byteLength']}")
            return None
        raw = np.frombuffer(self.blob, dtype=np.uint8, count=need, offset=start)
        rows = np.lib.stride_tricks.as_strided(
            raw, shape=(acc["count"], element), strides=(stride, 1)
        )
        return np.ascontiguousarray(rows).view(dtype).reshape(acc["count"], width)

    def bounds(self, acc: dict, values: np.ndarray, where: str) -> None:
        if values.dtype.kind == "f" and not np.isfinite(values).all():
            self.fail("ACCESSOR_INVALID_FLOAT", where, "non-finite values")
            return
        for key, real in (("min", values.min(axis=0)), ("max", values.max(axis=0))):
            if key in acc and not np.array_equal(np.asarray(acc[key], dtype=values.dtype), real):
                self.fail(f"ACCESSOR_{key.upper()}_MISMATCH", where, f"{acc[key]} != {real}")

    def attribute(self, semantic: str, index: int, values, where: str) -> None:
        acc = self.doc["accessors"][index]
        base = semantic.split("_")[0] if semantic[0] != "_" else semantic
        if base in SEMANTICS:
            types, components = SEMANTICS[base]
            if acc["type"] not in types or acc["componentType"] not in components:
                self.fail("MESH_PRIMITIVE_ATTRIBUTE_TYPE", where, f"{acc['type']}")
        if semantic == "POSITION" and ("min" not in acc or "max" not in acc):
            self.fail("MESH_PRIMITIVE_POSITION_ACCESSOR_WITHOUT_BOUNDS", where, "no min/max")
        if values is None:
            return
        self.bounds(acc, values, where)
        if semantic in ("NORMAL", "TANGENT"):
            length = np.linalg.norm(values[:, :3].astype(np.float64), axis=1)
            bad = np.abs(length - 1.0) > UNIT_THRESHOLD
            if bad.any():
                self.fail("ACCESSOR_NON_UNIT", where, f"{int(bad.sum())} of unit length not")
        if semantic == "TANGENT":
            w = values[:, 3]
            if not np.isin(w, (-1.0, 1.0)).all():
                self.fail("ACCESSOR_INVALID_SIGN", where, "w not +1 or -1")

    # -- meshes ---------------------------------------------------------------------------

    def meshes(self) -> None:
        used = set(self.doc.get("extensionsUsed", []))
        required = set(self.doc.get("extensionsRequired", []))
        for m, mesh in enumerate(self.doc.get("meshes", [])):
            for p, prim in enumerate(mesh["primitives"]):
                where = f"meshes[{m}].primitives[{p}]"
                draco = (prim.get("extensions") or {}).get(DRACO)
                decoded = self.draco(prim, draco, where, used, required) if draco else {}
                counts = set()
                for semantic, index in prim["attributes"].items():
                    acc = self.doc["accessors"][index]
                    counts.add(acc["count"])
                    stored = self.array(index, f"{where}.attributes.{semantic}")
                    values = decoded.get(semantic, stored)
                    if values is not None and len(values) != acc["count"]:
                        self.fail("ACCESSOR_COUNT_MISMATCH", f"{where}.{semantic}", "decoded")
                    self.attribute(semantic, index, values, f"{where}.attributes.{semantic}")
                if len(counts) > 1:
                    self.fail("MESH_PRIMITIVE_UNEQUAL_ACCESSOR_COUNT", where, str(counts))
                if "indices" in prim:
                    self.indices(prim, min(counts, default=0), decoded.get("indices"), where)
                self.material_uses(prim, where)

    def indices(self, prim: dict, vertices: int, decoded, where: str) -> None:
        acc = self.doc["accessors"][prim["indices"]]
        if acc["type"] != "SCALAR" or acc["componentType"] not in RESTART:
            self.fail("MESH_PRIMITIVE_INDICES_ACCESSOR_INVALID_FORMAT", where, acc["type"])
            return
        if "bufferView" in acc:
            target = self.doc["bufferViews"][acc["bufferView"]].get("target")
            if target != ELEMENT_ARRAY_BUFFER:
                self.fail("BUFFER_VIEW_TARGET_MISMATCH", where, f"indices' view target {target}")
        values = self.array(prim["indices"], f"{where}.indices") if decoded is None else decoded
        if prim.get("mode", 4) == 4 and acc["count"] % 3:
            self.fail("MESH_PRIMITIVE_INCOMPATIBLE_MODE", where, f"{acc['count']} indices")
        if values is None:
            return
        values = np.asarray(values).reshape(-1)
        if len(values) != acc["count"]:
            self.fail("ACCESSOR_COUNT_MISMATCH", f"{where}.indices", "decoded")
        if len(values) and values.max() >= vertices:
            self.fail("ACCESSOR_INDEX_OOB", where, f"index {values.max()} >= {vertices}")
        if (values == RESTART[acc["componentType"]]).any():
            self.fail("ACCESSOR_INDEX_PRIMITIVE_RESTART", where, "primitive restart value")
        for index in prim["attributes"].values():  # vertex attribute views: ARRAY_BUFFER
            a = self.doc["accessors"][index]
            if "bufferView" in a:
                view = self.doc["bufferViews"][a["bufferView"]]
                if view.get("target", ARRAY_BUFFER) != ARRAY_BUFFER:
                    self.fail("BUFFER_VIEW_TARGET_MISMATCH", where, "attribute view target")
                if (view.get("byteOffset", 0) + a.get("byteOffset", 0)) % 4:
                    self.fail("ACCESSOR_VERTEX_ATTRIBUTE_ALIGNMENT", where, "not 4-byte")

    def draco(self, prim, ext, where, used, required) -> dict:
        """The decoded attributes and indices of a Draco primitive, after its rules."""
        import DracoPy

        if DRACO not in used:
            self.fail("UNDECLARED_EXTENSION", where, DRACO)
        accessors = [self.doc["accessors"][i] for i in prim["attributes"].values()]
        if any("bufferView" not in a for a in accessors) and DRACO not in required:
            self.fail("KHR_DRACO_NOT_REQUIRED", where, "no fallback, not required")
        if set(ext.get("attributes", {})) - set(prim["attributes"]):
            self.fail("KHR_DRACO_ATTRIBUTE_MISSING", where, "not among the primitive's")
        views = self.doc.get("bufferViews", [])
        if not 0 <= ext.get("bufferView", -1) < len(views):
            self.fail("UNRESOLVED_REFERENCE", where, "Draco bufferView")
            return {}
        view = views[ext["bufferView"]]
        start = view.get("byteOffset", 0)
        mesh = DracoPy.decode(self.blob[start : start + view["byteLength"]])
        by_id = {a["unique_id"]: np.asarray(a["data"]) for a in mesh.attributes}
        out = {}
        for semantic, uid in ext["attributes"].items():
            if uid not in by_id:
                self.fail("KHR_DRACO_ATTRIBUTE_MISSING", where, f"{semantic} id {uid}")
                continue
            out[semantic] = by_id[uid].astype(np.float32)
        out["indices"] = np.asarray(mesh.faces).reshape(-1)
        return out

    # -- materials, textures, images ---------------------------------------------------------

    def material_uses(self, prim: dict, where: str) -> None:
        if "material" not in prim:
            return
        material = self.doc["materials"][prim["material"]]
        for name, info in _texture_infos(material):
            semantic = f"TEXCOORD_{info.get('texCoord', 0)}"
            if semantic not in prim["attributes"]:
                self.fail("MESH_PRIMITIVE_NO_TEXCOORD", where, f"{name} needs {semantic}")
            if name == "normalTexture" and "NORMAL" not in prim["attributes"]:
                self.fail("MESH_PRIMITIVE_NO_NORMAL", where, "normalTexture needs NORMAL")

    def textures(self) -> None:
        textures = self.doc.get("textures", [])
        images = self.doc.get("images", [])
        for m, material in enumerate(self.doc.get("materials", [])):
            for name, info in _texture_infos(material):
                if not 0 <= info.get("index", -1) < len(textures):
                    self.fail("UNRESOLVED_REFERENCE", f"materials[{m}].{name}", "index")
        for t, texture in enumerate(textures):
            if not 0 <= texture.get("source", -1) < len(images):
                self.fail("UNRESOLVED_REFERENCE", f"textures[{t}]", "source")
        for i, image in enumerate(images):
            where = f"images[{i}]"
            if "bufferView" not in image:
                continue
            mime = image.get("mimeType")
            view = self.doc["bufferViews"][image["bufferView"]]
            start = view.get("byteOffset", 0)
            head = self.blob[start : start + 8]
            if mime not in MIME or not head.startswith(MIME[mime]):
                self.fail("IMAGE_MIME_TYPE_INVALID", where, f"{mime} of bytes {head[:4]!r}")

    def nodes(self) -> None:
        meshes = len(self.doc.get("meshes", []))
        nodes = self.doc.get("nodes", [])
        seen = set()
        for k, node in enumerate(nodes):
            if "mesh" in node and not 0 <= node["mesh"] < meshes:
                self.fail("UNRESOLVED_REFERENCE", f"nodes[{k}]", "mesh")
            if "matrix" in node and (
                len(node["matrix"]) != 16 or not all(map(math.isfinite, node["matrix"]))
            ):
                self.fail("NODE_MATRIX_INVALID", f"nodes[{k}]", "matrix")
            for child in node.get("children", []):
                if child in seen or not 0 <= child < len(nodes):
                    self.fail("NODE_PARENT_OVERRIDE", f"nodes[{k}]", f"child {child}")
                seen.add(child)


def _texture_infos(material: dict):
    pbr = material.get("pbrMetallicRoughness", {})
    for name in ("baseColorTexture", "metallicRoughnessTexture"):
        if name in pbr:
            yield name, pbr[name]
    for name in ("normalTexture", "occlusionTexture", "emissiveTexture"):
        if name in material:
            yield name, material[name]


def problems(glb: bytes) -> list[str]:
    """Every broken rule of a GLB as `RULE: where: what`; [] for a valid file."""
    r = _Reader(glb)
    if not r.doc:
        return r.out
    if r.doc.get("asset", {}).get("version") != "2.0":
        r.fail("UNKNOWN_ASSET_MAJOR_VERSION", "asset", repr(r.doc.get("asset")))
    r.extensions()
    r.views()
    r.meshes()
    r.textures()
    r.nodes()
    return r.out


def rules(glb: bytes) -> set[str]:
    """The rule codes a GLB breaks."""
    return {p.split(":", 1)[0] for p in problems(glb)}

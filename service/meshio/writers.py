"""Answers as mesh files that carry what came in: objects, names, transforms, UVs, normals.

- PLY (`ply_bytes`): one vertex per file vertex, in the file's order, world space, written
  +z up (PLY's convention in Blender): x y z, nx ny nz, s t (when every file vertex has one
  UV), red green blue alpha (the colours, display sRGB as PLY colours are read), then the
  values (float): one property (`noise` by default), or `<name>_x`, `_y`, `_z` for a
  world-space vector, turned with the positions; the file's own polygons, untriangulated.
- GLB (`glb_bytes`): the scene's nodes with their names and transforms (a +z-up scene turns
  into glTF's +y up at its root nodes), one mesh per object over its split vertices with
  POSITION, NORMAL, TEXCOORD_0, COLOR_0 (the colours in *linear* RGB, as glTF defines
  vertex colours), and the file vertex's values as a custom attribute (glTF's leading
  underscore; `_NOISE` by default): SCALAR, or VEC3 for a world-space vector, given in
  the glTF scene's +y-up world (the root turn applied); point clouds as POINTS.
- Textured GLB (`textured_glb_bytes`): the same nodes, each object over its baked UVs,
  all sharing one material whose base colour is the baked texture; a normal bake adds the
  material's `normalTexture` and each mesh's TANGENT (the bake's own tangents, so that
  viewers read the map in the frame it was baked in: glTF requires viewers to use them).
  A `TexturedMaterial` makes it PBR (base colour, roughness / metallic / occlusion in one
  texture, KHR_texture_transform), and `draco` compresses every primitive (`draco.py`).

Every GLB: 4-byte aligned buffer views, POSITION bounds of the written float32 values,
unit normals and tangents (a degenerate one replaced), and 16-bit indices where a
primitive has at most 65,535 vertices (32-bit beyond).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pygltflib

from service.meshio.scene import Scene, rotation_between_up

FLOAT, UINT32, UINT16 = 5126, 5125, 5123
COMPONENT = {"<f4": FLOAT, "<u4": UINT32, "<u2": UINT16}
# the most vertices a primitive with 16-bit indices may have (its last index 65,534)
SHORT_VERTICES = 65535


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 decoding: display sRGB in [0, 1] to linear RGB."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


# -- PLY ---------------------------------------------------------------------------------


def _rgb(colors: np.ndarray) -> np.ndarray:
    """(V, 3) colours from grey (V,) or RGB (V, 3), clamped to [0, 1]."""
    c = np.clip(np.asarray(colors, dtype=np.float64), 0.0, 1.0)
    return np.repeat(c[:, None], 3, axis=1) if c.ndim == 1 else c


def ply_bytes(
    scene: Scene, values: np.ndarray, colors: np.ndarray, up: str = "+z", name: str = "noise"
):
    """(binary PLY bytes, changes made on the way out) for per-file-vertex `values`: (V,),
    or (V, 3) world-space vectors (properties name_x, name_y, name_z); colors : (V,) grey
    or (V, 3) RGB in [0, 1], display sRGB."""
    changes = []
    rot = rotation_between_up(scene.up, up)
    if not np.allclose(rot, np.eye(3)):
        changes.append(f"up {scene.up} written as {up}")
    points = scene.points @ rot.T
    normals = scene.point_normals()
    uvs = _point_uvs(scene)
    if uvs is None and any(o.uvs is not None for o in scene.objects):
        changes.append("uvs dropped (a file vertex has several; GLB keeps them)")
    rgb = np.round(_rgb(colors) * 255).astype(np.uint8)
    values = np.asarray(values)
    if values.ndim == 2:  # a vector per vertex: turned like the positions
        values = values @ rot.T
        columns = [f"{name}_{axis}" for axis in "xyz"]
    else:
        columns = [name]
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if uvs is not None:
        fields += [("s", "<f4"), ("t", "<f4")]
    fields += [(c, "u1") for c in ("red", "green", "blue", "alpha")]
    fields += [(c, "<f4") for c in columns]
    vert = np.empty(len(points), dtype=fields)
    vert["x"], vert["y"], vert["z"] = points.T
    if normals is not None:
        n = normals @ rot.T
        vert["nx"], vert["ny"], vert["nz"] = n.T
    if uvs is not None:
        vert["s"], vert["t"] = uvs.T
    vert["red"], vert["green"], vert["blue"] = rgb.T
    vert["alpha"] = 255
    if values.ndim == 2:
        for k, c in enumerate(columns):
            vert[c] = values[:, k]
    else:
        vert[name] = values
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment gabortex noise values per vertex",
        f"element vertex {len(points)}",
        *[f"property {'float' if t == '<f4' else 'uchar'} {name}" for name, t in fields],
    ]
    body = [vert.tobytes()]
    sizes = np.concatenate([o.polygon_sizes for o in scene.objects]).astype(np.int64)
    if len(sizes):
        corners = np.concatenate([o.vertex[o.polygon_corners] for o in scene.objects])
        count_type = "uchar" if sizes.max() <= 255 else "uint"
        header += [f"element face {len(sizes)}", f"property list {count_type} int vertex_indices"]
        body.append(_ply_faces(sizes, corners, 1 if count_type == "uchar" else 4))
    header.append("end_header")
    return ("\n".join(header) + "\n").encode() + b"".join(body), changes


def _ply_faces(sizes: np.ndarray, corners: np.ndarray, count_bytes: int) -> bytes:
    """Variable-length face records (count, int32 indices...) built as one byte array."""
    rec = count_bytes + 4 * sizes
    starts = np.concatenate([[0], np.cumsum(rec)[:-1]])
    buf = np.zeros(int(rec.sum()), dtype=np.uint8)
    count = sizes.astype("<u4" if count_bytes == 4 else "u1").view(np.uint8)
    count = count.reshape(-1, count_bytes)
    buf[starts[:, None] + np.arange(count_bytes)] = count
    first_corner = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    within = np.arange(len(corners)) - np.repeat(first_corner, sizes)
    pos = np.repeat(starts + count_bytes, sizes) + 4 * within
    idx = np.ascontiguousarray(corners, dtype="<i4").view(np.uint8).reshape(-1, 4)
    buf[pos[:, None] + np.arange(4)] = idx
    return buf.tobytes()


def _point_uvs(scene: Scene) -> np.ndarray | None:
    """(V, 2) one UV per file vertex, or None when some file vertex has none or several."""
    if not all(o.uvs is not None for o in scene.objects if len(o.triangles)):
        return None
    uv = np.full((len(scene.points), 2), np.nan)
    for o in scene.objects:
        if o.uvs is None:
            continue
        prev = uv[o.vertex]
        clash = ~np.isnan(prev[:, 0]) & np.any(prev != o.uvs, axis=1)
        if clash.any():
            return None
        uv[o.vertex] = o.uvs
        # several split vertices of one object on one file vertex with different UVs
        order = np.argsort(o.vertex, kind="stable")
        v_sorted, uv_sorted = o.vertex[order], o.uvs[order]
        same = v_sorted[1:] == v_sorted[:-1]
        if np.any(same & np.any(uv_sorted[1:] != uv_sorted[:-1], axis=1)):
            return None
    if np.isnan(uv).any():
        return None
    return uv


# -- GLB ---------------------------------------------------------------------------------


class _Builder:
    """A glTF document being written into one binary buffer (4-byte aligned views)."""

    def __init__(self):
        self.gltf = pygltflib.GLTF2(asset=pygltflib.Asset(generator="gabortex", version="2.0"))
        self.blob = bytearray()
        self.used: set[str] = set()  # extensionsUsed
        self.required: set[str] = set()  # extensionsRequired

    def view(self, data: bytes, target=None) -> int:
        """A buffer view of `data` at the next 4-byte boundary (glTF's alignment for every
        component type; the BIN chunk's padding is zeros)."""
        while len(self.blob) % 4:
            self.blob.append(0)
        self.gltf.bufferViews.append(
            pygltflib.BufferView(
                buffer=0, byteOffset=len(self.blob), byteLength=len(data), target=target
            )
        )
        self.blob += data
        return len(self.gltf.bufferViews) - 1

    def accessor(self, arr: np.ndarray, kind: str, target=None, bounds=False) -> int:
        """A float32 or uint32 accessor of `arr` (its dtype's kind), min and max of the
        written values with `bounds` (glTF requires them for POSITION)."""
        arr = np.ascontiguousarray(arr)
        dtype = "<u4" if arr.dtype.kind in "iu" else "<f4"
        return self._accessor(arr.astype(dtype), kind, target, bounds)

    def indices(self, triangles: np.ndarray, vertex_count: int) -> int:
        """The triangles' index accessor: 16-bit while every index stays below 65,535
        (glTF's primitive restart value for 16-bit indices), else 32-bit."""
        dtype = "<u2" if vertex_count <= SHORT_VERTICES else "<u4"
        flat = np.ascontiguousarray(np.asarray(triangles).reshape(-1).astype(dtype))
        return self._accessor(flat, "SCALAR", pygltflib.ELEMENT_ARRAY_BUFFER, False)

    def _accessor(self, arr: np.ndarray, kind: str, target, bounds: bool) -> int:
        view = self.view(arr.tobytes(), target)
        acc = pygltflib.Accessor(
            bufferView=view, componentType=COMPONENT[arr.dtype.str], count=len(arr), type=kind
        )
        if bounds and len(arr):
            flat = arr.reshape(len(arr), -1)
            acc.min = flat.min(axis=0).astype(float).tolist()
            acc.max = flat.max(axis=0).astype(float).tolist()
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def nodes(self, scene: Scene, mesh_of_object: dict[int, int]) -> None:
        """The scene's hierarchy, root transforms turned from the scene's up to +y."""
        rot = np.eye(4)
        rot[:3, :3] = rotation_between_up(scene.up, "+y")
        roots = set(scene.roots)
        for k, node in enumerate(scene.nodes):
            m = rot @ node.matrix if k in roots else node.matrix
            out = pygltflib.Node(name=node.name, children=list(node.children) or None)
            if not np.allclose(m, np.eye(4)):
                out.matrix = m.T.reshape(-1).tolist()  # column-major
            if node.obj is not None and node.obj in mesh_of_object:
                out.mesh = mesh_of_object[node.obj]
            self.gltf.nodes.append(out)
        self.gltf.scenes = [pygltflib.Scene(nodes=list(scene.roots))]
        self.gltf.scene = 0

    def note_changes(self, changes) -> None:
        """The whole list of what reading and writing changed, in the asset's extras
        (`{"gabortex": {"mesh_changes": [...]}}`): the X-Gabortex-Mesh-Changes header is
        bounded, this list is not."""
        if changes:
            self.gltf.asset.extras = {"gabortex": {"mesh_changes": list(changes)}}

    def glb(self) -> bytes:
        self.gltf.extensionsUsed = sorted(self.used)
        self.gltf.extensionsRequired = sorted(self.required)
        self.gltf.buffers = [pygltflib.Buffer(byteLength=len(self.blob))]
        self.gltf.set_binary_blob(bytes(self.blob))
        return b"".join(self.gltf.save_to_bytes())


def object_normals(scene: Scene, obj) -> np.ndarray:
    """(S, 3) unit object-space normals: the file's, else the scene's smooth world normals
    taken back through the transpose of the object's linear part."""
    if obj.normals is not None:
        n = obj.normals
    else:
        n = scene.split_normals(obj) @ obj.world_from_object[:3, :3]
    return unit_rows(n, (0.0, 0.0, 1.0))


def unit_rows(v: np.ndarray, fallback) -> np.ndarray:
    """Rows of `v` scaled to unit length; a zero or non-finite row becomes `fallback`
    (glTF requires unit normals and tangents, even on degenerate faces)."""
    v = np.asarray(v, dtype=np.float64)
    length = np.linalg.norm(v, axis=1, keepdims=True)
    good = np.isfinite(length) & (length > 0)
    out = np.where(good, v / np.where(good, length, 1.0), np.asarray(fallback, dtype=np.float64))
    return out


def object_tangents(obj, tangents: np.ndarray) -> np.ndarray:
    """(S', 4) float32 glTF tangents in object space from a bake's world ones (T, w).

    T is a surface direction, dP/du: it goes back through the inverse of the object's
    linear part (and stays orthogonal to the normal, which goes through its transpose);
    w is kept, so that B = w (N x T) in any space points where it did in the bake's world.
    """
    t = np.asarray(tangents, dtype=np.float64)
    a = obj.world_from_object[:3, :3]
    xyz = t[:, :3] if np.array_equal(a, np.eye(3)) else np.linalg.solve(a, t[:, :3].T).T
    xyz = unit_rows(xyz, (1.0, 0.0, 0.0))
    return np.column_stack([xyz, np.where(t[:, 3] < 0, -1.0, 1.0)]).astype(np.float32)


def glb_bytes(scene: Scene, values: np.ndarray, colors: np.ndarray, name: str = "_NOISE"):
    """(GLB bytes, changes made on the way out) for per-file-vertex `values`: (V,), or
    (V, 3) world-space vectors (a VEC3 attribute in the glTF scene's +y-up world);
    colors : (V,) grey or (V, 3) RGB in [0, 1], display sRGB; name : the attribute, with
    glTF's leading underscore for application-specific semantics."""
    if not name.startswith("_"):
        raise ValueError(f"name: custom glTF attributes start with '_', got {name!r}")
    b = _Builder()
    changes = []
    if scene.up != "+y":
        changes.append(f"up {scene.up} written as +y")
    linear = srgb_to_linear(_rgb(colors))
    values = np.asarray(values)
    if values.ndim == 2:  # world vectors: into the glTF world, as the root nodes turn
        values = values @ rotation_between_up(scene.up, "+y").T
    mesh_of_object = {}
    for k, obj in enumerate(scene.objects):
        v = values[obj.vertex].astype(np.float32)
        c = linear[obj.vertex]
        attrs = pygltflib.Attributes(
            POSITION=b.accessor(obj.positions, "VEC3", pygltflib.ARRAY_BUFFER, bounds=True),
            COLOR_0=b.accessor(
                np.column_stack([c, np.ones(len(c))]), "VEC4", pygltflib.ARRAY_BUFFER
            ),
        )
        kind = "VEC3" if v.ndim == 2 else "SCALAR"
        setattr(attrs, name, b.accessor(v, kind, pygltflib.ARRAY_BUFFER))
        if len(obj.triangles):
            attrs.NORMAL = b.accessor(object_normals(scene, obj), "VEC3", pygltflib.ARRAY_BUFFER)
            if obj.uvs is not None:
                attrs.TEXCOORD_0 = b.accessor(_gltf_uv(obj.uvs), "VEC2", pygltflib.ARRAY_BUFFER)
            prim = pygltflib.Primitive(
                attributes=attrs,
                indices=b.indices(obj.triangles, len(obj.positions)),
                mode=pygltflib.TRIANGLES,
            )
        else:
            prim = pygltflib.Primitive(attributes=attrs, mode=pygltflib.POINTS)
        b.gltf.meshes.append(pygltflib.Mesh(name=obj.name, primitives=[prim]))
        mesh_of_object[k] = len(b.gltf.meshes) - 1
    b.nodes(scene, mesh_of_object)
    b.note_changes([*scene.changes, *(c for c in changes if c not in scene.changes)])
    return b.glb(), changes


def _gltf_uv(uvs: np.ndarray) -> np.ndarray:
    """OpenGL-style (v up) to glTF's (v down from the image's top)."""
    return np.column_stack([uvs[:, 0], 1.0 - uvs[:, 1]])


@dataclass
class TexturedMaterial:
    """The one material of a textured GLB: each channel a PNG over TEXCOORD_0, or a
    constant factor. glTF's conventions: the base colour PNG holds sRGB, its factor is
    linear RGBA; `orm` is linear data, R occlusion, G roughness, B metallic (glTF's
    metallicRoughnessTexture reads G and B, its occlusionTexture R, so one image serves
    both); a channel taken from the texture has factor 1, a constant one is its factor.
    `texture_transform` ({offset, rotation, scale}, glTF's UV space) goes on every
    texture as KHR_texture_transform."""

    base_color: bytes | None = None
    base_color_name: str = "noise"  # the image's name: the grey noise, or a colour ramp's
    base_color_factor: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    orm: bytes | None = None
    metallic_roughness_texture: bool = False
    occlusion_texture: bool = False
    roughness_factor: float = 0.8
    metallic_factor: float = 0.0
    normal: bytes | None = None
    texture_transform: dict | None = None
    name: str = "noise"


TEXTURE_TRANSFORM = "KHR_texture_transform"


def _material(b: _Builder, m: TexturedMaterial) -> None:
    """The material, its images (one buffer view each, PNG) and textures, into `b`."""
    used = set()

    def texture(data: bytes, name: str) -> int:
        view = b.view(data)
        b.gltf.images.append(pygltflib.Image(bufferView=view, mimeType="image/png", name=name))
        b.gltf.textures.append(pygltflib.Texture(source=len(b.gltf.images) - 1, sampler=0))
        return len(b.gltf.textures) - 1

    def info(cls, index: int, **extra):
        out = cls(index=index, texCoord=0, **extra)
        if m.texture_transform is not None:
            out.extensions = {TEXTURE_TRANSFORM: dict(m.texture_transform)}
            used.add(TEXTURE_TRANSFORM)
        return out

    pbr = pygltflib.PbrMetallicRoughness(
        baseColorFactor=[float(c) for c in m.base_color_factor],
        metallicFactor=float(m.metallic_factor),
        roughnessFactor=float(m.roughness_factor),
    )
    material = pygltflib.Material(name=m.name, pbrMetallicRoughness=pbr)
    if m.base_color is not None:
        pbr.baseColorTexture = info(pygltflib.TextureInfo, texture(m.base_color, m.base_color_name))
    if m.orm is not None:
        orm = texture(m.orm, "occlusion_roughness_metallic")
        if m.metallic_roughness_texture:
            pbr.metallicRoughnessTexture = info(pygltflib.TextureInfo, orm)
        if m.occlusion_texture:
            material.occlusionTexture = info(pygltflib.OcclusionTextureInfo, orm, strength=1.0)
    if m.normal is not None:
        material.normalTexture = info(
            pygltflib.NormalMaterialTexture, texture(m.normal, "normal"), scale=1.0
        )
    if b.gltf.textures:
        b.gltf.samplers = [pygltflib.Sampler(magFilter=9729, minFilter=9987)]
    b.gltf.materials = [material]
    b.used |= used


def _triangles(b: _Builder, positions, triangles, normals, uvs, tangents, draco: bool):
    """One textured triangle primitive's attributes and indices, plain or Draco."""
    uv = _gltf_uv(uvs).astype(np.float32)
    if not draco:
        attrs = pygltflib.Attributes(
            POSITION=b.accessor(positions, "VEC3", pygltflib.ARRAY_BUFFER, bounds=True),
            NORMAL=b.accessor(normals, "VEC3", pygltflib.ARRAY_BUFFER),
            TEXCOORD_0=b.accessor(uv, "VEC2", pygltflib.ARRAY_BUFFER),
        )
        if tangents is not None:
            attrs.TANGENT = b.accessor(tangents, "VEC4", pygltflib.ARRAY_BUFFER)
        return attrs, b.indices(triangles, len(positions)), None
    from service.meshio import draco as dr

    c = dr.compress(positions, triangles, normals, uv, tangents)
    kinds = {"POSITION": "VEC3", "NORMAL": "VEC3", "TEXCOORD_0": "VEC2", "TANGENT": "VEC4"}
    attrs = pygltflib.Attributes()
    for name in c.ids:
        acc = pygltflib.Accessor(componentType=FLOAT, count=c.vertex_count, type=kinds[name])
        if name == "POSITION":
            acc.min, acc.max = c.position_min, c.position_max
        b.gltf.accessors.append(acc)
        setattr(attrs, name, len(b.gltf.accessors) - 1)
    short = c.vertex_count <= SHORT_VERTICES
    b.gltf.accessors.append(
        pygltflib.Accessor(
            componentType=UINT16 if short else UINT32, count=c.index_count, type="SCALAR"
        )
    )
    extension = {dr.EXTENSION: {"bufferView": b.view(c.data), "attributes": c.ids}}
    b.used.add(dr.EXTENSION)
    b.required.add(dr.EXTENSION)
    return attrs, len(b.gltf.accessors) - 1, extension


def textured_glb_bytes(
    scene: Scene,
    parts: dict,
    png: bytes | None = None,
    normal_png: bytes | None = None,
    *,
    material: TexturedMaterial | None = None,
    draco: bool = False,
    changes=(),
) -> bytes:
    """A GLB of the scene's objects wearing one baked material.

    parts : {object index: (positions (S', 3) object space, triangles (T, 3), uvs (S', 2)
    OpenGL-style, normals (S', 3) object space[, tangents (S', 4) object space])};
    material : its channels; without it, the base colour `png` and the normal map
    `normal_png` (or None) over roughness 0.8, metallic 0. draco : every primitive
    Draco-compressed (KHR_draco_mesh_compression, required: no uncompressed fallback).
    changes : what the bake changed beside the reading (`_Builder.note_changes`).
    Objects not in `parts` (point clouds) are left out; their nodes stay.
    """
    b = _Builder()
    if material is None:
        material = TexturedMaterial(base_color=png, normal=normal_png)
    _material(b, material)
    mesh_of_object = {}
    for k, (positions, triangles, uvs, normals, *tangents) in parts.items():
        attrs, indices, extension = _triangles(
            b, positions, triangles, normals, uvs, tangents[0] if tangents else None, draco
        )
        prim = pygltflib.Primitive(
            attributes=attrs, indices=indices, material=0, mode=pygltflib.TRIANGLES
        )
        if extension is not None:
            prim.extensions = extension
        b.gltf.meshes.append(pygltflib.Mesh(name=scene.objects[k].name, primitives=[prim]))
        mesh_of_object[k] = len(b.gltf.meshes) - 1
    b.nodes(scene, mesh_of_object)
    b.note_changes([*scene.changes, *(c for c in changes if c not in scene.changes)])
    return b.glb()

"""Blender's side of the core: meshes read into arrays, results written into Blender data.

Everything here runs on the main thread. Reading (`vertex_mesh`, `corner_mesh`,
`world_mesh`) happens before a task starts, so the thread never touches Blender data;
writing (`set_vertex_values`, `set_uv_map`, `store_image`, `store_tiles`, `wire_bake`)
happens in the task's `apply`, all of one result at once.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile

import bpy
import numpy as np

from . import core
from .core import MeshArrays

UV_MAP = "gabortex"  # the UV map of the service's unwrap, on objects baked without one
NOISE_NODE = "gabortex noise"
NORMAL_NODE = "gabortex normal"
NORMAL_MAP_NODE = "gabortex normal map"


def _read(collection, attr: str, width: int, dtype=np.float32) -> np.ndarray:
    out = np.empty(len(collection) * width, dtype=dtype)
    collection.foreach_get(attr, out)
    return out.reshape(-1, width) if width > 1 else out


def vertex_mesh(obj) -> MeshArrays:
    """The object's mesh with Blender's vertices in their order (its vertex normals),
    triangulated by Blender's own loop triangles."""
    me = obj.data
    me.calc_loop_triangles()
    corners = _read(me.loop_triangles, "vertices", 3, np.int32)
    return MeshArrays(
        obj.name,
        _read(me.vertices, "co", 3),
        _read(me.vertex_normals, "vector", 3),
        corners.astype(np.uint32),
    )


def _corners(obj) -> MeshArrays:
    me = obj.data
    me.calc_loop_triangles()
    positions = _read(me.vertices, "co", 3)
    loop_vertex = _read(me.loops, "vertex_index", 1, np.int32)
    return MeshArrays(
        obj.name,
        positions[loop_vertex],
        _read(me.corner_normals, "vector", 3),
        _read(me.loop_triangles, "loops", 3, np.int32).astype(np.uint32),
    )


def corner_mesh(obj) -> MeshArrays:
    """The object's mesh split at its face corners (loops), each with its UV of the
    active UV map and its corner normal: what a bake needs where UVs meet at seams."""
    if not obj.data.uv_layers:
        raise ValueError(f"{obj.name}: no UV map (add one, e.g. UV > Smart UV Project)")
    mesh = _corners(obj)
    mesh.uvs = _read(obj.data.uv_layers.active.data, "uv", 2)
    return mesh


def world_mesh(objs) -> MeshArrays:
    """The objects' meshes as one, in world space (what a camera sees), split at their
    corners so that flat and smooth shading keep Blender's normals."""
    parts = [_corners(o) for o in objs]
    positions, normals, triangles, base = [], [], [], 0
    for obj, part in zip(objs, parts, strict=True):
        m = np.array(obj.matrix_world, dtype=np.float64)
        positions.append(part.positions @ m[:3, :3].T + m[:3, 3])
        n = part.normals @ np.linalg.inv(m[:3, :3])
        normals.append(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12))
        triangles.append(part.triangles + base)
        base += len(part.positions)
    return MeshArrays(
        "scene",
        np.concatenate(positions).astype(np.float32),
        np.concatenate(normals).astype(np.float32),
        np.concatenate(triangles),
    )


def matrix_of(obj) -> np.ndarray:
    return np.array(obj.matrix_world, dtype=np.float64)


# -- results ----------------------------------------------------------------------------------


def set_vertex_values(obj, name: str, values: np.ndarray, colors: np.ndarray) -> None:
    """`values` as the float (or vector) attribute `name` and `colors` as the colour
    attribute `name`_color, both on Blender's vertices in their order."""
    me = obj.data
    vector = values.ndim == 2
    kind = "FLOAT_VECTOR" if vector else "FLOAT"
    for attr_name, attr_kind in ((name, kind), (name + "_color", "FLOAT_COLOR")):
        old = me.attributes.get(attr_name)
        if old is not None:
            me.attributes.remove(old)
        me.attributes.new(attr_name, attr_kind, "POINT")
    flat = np.zeros((len(values), 3), np.float32) if vector else None
    if vector:
        flat[:, : values.shape[1]] = values
    me.attributes[name].data.foreach_set(
        "vector" if vector else "value", (flat if vector else values).astype(np.float32).ravel()
    )
    me.color_attributes[name + "_color"].data.foreach_set("color", colors.ravel())
    me.color_attributes.active_color = me.color_attributes[name + "_color"]
    me.update()


def loop_triangle_loops(obj) -> np.ndarray:
    """(T, 3) the loops of Blender's loop triangles, in order (what `vertex_mesh` and
    `corner_mesh` upload as triangles)."""
    me = obj.data
    me.calc_loop_triangles()
    return _read(me.loop_triangles, "loops", 3, np.int32)


def set_uv_map(obj, name: str, corner_uvs: np.ndarray) -> None:
    """The UV map `name` from one UV per loop-triangle corner (`core.loop_uvs`: a loop
    two triangles share keeps the first one's), made the active and the active render
    UV map, so that Image Texture nodes without a vector input and the Normal Map node
    read it. Raises ValueError when the mesh no longer has as many triangles."""
    me = obj.data
    loops = loop_triangle_loops(obj)
    if len(loops) != len(corner_uvs):
        raise ValueError(
            f"{obj.name}: {len(loops)} triangles now, {len(corner_uvs)} in the unwrapped answer"
            " (the mesh changed while it baked; bake again)"
        )
    layer = me.uv_layers.get(name) or me.uv_layers.new(name=name)
    if layer is None:
        raise ValueError(f"{obj.name}: no room for another UV map")
    layer.data.foreach_set("uv", core.loop_uvs(loops, corner_uvs, len(me.loops)).ravel())
    me.uv_layers.active = layer
    layer.active_render = True
    me.update()


def _images_folder() -> str | None:
    """//gabortex/ beside the saved .blend (made if missing), None when unsaved."""
    if not bpy.data.filepath:
        return None
    folder = os.path.join(os.path.dirname(bpy.data.filepath), "gabortex")
    os.makedirs(folder, exist_ok=True)
    return folder


def _replacing(name: str, image: bpy.types.Image) -> bpy.types.Image:
    """`image` named `name`, in the place of an image of that name (its users remapped),
    so that baking again updates the material in place."""
    old = bpy.data.images.get(name)
    if old is not None and old != image:
        old.user_remap(image)
        bpy.data.images.remove(old)
    image.name = name
    return image


def store_image(name: str, data: bytes, ext: str, pack: bool, data_color: bool) -> bpy.types.Image:
    """An image from a file's bytes, packed into the .blend or saved beside it (in
    //gabortex/; packed when the .blend has not been saved yet). An image of that name is
    replaced."""
    folder = None if pack else _images_folder()
    if folder is not None:
        path = os.path.join(folder, bpy.path.clean_name(name) + ext)
    else:
        handle, path = tempfile.mkstemp(suffix=ext)
        os.close(handle)
    with open(path, "wb") as f:
        f.write(data)
    image = bpy.data.images.load(path, check_existing=False)
    if data_color:
        image.colorspace_settings.name = "Non-Color"
    if folder is not None:
        image.filepath = bpy.path.relpath(path)
    else:
        image.pack()
        image.filepath = ""
        os.remove(path)
    return _replacing(name, image)


def store_tiles(name: str, tiles: dict[int, bytes], pack: bool, data_color: bool):
    """A tiled (UDIM) image from one PNG's bytes per tile number, as `store_image` stores
    one: the files `<clean name>.<UDIM>.png`, Blender's tile naming, either beside the .blend
    in //gabortex/ (earlier tiles of that name removed first, so that a tile the UVs left
    is not read back) or in a temporary folder and packed tile by tile. Blender finds the
    tiles itself from the first one's name once the image's source is TILED."""
    folder = None if pack else _images_folder()
    stem = bpy.path.clean_name(name)
    scratch = tempfile.mkdtemp(prefix="gabortex-udim-") if folder is None else None
    where = folder if folder is not None else scratch
    try:
        if folder is not None:
            pattern = re.compile(re.escape(stem) + r"\.\d{4}\.png")
            for old in os.listdir(folder):
                if pattern.fullmatch(old):
                    os.remove(os.path.join(folder, old))
        paths = {}
        for number, data in sorted(tiles.items()):
            paths[number] = os.path.join(where, f"{stem}.{number}.png")
            with open(paths[number], "wb") as f:
                f.write(data)
        image = bpy.data.images.load(paths[min(paths)], check_existing=False)
        image.source = "TILED"
        if data_color:
            image.colorspace_settings.name = "Non-Color"
        if folder is not None:
            image.filepath = bpy.path.relpath(os.path.join(folder, f"{stem}.<UDIM>.png"))
        else:
            image.pack()
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    return _replacing(name, image)


def wire_bake(obj, noise: bpy.types.Image, normal: bpy.types.Image | None) -> None:
    """The baked texture into the object's material: Image Texture -> Principled BSDF's
    base colour, and the normal map through a Normal Map node (tangent space, the UV map
    the bake used) into its normal. A material is made when the object has none."""
    mat = obj.active_material
    if mat is None:
        mat = bpy.data.materials.new(f"gabortex {obj.name}")
        obj.data.materials.append(mat)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = next((n for n in nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is None:
        bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    tex = nodes.get(NOISE_NODE) or nodes.new("ShaderNodeTexImage")
    tex.name = tex.label = NOISE_NODE
    tex.image = noise
    tex.location = bsdf.location.x - 400, bsdf.location.y
    links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    if normal is None:
        return
    ntex = nodes.get(NORMAL_NODE) or nodes.new("ShaderNodeTexImage")
    ntex.name = ntex.label = NORMAL_NODE
    ntex.image = normal
    ntex.location = bsdf.location.x - 600, bsdf.location.y - 320
    nmap = nodes.get(NORMAL_MAP_NODE) or nodes.new("ShaderNodeNormalMap")
    nmap.name = nmap.label = NORMAL_MAP_NODE
    nmap.space = "TANGENT"
    nmap.uv_map = obj.data.uv_layers.active.name
    nmap.location = bsdf.location.x - 250, bsdf.location.y - 320
    links.new(ntex.outputs["Color"], nmap.inputs["Color"])
    links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])


def active_camera(scene):
    """The scene's camera object, its vertical angle and the preview's size."""
    cam = scene.camera
    if cam is None:
        raise ValueError("the scene has no active camera")
    r = scene.render
    scale = r.resolution_percentage / 100.0
    width, height = max(1, int(r.resolution_x * scale)), max(1, int(r.resolution_y * scale))
    return cam, width, height

"""The extension inside Blender (bpy 4.5, background mode) against a live service.

Each operator runs as an artist would run it, on Suzanne and on a two-object scene, and
its result is checked against the service answering the same question by another road:
attributes against `/v1/noise/points` at Blender's vertex positions and `/v1/noise/mesh`
of Blender's own PLY export; baked images against the service's PNG bake of the same
GLB; the preview against a render from a camera worked out here with mathutils.
"""

from __future__ import annotations

import io
import json
import os
import sys
import time
import urllib.parse

import httpx
import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="Blender's bpy is not installed (make test-blender)")
from extension_env import API_KEY, ZIP  # noqa: E402
from gabortex_client import Client  # noqa: E402
from mathutils import Vector  # noqa: E402
from PIL import Image  # noqa: E402

NOISE = {"frequency": 3.0, "seed": 5}


@pytest.fixture
def ext(extension, server):
    """The extension with a fresh scene, its preset loaded from the service and set to
    `NOISE` (the other fields at the schema's defaults)."""
    bpy.ops.wm.read_homefile(use_empty=True)  # the preferences (and the extension) stay
    prefs = bpy.context.preferences.addons[extension.__name__].preferences
    prefs.url, prefs.api_key = server.url, API_KEY
    assert bpy.ops.gabortex.test_connection() == {"FINISHED"}
    preset = bpy.context.scene.gabortex
    preset.noise_frequency, preset.noise_seed = NOISE["frequency"], NOISE["seed"]
    return extension


@pytest.fixture
def gt(server):
    with Client(server.url, api_key=API_KEY) as c:
        yield c


def suzanne():
    bpy.ops.mesh.primitive_monkey_add(location=(0.3, -0.2, 0.1), rotation=(0.4, 0.1, 0.7))
    return [bpy.context.active_object]


def two_objects():
    bpy.ops.mesh.primitive_cube_add(size=1.2, location=(1.5, 0.0, 0.2), rotation=(0.3, 0.2, 0.1))
    cube = bpy.context.active_object
    cube.scale = (1.0, 0.7, 1.3)
    bpy.ops.mesh.primitive_uv_sphere_add(segments=24, ring_count=12, location=(-1.0, 0.5, 0.0))
    sphere = bpy.context.active_object
    for o in (cube, sphere):
        o.select_set(True)
    bpy.context.view_layer.update()
    return [cube, sphere]


SCENES = {"suzanne": suzanne, "two_objects": two_objects}


def select(objs):
    bpy.ops.object.select_all(action="DESELECT")
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objs[0]


def run(ext, op):
    """Run an operator as a script does and finish its task on this (main) thread."""
    before = ext.runner.TASKS[-1] if ext.runner.TASKS else None
    assert op() == {"FINISHED"}
    assert ext.runner.TASKS[-1] is not before
    return ext.runner.TASKS[-1].drive(timeout=300)


def positions(obj, world=False):
    co = np.array([tuple(v.co) for v in obj.data.vertices])
    if not world:
        return co
    return np.array([tuple(obj.matrix_world @ Vector(p)) for p in co])


def pixels(image):
    """An 8-bit image's RGB bytes as rows from the top (Blender stores them from the
    bottom, as floats byte / 255)."""
    w, h = image.size
    px = np.empty(w * h * 4, np.float32)
    image.pixels.foreach_get(px)
    return np.rint(px.reshape(h, w, 4)[::-1, :, :3] * 255).astype(np.uint8)


def png_rgb(data):
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), np.uint8)


# -- installation and preferences -------------------------------------------------------


def test_installed_from_the_zip_with_its_wheels(extension):
    import zipfile

    with zipfile.ZipFile(ZIP) as z:
        listed = [w.removeprefix("./") for w in _manifest(z)["wheels"]]
        assert sorted(listed) == sorted(n for n in z.namelist() if n.startswith("wheels/"))
    site = bpy.utils.user_resource("EXTENSIONS", path=".local")
    installed = {name for _, dirs, _ in os.walk(site) for name in dirs}
    for wheel in listed:  # each wheel unpacked where Blender puts them
        name, version = os.path.basename(wheel).split("-")[:2]
        assert f"{name}-{version}.dist-info" in installed, wheel
    assert "bl_ext.user_default.gabortex" in bpy.context.preferences.addons


def _manifest(z):
    import tomllib

    return tomllib.loads(z.read("blender_manifest.toml").decode())


def test_test_connection_shows_info_and_makes_the_preset_from_the_schema(ext, server):
    info = httpx.get(server.url + "/v1/info", headers={"authorization": f"Bearer {API_KEY}"}).json()
    lines = ext.props.SCHEMA["info_lines"]
    assert info["version"] in lines[0] and ", ".join(info["devices"]) in lines[0]
    assert f"max_impulses {info['limits']['max_impulses']}" in lines[1]
    schema = httpx.get(server.url + "/openapi.json").json()["components"]["schemas"]
    fields = schema["NoiseParams"]["properties"]
    preset = bpy.context.scene.gabortex
    rna = type(preset).bl_rna.properties
    assert rna["noise_bandwidth"].default == fields["bandwidth"]["default"]
    assert rna["noise_bandwidth"].hard_max == fields["bandwidth"]["maximum"]
    assert rna["noise_impulses"].hard_max == min(
        fields["impulses"]["maximum"], info["limits"]["max_impulses"]
    )
    types = [item.identifier for item in rna["noise_type"].enum_items]
    assert types == [t for t in fields["type"]["enum"] if t in info["noise_types"]]
    prefs_rna = bpy.context.preferences.addons[ext.__name__].preferences.bl_rna
    assert prefs_rna.properties["api_key"].subtype == "PASSWORD"


def test_the_api_key_stays_out_of_the_blend(ext, tmp_path):
    suzanne()
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=False)
    data = path.read_bytes()
    assert str(bpy.context.scene.gabortex.noise_seed).encode() and b"gabortex" in data
    assert API_KEY.encode() not in data


def test_a_wrong_api_key_shows_the_401_detail(ext, server):
    wrong = "not-" + API_KEY
    answer = httpx.get(server.url + "/v1/info", headers={"authorization": f"Bearer {wrong}"})
    assert answer.status_code == 401
    detail = answer.json()["detail"]
    prefs = bpy.context.preferences.addons[ext.__name__].preferences
    prefs.api_key = wrong
    with pytest.raises(RuntimeError, match=detail):
        bpy.ops.gabortex.test_connection()
    objs = suzanne()
    task = run(ext, bpy.ops.gabortex.vertex_values)
    assert task.state == "failed" and "401" in task.error and detail in task.error
    assert "gabortex_value" not in objs[0].data.attributes


def test_a_refused_field_is_named(ext):
    objs = suzanne()
    bpy.context.scene.gabortex.noise_frequency = 0.0  # the schema's exclusive minimum
    task = run(ext, bpy.ops.gabortex.vertex_values)
    assert task.state == "failed" and "422" in task.error and "noise.frequency" in task.error
    assert "gabortex_value" not in objs[0].data.attributes


# -- vertex values ------------------------------------------------------------------------


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("output", ["value", "phase", "gradient"])
def test_vertex_values_are_the_services_in_blenders_vertex_order(ext, gt, scene, output):
    objs = SCENES[scene]()
    select(objs)
    preset = bpy.context.scene.gabortex
    preset.mode, preset.output = "solid", output
    task = run(ext, bpy.ops.gabortex.vertex_values)
    assert task.state == "done", task.message
    for obj in objs:
        attr = obj.data.attributes[f"gabortex_{output}"]
        k = 3 if output == "gradient" else 1
        got = np.empty(len(obj.data.vertices) * (3 if k == 3 else 1), np.float32)
        attr.data.foreach_get("vector" if k == 3 else "value", got)
        got = got.reshape(-1, 3) if k == 3 else got
        want = gt.points(positions(obj), NOISE, mode="solid", output=output)
        np.testing.assert_array_equal(got, want)
        assert len(np.unique(got)) > len(got) // 2  # values, not a constant
        colors = np.empty(len(obj.data.vertices) * 4, np.float32)
        obj.data.color_attributes[f"gabortex_{output}_color"].data.foreach_get("color", colors)
        assert colors.reshape(-1, 4)[:, :3].min() >= 0 and colors.reshape(-1, 4)[:, :3].max() <= 1
        if output == "value":  # and the same as the mesh endpoint on Blender's own export
            bpy.ops.object.select_all(action="DESELECT")
            obj.select_set(True)
            path = os.path.join(bpy.app.tempdir or "/tmp", f"{obj.name}.ply")
            bpy.ops.wm.ply_export(
                filepath=path, export_selected_objects=True, apply_modifiers=False,
                export_normals=False, export_uv=False, export_colors="NONE",
                export_triangulated_mesh=False, global_scale=1.0,
            )  # fmt: skip
            with open(path, "rb") as f:
                mesh_values = gt.vertices(f.read(), NOISE, mode="solid", mesh_format="ply")
            world = positions(obj, world=True)
            # Blender's exporter writes world space (its float32 rounding, not mathutils'):
            # the world-space values, vertex for vertex
            np.testing.assert_allclose(
                gt.points(world, NOISE, mode="solid"), mesh_values, rtol=0, atol=1e-4
            )
            select(objs)


def test_world_space_noise_follows_the_objects_transform(ext, gt):
    objs = two_objects()
    select(objs)
    preset = bpy.context.scene.gabortex
    preset.mode, preset.output, preset.space = "solid", "value", "WORLD"
    task = run(ext, bpy.ops.gabortex.vertex_values)
    assert task.state == "done", task.message
    for obj in objs:
        got = np.empty(len(obj.data.vertices), np.float32)
        obj.data.attributes["gabortex_value"].data.foreach_get("value", got)
        want = gt.points(positions(obj, world=True), NOISE, mode="solid")
        np.testing.assert_allclose(got, want, rtol=0, atol=2e-4)
        local = gt.points(positions(obj), NOISE, mode="solid")
        assert np.abs(got - local).max() > 0.05  # not the object-space values


def test_designer_link_sets_the_preset(ext, gt, server):
    state = {"noise": {"frequency": 6.5, "octaves": 2, "transform": {"scale": 1.5}}, "view": {}}
    link = f"{server.url}/designer/#" + urllib.parse.urlencode({"state": json.dumps(state)})
    preset = bpy.context.scene.gabortex
    preset.designer_link = link
    assert bpy.ops.gabortex.apply_link() == {"FINISHED"}
    assert (
        preset.noise_frequency == 6.5 and preset.noise_octaves == 2 and preset.noise_scale == "1.5"
    )
    assert preset.noise_seed == 0  # the link's state: the rest at the defaults
    objs = suzanne()
    preset.mode = "solid"
    task = run(ext, bpy.ops.gabortex.vertex_values)
    assert task.state == "done", task.message
    got = np.empty(len(objs[0].data.vertices), np.float32)
    objs[0].data.attributes["gabortex_value"].data.foreach_get("value", got)
    want = gt.points(
        positions(objs[0]), {**state["noise"], "transform": {"scale": 1.5}}, mode="solid"
    )
    np.testing.assert_array_equal(got, want)
    preset.designer_link = "https://example.org/designer/#nothing=here"
    with pytest.raises(RuntimeError, match="no #state"):
        bpy.ops.gabortex.apply_link()


# -- bake ---------------------------------------------------------------------------------


@pytest.mark.parametrize("scene", SCENES)
def test_baked_images_are_the_services_bake_of_the_same_glb(ext, gt, scene):
    objs = SCENES[scene]()
    select(objs)
    preset = bpy.context.scene.gabortex
    preset.resolution, preset.normal_strength, preset.mode = 48, 0.05, "solid"
    task = run(ext, bpy.ops.gabortex.bake)
    assert task.state == "done", task.message
    core, blend = ext.core, ext.blend
    for obj in objs:
        glb = core.glb_bytes([blend.corner_mesh(obj)])
        for role, suffix in (("noise", ""), ("normal", " normal")):
            image = bpy.data.images[f"{obj.name} gabortex{suffix}"]
            assert image.packed_file is not None and tuple(image.size) == (48, 48)
            want = gt.bake(
                glb, NOISE, mode="solid", resolution=48, normal_map=0.05, map=role,
                mesh_format="glb", up="+z",
            )  # fmt: skip
            np.testing.assert_array_equal(pixels(image), png_rgb(want))
            assert pixels(image).std() > 2  # an image, not a flat colour
        nodes = obj.active_material.node_tree.nodes
        bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
        base = bsdf.inputs["Base Color"].links[0].from_node
        assert base.type == "TEX_IMAGE" and base.image.name == f"{obj.name} gabortex"
        nmap = bsdf.inputs["Normal"].links[0].from_node
        assert nmap.type == "NORMAL_MAP" and nmap.uv_map == obj.data.uv_layers.active.name
        assert nmap.inputs["Color"].links[0].from_node.image.name == f"{obj.name} gabortex normal"


def test_bake_saves_beside_the_blend(ext, tmp_path):
    objs = suzanne()
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    preset = bpy.context.scene.gabortex
    preset.resolution, preset.pack, preset.normal_strength = 16, False, 0.0
    task = run(ext, bpy.ops.gabortex.bake)
    assert task.state == "done", task.message
    image = bpy.data.images[f"{objs[0].name} gabortex"]
    assert image.packed_file is None and image.filepath.startswith("//gabortex/")
    assert os.path.isfile(bpy.path.abspath(image.filepath))
    assert f"{objs[0].name} gabortex normal" not in bpy.data.images


def without_uvs(add):
    """A primitive with its UV maps removed."""
    add()
    obj = bpy.context.active_object
    while obj.data.uv_layers:
        obj.data.uv_layers.remove(obj.data.uv_layers[0])
    return obj


NO_UVS = {
    "ico_sphere": lambda: without_uvs(lambda: bpy.ops.mesh.primitive_ico_sphere_add(
        subdivisions=2, location=(0.2, -0.1, 0.3))),
    "cube": lambda: without_uvs(lambda: bpy.ops.mesh.primitive_cube_add(
        size=1.4, rotation=(0.3, 0.2, 0.1))),
}  # fmt: skip


def glb_corner_uvs(glb):
    """(T, 3, 3) corner positions and (T, 3, 2) corner UVs (v up) of a one-mesh GLB, read
    with pygltflib rather than the extension's reader."""
    import pygltflib

    g = pygltflib.GLTF2().load_from_bytes(glb)
    blob = g.binary_blob()
    (prim,) = g.meshes[0].primitives

    def read(index, dtype, width):
        acc = g.accessors[index]
        view = g.bufferViews[acc.bufferView]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        return np.frombuffer(blob, dtype, acc.count * width, start).reshape(acc.count, width)

    index_type = {5121: "u1", 5123: "<u2", 5125: "<u4"}[g.accessors[prim.indices].componentType]
    triangles = read(prim.indices, index_type, 1).reshape(-1, 3).astype(np.int64)
    uv = read(prim.attributes.TEXCOORD_0, "<f4", 2) * [1, -1] + [0, 1]
    return read(prim.attributes.POSITION, "<f4", 3)[triangles], uv[triangles]


@pytest.mark.parametrize("shape", NO_UVS)
def test_an_object_without_uvs_gets_the_services_unwrap_and_its_bake(ext, gt, shape):
    obj = NO_UVS[shape]()
    select([obj])
    preset = bpy.context.scene.gabortex
    preset.resolution, preset.normal_strength, preset.mode = 48, 0.05, "solid"
    task = run(ext, bpy.ops.gabortex.bake)
    assert task.state == "done", task.message
    me = obj.data
    assert [m.name for m in me.uv_layers] == ["gabortex"]
    assert me.uv_layers.active.name == "gabortex" and me.uv_layers["gabortex"].active_render
    # the same upload (shared vertices, Blender's loop triangles, no UVs) asked here
    upload = ext.core.glb_bytes([ext.blend.vertex_mesh(obj)])
    fields = dict(mode="solid", resolution=48, normal_map=0.05, mesh_format="glb", up="+z")
    corners, want_uv = glb_corner_uvs(gt.bake(upload, NOISE, glb=True, **fields))
    me.calc_loop_triangles()
    positions = np.array([tuple(v.co) for v in me.vertices], np.float32)
    tri_vertices = np.array([tuple(t.vertices) for t in me.loop_triangles])
    np.testing.assert_array_equal(corners, positions[tri_vertices])  # triangle t is t
    got_uv = np.empty(len(me.loops) * 2, np.float32)
    me.uv_layers["gabortex"].data.foreach_get("uv", got_uv)
    got_uv = got_uv.reshape(-1, 2)
    seen, shared = set(), 0
    for t, tri in enumerate(me.loop_triangles):
        for c, loop in enumerate(tri.loops):
            if loop in seen:  # an n-gon's loop: the first triangle's UV
                shared += 1
                continue
            seen.add(loop)
            np.testing.assert_allclose(got_uv[loop], want_uv[t, c], rtol=0, atol=1e-6)
    assert len(seen) == len(me.loops) and shared == (0 if shape == "ico_sphere" else 12)
    assert np.ptp(got_uv, axis=0).min() > 0.5  # an atlas, not one point
    for role, suffix in (("noise", ""), ("normal", " normal")):
        image = bpy.data.images[f"{obj.name} gabortex{suffix}"]
        want = gt.bake(upload, NOISE, map=role, **fields)
        np.testing.assert_array_equal(pixels(image), png_rgb(want))
        assert pixels(image).std() > 2
    nodes = obj.active_material.node_tree.nodes
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    base = bsdf.inputs["Base Color"].links[0].from_node
    assert base.image.name == f"{obj.name} gabortex" and not base.inputs["Vector"].links
    assert bsdf.inputs["Normal"].links[0].from_node.uv_map == "gabortex"


def test_a_mesh_edited_while_it_unwraps_gets_nothing(ext):
    import bmesh

    obj = NO_UVS["ico_sphere"]()
    select([obj])
    bpy.context.scene.gabortex.resolution = 16
    assert bpy.ops.gabortex.bake() == {"FINISHED"}
    task = ext.runner.TASKS[-1]
    bm = bmesh.new()  # the artist subdivides while the service unwraps the old mesh
    bm.from_mesh(obj.data)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=1, use_grid_fill=True)
    bm.to_mesh(obj.data)
    bm.free()
    task.drive(timeout=300)
    assert task.state == "failed" and "changed while it baked" in task.error
    assert not obj.data.uv_layers and not [i for i in bpy.data.images if "gabortex" in i.name]


def tiled_cube():
    """A cube whose UV map spans UDIM tiles 1001 and 1002: its first three faces moved
    one tile to the right."""
    bpy.ops.mesh.primitive_cube_add(size=1.3, rotation=(0.2, 0.3, 0.1))
    obj = bpy.context.active_object
    uv = obj.data.uv_layers.active.data
    for face in obj.data.polygons[:3]:
        for loop in face.loop_indices:
            uv[loop].uv = (uv[loop].uv[0] + 1.0, uv[loop].uv[1])
    return obj


def test_a_udim_bake_is_one_tiled_image_of_the_services_tiles(ext, gt, tmp_path):
    obj = tiled_cube()
    select([obj])
    preset = bpy.context.scene.gabortex
    preset.resolution, preset.normal_strength, preset.udim = 32, 0.05, True
    task = run(ext, bpy.ops.gabortex.bake)
    assert task.state == "done", task.message
    upload = ext.core.glb_bytes([ext.blend.corner_mesh(obj)])
    want = gt.bake(upload, NOISE, mode=preset.mode, resolution=32, normal_map=0.05, udim=True,
                   mesh_format="glb", up="+z").files()  # fmt: skip
    for suffix, prefix in (("", "bake"), (" normal", "bake_normal")):
        image = bpy.data.images[f"{obj.name} gabortex{suffix}"]
        assert image.source == "TILED" and image.colorspace_settings.name == "Non-Color"
        assert sorted(t.number for t in image.tiles) == [1001, 1002]
        assert all(tuple(t.size) == (32, 32) for t in image.tiles)
        packed = {f.tile_number: f.packed_file.data for f in image.packed_files}
        assert sorted(packed) == [1001, 1002]
        for number in (1001, 1002):
            tile = png_rgb(want[f"{prefix}.{number}.png"])
            np.testing.assert_array_equal(png_rgb(packed[number]), tile)
            assert tile.std() > 2
        # Blender's own reading of the first tile
        np.testing.assert_array_equal(pixels(image), png_rgb(want[f"{prefix}.1001.png"]))
    nodes = obj.active_material.node_tree.nodes
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    assert bsdf.inputs["Base Color"].links[0].from_node.image.name == f"{obj.name} gabortex"
    # packed: the tiles travel in the .blend (their scratch folder is gone)
    name = obj.name
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "tiles.blend"))
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "tiles.blend"))
    image = bpy.data.images[f"{name} gabortex"]
    assert sorted(t.number for t in image.tiles) == [1001, 1002]
    np.testing.assert_array_equal(pixels(image), png_rgb(want["bake.1001.png"]))
    packed = {f.tile_number: f.packed_file.data for f in image.packed_files}
    np.testing.assert_array_equal(png_rgb(packed[1002]), png_rgb(want["bake.1002.png"]))


def test_udim_tiles_saved_beside_the_blend_follow_the_uvs(ext, gt, tmp_path):
    obj = tiled_cube()
    select([obj])
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    preset = bpy.context.scene.gabortex
    preset.resolution, preset.normal_strength, preset.udim, preset.pack = 16, 0.0, True, False
    assert run(ext, bpy.ops.gabortex.bake).state == "done"
    image = bpy.data.images[f"{obj.name} gabortex"]
    assert image.packed_file is None and image.filepath.endswith(".<UDIM>.png")
    files = sorted(p.name for p in (tmp_path / "gabortex").iterdir())
    assert files == [f"{obj.name}_gabortex.1001.png", f"{obj.name}_gabortex.1002.png"]
    want = gt.bake(ext.core.glb_bytes([ext.blend.corner_mesh(obj)]), NOISE, resolution=16,
                   mode=preset.mode, udim=True, mesh_format="glb", up="+z").files()  # fmt: skip
    for number in (1001, 1002):
        data = (tmp_path / "gabortex" / files[number - 1001]).read_bytes()
        np.testing.assert_array_equal(png_rgb(data), png_rgb(want[f"bake.{number}.png"]))
    # the UVs back in tile 1001: baked again, tile 1002 is gone from the folder and image
    uv = obj.data.uv_layers.active.data
    for loop in range(len(uv)):
        uv[loop].uv = (uv[loop].uv[0] % 1.0, uv[loop].uv[1])
    assert run(ext, bpy.ops.gabortex.bake).state == "done"
    image = bpy.data.images[f"{obj.name} gabortex"]
    assert [t.number for t in image.tiles] == [1001]
    assert sorted(p.name for p in (tmp_path / "gabortex").iterdir()) == files[:1]


def test_udim_needs_a_uv_map(ext):
    obj = NO_UVS["cube"]()
    select([obj])
    bpy.context.scene.gabortex.udim = True
    with pytest.raises(RuntimeError, match="UDIM tiles need a UV map"):
        bpy.ops.gabortex.bake()
    assert not obj.data.uv_layers and not [i for i in bpy.data.images if "gabortex" in i.name]


def test_the_output_menu_offers_what_the_noise_type_has(ext, server):
    info = httpx.get(server.url + "/v1/info", headers={"authorization": f"Bearer {API_KEY}"}).json()
    preset = bpy.context.scene.gabortex
    for kind in info["noise_types"]:
        for mode in ("solid", "surface"):
            preset.noise_type, preset.mode = kind, mode
            offered = [item[0] for item in ext.props.output_items(preset, bpy.context)]
            assert sorted(offered) == sorted(info["outputs"][kind][mode])
    outputs = info["outputs"]
    gabor_only = [o for o in outputs["gabor"]["solid"] if o not in outputs["perlin"]["solid"]]
    assert gabor_only  # e.g. phase: a Gabor kernel's own
    preset.noise_type, preset.mode = "gabor", "solid"
    preset.output = gabor_only[0]
    assert preset.output == gabor_only[0]
    preset.noise_type = "perlin"  # an output perlin does not have: back to value
    assert preset.output == "value"
    with pytest.raises(TypeError, match=f'enum "{gabor_only[0]}" not found'):
        preset.output = gabor_only[0]


# -- preview and cancelling ------------------------------------------------------------------


def camera(location, target, size):
    scene = bpy.context.scene
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    cam.location = location
    cam.rotation_euler = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    cam.data.sensor_fit = "VERTICAL"
    scene.camera = cam
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    bpy.context.view_layer.update()
    return cam


@pytest.mark.parametrize("scene", SCENES)
def test_preview_is_the_render_from_the_active_camera(ext, gt, scene):
    objs = SCENES[scene]()
    cam = camera((4.0, -5.0, 3.0), (0.0, 0.0, 0.0), (64, 48))
    select(objs)
    bpy.context.scene.gabortex.space = "WORLD"
    task = run(ext, bpy.ops.gabortex.preview)
    assert task.state == "done", task.message
    image = bpy.data.images["gabortex preview"]
    assert tuple(image.size) == (64, 48)
    m = cam.matrix_world
    forward = m.to_quaternion() @ Vector((0, 0, -1))
    params = {
        "position": list(m.translation),
        "look_at": list(m.translation + forward),
        "up": list(m.to_quaternion() @ Vector((0, 1, 0))),
        "fov_deg": np.degrees(cam.data.angle_y),
        "width": 64,
        "height": 48,
    }
    got = pixels(image)
    # the mesh as the extension sends it, from the camera worked out here: the same image
    ply = ext.core.ply_bytes(ext.blend.world_mesh(objs))
    want = png_rgb(gt.render(ply, NOISE, mode="solid", camera=params, mesh_format="ply"))
    # (mathutils' float32 matrices against the extension's float64 camera: a rounding
    # step apart at most, on a handful of pixels)
    np.testing.assert_allclose(got, want, rtol=0, atol=1)
    assert (got != want).mean() < 1e-3
    # and the scene through Blender's own exporter: the same silhouette, pixel for pixel
    path = os.path.join(bpy.app.tempdir or "/tmp", "world.ply")
    bpy.ops.wm.ply_export(filepath=path, export_selected_objects=True, export_uv=False)
    with open(path, "rb") as f:
        exported = png_rgb(
            gt.render(f.read(), NOISE, mode="solid", camera=params, mesh_format="ply")
        )
    covered = exported.sum(axis=2) != exported[0, 0].sum()
    assert covered.mean() > 0.05  # the objects are in view
    np.testing.assert_array_equal(got.sum(axis=2) != got[0, 0].sum(), covered)


def _by_upload(ext, gt, objs, cam):
    """The preview's image as the service renders the objects' file uploaded with the
    request, from the camera the extension makes of `cam`."""
    scene = bpy.context.scene
    _, width, height = ext.blend.active_camera(scene)
    fov = ext.core.vertical_fov(cam.data.angle, cam.data.sensor_fit, width, height)
    params = ext.core.camera_params(ext.blend.matrix_of(cam), fov, width, height)
    ply = ext.core.ply_bytes(ext.blend.world_mesh(objs))
    return png_rgb(gt.render(ply, NOISE, mode="solid", camera=params, mesh_format="ply"))


def test_previews_of_the_same_objects_send_their_mesh_once(ext, gt, monkeypatch):
    for stored in gt.stored_meshes():  # what earlier previews left for this key
        gt.delete_mesh(stored)
    monkeypatch.setattr(ext.core, "PREVIEW_MESHES", ext.core.StoredMeshes())
    client = sys.modules["gabortex_client"].Client  # the class the extension's client is
    stores, renders = [], []
    real_store, real_render = client.store_mesh, client.render

    def store_mesh(self, mesh, **kw):
        stores.append(len(mesh))
        return real_store(self, mesh, **kw)

    def render(self, mesh, *a, **kw):
        renders.append(mesh.id if hasattr(mesh, "id") else "upload")
        return real_render(self, mesh, *a, **kw)

    monkeypatch.setattr(client, "store_mesh", store_mesh)
    monkeypatch.setattr(client, "render", render)
    objs = two_objects()
    select(objs)
    bpy.context.scene.gabortex.space = "WORLD"
    images = []
    for place in ((4.0, -5.0, 3.0), (-3.0, -4.0, 4.0)):
        cam = camera(place, (0.0, 0.0, 0.0), (64, 48))
        task = run(ext, bpy.ops.gabortex.preview)
        assert task.state == "done", task.message
        got = pixels(bpy.data.images["gabortex preview"])
        np.testing.assert_array_equal(got, _by_upload(ext, gt, objs, cam))
        images.append(got)
    assert (images[0] != images[1]).any()  # two cameras, two images
    held = [m.id for m in gt.stored_meshes()]
    assert len(stores) == 1 and len(held) == 1
    first = held[0]
    # both previews named the one stored copy (a JSON body, no file); this test uploads
    assert renders == [first, "upload", first, "upload"]
    # the copy deleted behind the extension's back: stored again, the preview as before
    gt.delete_mesh(first)
    task = run(ext, bpy.ops.gabortex.preview)
    assert task.state == "done", task.message
    np.testing.assert_array_equal(pixels(bpy.data.images["gabortex preview"]), images[1])
    held = [m.id for m in gt.stored_meshes()]
    assert len(stores) == 2 and len(held) == 1 and held[0] != first
    assert renders[4:] == [first, held[0]]  # told it was gone, then by the new copy
    # a moved object: the new mesh stored, the old copy deleted
    objs[0].location.x += 0.4
    bpy.context.view_layer.update()
    task = run(ext, bpy.ops.gabortex.preview)
    assert task.state == "done", task.message
    got = pixels(bpy.data.images["gabortex preview"])
    assert (got != images[1]).any()
    np.testing.assert_array_equal(got, _by_upload(ext, gt, objs, cam))
    now = [m.id for m in gt.stored_meshes()]
    assert len(stores) == 3 and len(now) == 1 and now != held
    assert renders[6:] == [now[0], "upload"]
    with pytest.raises(Exception) as gone:
        gt.stored_mesh(held[0])
    assert getattr(gone.value, "status", None) == 404


def _until(predicate, task, timeout=120.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert task.poll() is not None, f"finished before it could be cancelled: {task.message}"
        assert time.monotonic() < deadline
        time.sleep(0.02)


def test_a_cancelled_preview_applies_nothing_and_stops_the_job(ext, gt):
    suzanne()
    # large enough that the job still runs when the cancel reaches the service
    camera((4.0, -5.0, 3.0), (0.0, 0.0, 0.0), (1280, 960))
    assert bpy.ops.gabortex.preview() == {"FINISHED"}
    task = ext.runner.TASKS[-1]
    _until(lambda: task.fraction > 0.0 and task.job_id is not None, task)
    job_id = task.job_id
    task.cancel()
    task.drive(timeout=120)
    assert task.state == "cancelled" and task.error is None
    assert "gabortex preview" not in bpy.data.images
    with pytest.raises(Exception) as err:  # the service dropped it (DELETE removes a job)
        for _ in range(100):
            state = gt.job(job_id).state
            assert state in ("running", "queued", "cancelled")
            time.sleep(0.05)
    assert getattr(err.value, "status", None) == 404


def test_a_cancelled_bake_of_two_objects_applies_neither(ext):
    objs = two_objects()
    select(objs)
    preset = bpy.context.scene.gabortex
    preset.resolution, preset.normal_strength = 512, 0.05
    materials = {o.name: o.active_material for o in objs}
    assert bpy.ops.gabortex.bake() == {"FINISHED"}
    task = ext.runner.TASKS[-1]
    _until(lambda: task.fraction >= 0.5, task, timeout=300)  # the first object is baked
    task.cancel()
    task.drive(timeout=300)
    assert task.state == "cancelled"
    assert not [i.name for i in bpy.data.images if "gabortex" in i.name]
    assert {o.name: o.active_material for o in objs} == materials


def test_the_panel_is_in_the_3d_view_and_the_shader_editor(extension):
    panels = {cls.bl_space_type for cls in extension.ui.CLASSES}
    assert panels == {"VIEW_3D", "NODE_EDITOR"}
    for cls in extension.ui.CLASSES:
        assert getattr(bpy.types, cls.__name__).bl_region_type == "UI"
    assert sys.modules[extension.ops.__name__] is extension.ops

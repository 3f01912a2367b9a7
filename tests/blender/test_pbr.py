"""A PBR bake's GLB opens in Blender with each texture wired into its Principled BSDF:
Blender's glTF importer (bpy) reads the material as glTF defines it, so these wires are
the test that the file says what the service means: base colour from the sRGB texture,
roughness from its G and metallic from its B through a Separate Color node (one
non-colour image), occlusion into the glTF Material Output group, the normal map through
a Normal Map node, KHR_texture_transform as a Mapping node, and a Draco-compressed
answer decoded to the same mesh."""

from __future__ import annotations

import numpy as np
import pytest
from extension_env import API_KEY

MATERIAL = {
    "base_color": {
        "stops": [{"x": 0.3, "color": [0.1, 0.2, 0.6]}, {"x": 0.7, "color": [0.9, 0.8, 0.1]}]
    },
    "roughness": {"stops": [{"x": 0.0, "value": 0.2}, {"x": 1.0, "value": 0.9}]},
    "metallic": {
        "stops": [{"x": 0.4, "value": 0.0}, {"x": 0.6, "value": 1.0}],
        "noise": {"frequency": 5.0, "seed": 3},
    },
    "occlusion": {"stops": [{"x": 0.0, "value": 0.5}, {"x": 1.0, "value": 1.0}]},
}
NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}


def _import(bpy, path: str):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_scene.gltf(filepath=path) == {"FINISHED"}
    (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    (slot,) = obj.material_slots
    return obj, slot.material


def _source(socket):
    """(node, output socket name) feeding an input socket, through reroutes."""
    assert socket.is_linked, socket.name
    link = socket.links[0]
    return link.from_node, link.from_socket.name


def _image_behind(node):
    """The Image Texture node at the start of a chain (Separate Color, Normal Map)."""
    while node.type != "TEX_IMAGE":
        node = next(i for i in node.inputs if i.is_linked).links[0].from_node
    return node


def bake(server, tmp_path, name, **extra) -> str:
    from gabortex_client import Client

    mesh = tmp_path / "ball.obj"
    import trimesh

    trimesh.creation.icosphere(2).export(mesh)
    with Client(server.url, api_key=API_KEY) as gt:
        answer = gt.bake(str(mesh), NOISE, resolution=32, glb=True, **extra)
    path = tmp_path / name
    path.write_bytes(bytes(answer))
    return str(path)


def test_every_texture_is_wired_into_the_principled_bsdf(server, tmp_path):
    bpy = pytest.importorskip("bpy", reason="Blender's bpy is not installed (make test-blender)")
    path = bake(
        server,
        tmp_path,
        "pbr.glb",
        material=MATERIAL,
        normal_map={"strength": 0.05},
        texture_transform={"scale": [4.0, 2.0], "offset": [0.25, 0.0]},
    )
    _, material = _import(bpy, path)
    nodes = material.node_tree.nodes
    (bsdf,) = [n for n in nodes if n.type == "BSDF_PRINCIPLED"]
    base, socket = _source(bsdf.inputs["Base Color"])
    assert base.type == "TEX_IMAGE" and socket == "Color"
    assert base.image.colorspace_settings.name == "sRGB"
    rough, rough_socket = _source(bsdf.inputs["Roughness"])
    metal, metal_socket = _source(bsdf.inputs["Metallic"])
    assert rough.type == metal.type == "SEPARATE_COLOR" and rough == metal
    assert (rough_socket, metal_socket) == ("Green", "Blue")
    orm = _image_behind(rough)
    assert orm.image.colorspace_settings.name == "Non-Color"
    assert orm.image != base.image
    normal, _ = _source(bsdf.inputs["Normal"])
    assert normal.type == "NORMAL_MAP" and normal.space == "TANGENT"
    assert _image_behind(normal).image.colorspace_settings.name == "Non-Color"
    # occlusion: the importer's glTF Material Output group, from the same image's R
    groups = [n for n in nodes if n.type == "GROUP" and "Occlusion" in n.inputs]
    assert groups, [n.bl_idname for n in nodes]
    occ, occ_socket = _source(groups[0].inputs["Occlusion"])
    assert occ_socket == "Red" and _image_behind(occ).image == orm.image
    # KHR_texture_transform: a Mapping node before each image, scale as written
    for image_node in {base, orm, _image_behind(normal)}:
        mapping, _ = _source(image_node.inputs["Vector"])
        assert mapping.type == "MAPPING"
        np.testing.assert_allclose(tuple(mapping.inputs["Scale"].default_value)[:2], (4.0, 2.0))
    # the base colour pixels Blender holds are the GLB's texture (sRGB bytes, as stored)
    w, h = base.image.size
    assert (w, h) == (32, 32)
    pixels = np.asarray(base.image.pixels[:]).reshape(h, w, 4)
    assert pixels[..., 2].max() > pixels[..., 0].min() + 0.3  # blue and gold both there


def test_a_draco_answer_imports_as_the_same_mesh(server, tmp_path):
    bpy = pytest.importorskip("bpy", reason="Blender's bpy is not installed (make test-blender)")
    plain = bake(server, tmp_path, "plain.glb", material=MATERIAL)
    small = bake(server, tmp_path, "small.glb", material=MATERIAL, compress="draco")
    obj, _ = _import(bpy, plain)
    want = np.array([v.co[:] for v in obj.data.vertices])
    want_faces = len(obj.data.polygons)
    obj, material = _import(bpy, small)
    got = np.array([v.co[:] for v in obj.data.vertices])
    assert len(obj.data.polygons) == want_faces and len(got) == len(want)
    d = np.linalg.norm(got[:, None, :] - want[None, :, :], axis=2).min(axis=1)
    assert d.max() <= 2.0 / 2**14  # Draco's 14-bit positions over the extent (2)
    assert material.node_tree.nodes["Principled BSDF"].inputs["Roughness"].is_linked

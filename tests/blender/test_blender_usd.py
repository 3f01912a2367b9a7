"""USD answers open in Blender 4.5 (its own USD importer, File > Import > USD): the same
vertices as the uploaded file, the values as a point attribute, and a bake's material
with the textures the service baked (the grey noise on Base Color, the normal map through
a Normal Map node)."""

from __future__ import annotations

import io
import pathlib

import numpy as np
import pytest
from extension_env import API_KEY

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "blender"
NOISE = {"frequency": 2.0, "impulses": 8.0, "seed": 3}


def file_vertex_count(name: str) -> int:
    text = (FIXTURES / name).read_text()
    return sum(1 for line in text.splitlines() if line.startswith("v "))


def imported(bpy, path) -> list:
    """The mesh objects Blender's USD importer makes of `path`, in a fresh scene."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.usd_import(filepath=str(path)) == {"FINISHED"}
    return [o for o in bpy.data.objects if o.type == "MESH"]


def png_pixels(data: bytes) -> np.ndarray:
    """(H, W, C) floats in [0, 1] of a PNG, rows from the bottom (as Blender holds them)."""
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=np.float64) / 255.0
    return image[::-1]


def blender_pixels(image) -> np.ndarray:
    w, h = image.size
    return np.asarray(image.pixels[:]).reshape(h, w, image.channels)[:, :, :3]


def linked_image(socket):
    """The image of the Image Texture node feeding `socket` (through a Normal Map node)."""
    (link,) = socket.links
    node = link.from_node
    if node.type == "NORMAL_MAP":
        (link,) = node.inputs["Color"].links
        node = link.from_node
    assert node.type == "TEX_IMAGE"
    return node.image


def test_mesh_answers_import_with_their_vertices_and_values(server, tmp_path):
    bpy = pytest.importorskip("bpy", reason="Blender's bpy is not installed (make test-blender)")
    from gabortex_client import Client

    name = "suzanne.obj"
    with Client(server.url, api_key=API_KEY) as gt:
        values = gt.vertices(str(FIXTURES / name), NOISE)
        for ext in ("usda", "usdz"):
            gt.vertices(str(FIXTURES / name), NOISE, format=ext).save(tmp_path / f"m.{ext}")
    for ext in ("usda", "usdz"):
        (obj,) = imported(bpy, tmp_path / f"m.{ext}")
        mesh = obj.data
        assert obj.name == "Suzanne"
        assert len(mesh.vertices) == file_vertex_count(name) == len(values)
        assert "st" in mesh.uv_layers
        noise = mesh.attributes["noise"]
        assert noise.domain == "POINT" and noise.data_type == "FLOAT"
        got = np.array([d.value for d in noise.data])
        np.testing.assert_array_equal(got.astype(np.float32), values)
        assert mesh.attributes["displayColor"].domain == "POINT"


def test_bake_usdz_imports_with_the_baked_textures(server, tmp_path):
    bpy = pytest.importorskip("bpy", reason="Blender's bpy is not installed (make test-blender)")
    from gabortex_client import Client

    name = "suzanne.obj"
    args = dict(resolution=64, normal_map=0.05)
    with Client(server.url, api_key=API_KEY) as gt:
        gt.bake(str(FIXTURES / name), NOISE, accept="usdz", **args).save(tmp_path / "b.usdz")
        grey = gt.bake(str(FIXTURES / name), NOISE, **args)
        normal = gt.bake(str(FIXTURES / name), NOISE, map="normal", **args)
    (obj,) = imported(bpy, tmp_path / "b.usdz")
    assert len(obj.data.vertices) == file_vertex_count(name)
    assert "st" in obj.data.uv_layers
    (material,) = obj.data.materials
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    base = linked_image(bsdf.inputs["Base Color"])
    assert tuple(base.size) == (64, 64)
    np.testing.assert_allclose(blender_pixels(base), png_pixels(grey), atol=0.5 / 255)
    bump = linked_image(bsdf.inputs["Normal"])
    assert bump.colorspace_settings.name == "Non-Color"  # raw data, as a normal map is read
    np.testing.assert_allclose(blender_pixels(bump), png_pixels(normal), atol=0.5 / 255)


def world_vertices(bpy) -> dict[str, np.ndarray]:
    """Each mesh object's vertices in Blender's world (its +z-up frame), by object name."""
    out = {}
    for obj in bpy.data.objects:
        if obj.type == "MESH":
            m = np.array(obj.matrix_world)
            v = np.array([x.co[:] for x in obj.data.vertices])
            out[obj.name] = v @ m[:3, :3].T + m[:3, 3]
    return out


def test_usd_answer_lands_where_blenders_gltf_import_puts_the_file(server, tmp_path):
    """A glTF of two moved objects: Blender's USD import of the USDZ answer gives each object
    the world vertices Blender's own glTF import gives it (names, node transforms and the
    Y-up stage all read the same way)."""
    bpy = pytest.importorskip("bpy", reason="Blender's bpy is not installed (make test-blender)")
    from gabortex_client import Client

    name = FIXTURES / "two_objects_shared.glb"
    with Client(server.url, api_key=API_KEY) as gt:
        gt.vertices(str(name), NOISE, mode="solid", format="usdz").save(tmp_path / "t.usdz")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_scene.gltf(filepath=str(name)) == {"FINISHED"}
    want = world_vertices(bpy)
    imported(bpy, tmp_path / "t.usdz")
    got = world_vertices(bpy)
    assert sorted(got) == sorted(want) and len(want) == 2
    for k, v in want.items():
        assert len(got[k]) == len(v)
        np.testing.assert_allclose(
            np.unique(np.round(got[k], 4), axis=0), np.unique(np.round(v, 4), axis=0), atol=2e-4
        )
        assert np.ptp(v, axis=0).max() > 0.1  # not a degenerate object

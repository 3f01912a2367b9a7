"""The extension's Blender-free core: its mesh files as the service reads them, the
preset's request from the schema, designer links, the camera and the problem line.

Runs without Blender (the core imports numpy only); the mesh files go through the
service's own readers, so that "what Blender sent" and "what the service saw" are
compared rather than assumed.
"""

from __future__ import annotations

import importlib.util
import json
import math
import pathlib
import sys
import urllib.parse

import numpy as np
import pytest

from service import meshio
from service.main import create_app

ROOT = pathlib.Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("gabortex_core", ROOT / "clients/blender/core.py")
core = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = core
spec.loader.exec_module(core)


def mesh(seed=0, uvs=True):
    rng = np.random.default_rng(seed)
    positions = rng.normal(size=(7, 3)).astype(np.float32)
    normals = rng.normal(size=(7, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    triangles = np.array([[0, 1, 2], [2, 3, 4], [4, 5, 6], [6, 0, 3]], np.uint32)
    uv = rng.uniform(size=(7, 2)).astype(np.float32) if uvs else None
    return core.MeshArrays(f"m{seed}", positions, normals, triangles, uv)


def read(data, file_type):
    return meshio.read_mesh(data, file_type)


def test_ply_vertices_are_blenders_in_order():
    m = mesh()
    scene = read(core.ply_bytes(m), "ply")
    (obj,) = scene.objects
    np.testing.assert_array_equal(obj.positions[np.argsort(obj.vertex)][: len(m.positions)],
                                  m.positions)  # fmt: skip
    np.testing.assert_array_equal(scene.points, m.positions)


def test_glb_objects_keep_names_positions_and_uvs_at_the_identity():
    parts = [mesh(1), mesh(2)]
    scene = read(core.glb_bytes(parts), "glb")
    assert [o.name for o in scene.objects] == ["m1", "m2"]
    for obj, m in zip(scene.objects, parts, strict=True):
        np.testing.assert_array_equal(obj.world_from_object, np.eye(4))
        order = np.argsort(obj.vertex, kind="stable")
        np.testing.assert_allclose(obj.positions[order], m.positions, rtol=0, atol=0)
        np.testing.assert_allclose(obj.uvs[order], m.uvs, atol=1e-7)  # v up again


def test_glb_images_reads_what_the_service_writes():
    scene = read(core.glb_bytes([mesh(3)]), "glb")
    a, b = b"\x89PNG first", b"\x89PNG second, longer"
    glb = meshio.textured_glb_bytes(scene, _parts(scene), a, b)
    assert core.glb_images(glb) == {"noise": a, "normal": b}
    with pytest.raises(ValueError):
        core.glb_images(b"nope" + glb[4:])


def test_glb_meshes_read_the_uvs_and_triangles_the_service_writes():
    m = mesh(4)
    scene = read(core.glb_bytes([m]), "glb")
    glb = meshio.textured_glb_bytes(scene, _parts(scene), b"\x89PNG", None)
    (got,) = core.glb_meshes(glb)
    assert got.name == "m4" and len(got.triangles) == len(m.triangles)
    # triangle t's corners are the upload's triangle t's, UVs back in Blender's v up
    np.testing.assert_array_equal(got.positions[got.triangles], m.positions[m.triangles])
    np.testing.assert_allclose(got.uvs[got.triangles], m.uvs[m.triangles], atol=1e-7)


def test_loop_uvs_keep_the_first_triangles_uv_of_a_shared_loop():
    # a quad's two loop triangles share loops 0 and 2; a seam between them gives those
    # loops two UVs, and the first triangle's win
    loops = np.array([[0, 1, 2], [0, 2, 3]])
    corner = np.array([[[0.1, 0.1], [0.9, 0.1], [0.9, 0.9]], [[0.5, 0.5], [0.6, 0.6], [0.1, 0.9]]])
    got = core.loop_uvs(loops, corner, 5)
    np.testing.assert_allclose(got, [[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9], [0, 0]])
    with pytest.raises(ValueError, match="2 corner UV triangles for 1"):
        core.loop_uvs(loops[:1], corner, 5)


def test_udim_tiles_follow_the_bake_json():
    manifest = {"tiles": [{"udim": 1002, "file": "bake.1002.png", "normal_file": "n.1002.png"},
                          {"udim": 1001, "file": "bake.1001.png"}]}  # fmt: skip
    files = {"bake.json": json.dumps(manifest).encode(), "bake.1001.png": b"a",
             "bake.1002.png": b"b", "n.1002.png": b"c"}  # fmt: skip
    assert core.udim_tiles(files) == {"noise": {1001: b"a", 1002: b"b"}, "normal": {1002: b"c"}}
    with pytest.raises(ValueError, match="names n.1002.png"):
        core.udim_tiles({k: v for k, v in files.items() if k != "n.1002.png"})
    with pytest.raises(ValueError, match="no bake.json"):
        core.udim_tiles({"bake.1001.png": b"a"})


def _parts(scene):
    return {i: (o.positions, o.triangles, o.uvs, o.normals) for i, o in enumerate(scene.objects)}


@pytest.fixture(scope="module")
def schema():
    app = create_app()
    return app.openapi()


INFO = {"limits": {"max_impulses": 32.0, "max_octaves": 4}, "noise_types": ["gabor", "perlin"]}


def test_preset_fields_follow_the_schema_and_the_limits(schema):
    specs = {s.name: s for s in core.preset_fields(schema, INFO)}
    props = schema["components"]["schemas"]["NoiseParams"]["properties"]
    assert set(specs) == (set(props) - {"transform"}) | {"scale"}
    assert specs["impulses"].options["max"] == 32.0 < props["impulses"]["maximum"]
    assert specs["octaves"].options["max"] == 4
    assert specs["frequency"].options["default"] == props["frequency"]["default"]
    assert specs["frequency"].options["min"] == props["frequency"]["exclusiveMinimum"]
    assert specs["type"].options["items"] == ["gabor", "perlin"]
    assert specs["seed"].options["max"] == 2**31 - 1
    assert specs["direction"].kind == "vector" and specs["direction"].options["size"] == 3
    assert specs["period"].kind == specs["tile_size"].kind == "text"


def test_noise_params_send_what_differs_and_the_transform(schema):
    specs = core.preset_fields(schema, INFO)
    defaults = {s.name: s.options.get("default") for s in specs}
    assert core.noise_params(defaults, specs) == {}
    values = {**defaults, "frequency": 7.0, "direction": (0.0, 1.0, 0.0), "period": "2,3,4"}
    assert core.noise_params(values, specs) == {
        "frequency": 7.0,
        "direction": [0.0, 1.0, 0.0],
        "period": [2, 3, 4],
    }
    m = np.array([[2, 0, 0, 1], [0, 3, 0, 2], [0, 0, 4, 3], [0, 0, 0, 1]], float)
    noise = core.noise_params({**defaults, "scale": "0.5"}, specs, m)
    np.testing.assert_array_equal(
        np.array(noise["transform"]["matrix"]), np.diag([0.5] * 3 + [1]) @ m
    )
    assert core.noise_params({**defaults, "scale": "2"}, specs)["transform"] == {"scale": 2}


def test_designer_links_and_their_errors():
    state = {"noise": {"frequency": 9, "transform": {"scale": [1, 2, 3]}}, "texture": {}}
    link = "http://h:1/designer/#" + urllib.parse.urlencode({"state": json.dumps(state)})
    assert core.designer_state(link) == {"frequency": 9, "scale": "1,2,3"}
    assert core.designer_state(json.dumps(state)) == {"frequency": 9, "scale": "1,2,3"}
    for bad, why in (("http://h/designer/", "no #state"), ("{oops", "not JSON"),
                     ('{"view": {}}', "no noise")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            core.designer_state(bad)


def test_camera_looks_down_its_minus_z():
    angle = 0.3
    r = np.array([[1, 0, 0], [0, math.cos(angle), -math.sin(angle)],
                  [0, math.sin(angle), math.cos(angle)]])  # fmt: skip
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, (1, 2, 3)
    cam = core.camera_params(m, math.radians(30), 64, 48)
    np.testing.assert_allclose(np.subtract(cam["look_at"], cam["position"]), -r[:, 2])
    np.testing.assert_allclose(cam["up"], r[:, 1])
    assert cam["fov_deg"] == pytest.approx(30) and (cam["width"], cam["height"]) == (64, 48)
    wide = core.vertical_fov(1.0, "AUTO", 200, 100)
    assert math.tan(wide / 2) == pytest.approx(math.tan(0.5) / 2)
    assert core.vertical_fov(1.0, "VERTICAL", 200, 100) == 1.0


def test_display_colors_and_the_problem_line():
    c = core.display_colors(np.array([-2.0, 0.0, 2.0]))
    np.testing.assert_allclose(c[:, 0], [0, 0.5, 1]) and np.testing.assert_allclose(c[:, 3], 1)
    g = core.display_colors(np.array([[1.0, -2.0, 0.0]]))
    np.testing.assert_allclose(g[0, :3], [0.75, 0.0, 0.5])
    from gabortex_client import InvalidInputError

    err = InvalidInputError("Input should be greater than 0", status=422, title="Invalid input",
                            field="noise.frequency")  # fmt: skip
    assert (
        core.problem_text(err)
        == "422 Invalid input: noise.frequency: Input should be greater than 0"
    )

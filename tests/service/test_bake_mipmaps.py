"""POST /v1/bake with `mipmaps`: each level a bake of its own over the level-0 UVs."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import trimesh
from svc_helpers import app_client, assert_problem, decode_image, mip_levels
from test_render_bake import NOISE, post, quad_obj

from service.answers import encoding


def bake(client, data, name, **params):
    r = post(client, "/v1/bake", data, name, {"noise": NOISE, **params})
    assert r.status_code == 200, r.text
    return r


def test_each_level_is_the_bake_at_its_resolution(client):
    """A mesh with UVs: level L of a 32-texel chain (32, 16, 8, 4, 2, 1) holds exactly the
    plain bake at that level's resolution (its own texel footprints, padding and all)."""
    data = quad_obj(0.1, 0.9)
    r = bake(client, data, "quad.obj", resolution=32, padding=2, format="exr", mipmaps=True)
    assert r.headers["content-type"] == "image/x-exr"
    levels, specs = mip_levels(r.content, "exr")
    assert [s.width for s in specs] == [32, 16, 8, 4, 2, 1]
    for level in levels:
        res = level.shape[0]
        plain = bake(client, data, "quad.obj", resolution=res, padding=2, format="exr")
        want, _ = decode_image(plain.content, "exr")
        np.testing.assert_array_equal(level, want, err_msg=f"level of {res} texels")
    assert np.std(levels[1]) < np.std(levels[0])  # coarser texels filter more


def test_an_unwrapped_mesh_keeps_one_unwrap_for_every_level(client):
    """Without UVs the service unwraps once: level 1 lies over level 0's charts (its
    texels correlate with 2 x 2 means of level 0), which a fresh unwrap would not give."""
    data = trimesh.creation.icosphere(2).export(file_type="stl")
    r = bake(client, data, "ball.stl", resolution=64, format="tiff", mipmaps=True)
    levels, specs = mip_levels(r.content, "tif")
    assert [s.width for s in specs] == [64, 32, 16, 8, 4, 2, 1]
    fine, coarse = levels[0][:, :, 0], levels[1][:, :, 0]
    means = fine.reshape(32, 2, 32, 2).mean(axis=(1, 3))
    both = (np.abs(means) > 0) & (np.abs(coarse) > 0)
    assert both.sum() > 200
    assert np.corrcoef(means[both], coarse[both])[0, 1] > 0.7


def test_levels_under_a_texel_an_object_average_the_level_above(client):
    """Two objects share a 2 x 2 atlas: the 1 x 1 level cannot bake an object per texel,
    so it is the mean of the 2 x 2 level; the levels above are bakes."""
    a = trimesh.creation.box()
    b = trimesh.creation.icosphere(1)
    b.apply_translation([3, 0, 0])
    data = trimesh.Scene({"box": a, "ball": b}).export(file_type="glb")
    r = bake(client, data, "two.glb", resolution=8, format="exr", mipmaps=True)
    levels, _ = mip_levels(r.content, "exr")
    assert [lv.shape[0] for lv in levels] == [8, 4, 2, 1]
    assert float(levels[3][0, 0, 0]) == np.float32(levels[2].mean())


def test_png_chain_of_the_normal_map_is_a_zip(client):
    data = quad_obj()
    params = {"resolution": 16, "normal_map": {"strength": 0.05}, "map": "normal"}
    r = bake(client, data, "quad.obj", mipmaps=True, **params)
    assert r.headers["content-type"] == "application/zip"
    z = zipfile.ZipFile(io.BytesIO(r.content))
    manifest = json.loads(z.read("bake.json"))
    assert manifest["map"] == "normal"
    assert [e["width"] for e in manifest["levels"]] == [16, 8, 4, 2, 1]
    for entry in manifest["levels"]:
        img, _ = decode_image(z.read(entry["file"]), "png")
        assert img.shape == (entry["height"], entry["width"], 3)
        plain = bake(client, data, "quad.obj", **{**params, "resolution": entry["width"]})
        assert z.read(entry["file"]) == plain.content, entry


def test_glb_and_limits():
    data = quad_obj()
    with app_client(max_image_pixels=300) as c:
        r = post(c, "/v1/bake", data, "q.obj", {"resolution": 16, "mipmaps": True, "format": "glb"})
        assert_problem(r, 422, "mipmaps")
        r = post(c, "/v1/bake", data, "q.obj", {"resolution": 16, "mipmaps": True},
                 accept=encoding.GLB)  # fmt: skip
        assert_problem(r, 422, "mipmaps")
        r = post(c, "/v1/bake", data, "q.obj", {"resolution": 16, "mipmaps": True})
        assert_problem(r, 413, "mipmaps")  # 256 + 64 + 16 + 4 + 1 texels > 300
        r = post(c, "/v1/bake", data, "q.obj", {"resolution": 17, "mipmaps": False})
        assert r.status_code == 200, r.text

"""POST /v1/bake with `udim`: one texture per UDIM tile the UVs use, in a zip."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
import trimesh
from svc_helpers import assert_problem, decode_image, mip_levels
from test_render_bake import post
from udim_meshes import HI, LO, QUADS, quads_obj

from service.answers import encoding

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7, "filter": False}


def tiles_of(r) -> tuple[zipfile.ZipFile, dict]:
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/zip"
    z = zipfile.ZipFile(io.BytesIO(r.content))
    return z, json.loads(z.read("bake.json"))


def test_each_tile_holds_the_noise_at_the_points_its_texels_cover(client):
    """Tiles 1001, 1002 and 1011, each 24 texels a side; a covered texel (its centre inside
    the quad's UV square) holds the noise at the surface point under it, as
    /v1/noise/points answers there (unfiltered, so the two are the same evaluation)."""
    res = 24
    r = post(client, "/v1/bake", quads_obj(), "tiles.obj",
             {"noise": NOISE, "resolution": res, "udim": True, "format": "exr"})  # fmt: skip
    z, manifest = tiles_of(r)
    assert [t["udim"] for t in manifest["tiles"]] == [1001, 1002, 1011]
    assert sorted(z.namelist()) == ["bake.1001.exr", "bake.1002.exr", "bake.1011.exr", "bake.json"]
    assert manifest["noise"] == NOISE
    assert any("UDIM" in c for c in manifest["changes"])
    for (i, j, (x, y, zz)), entry in zip(QUADS, manifest["tiles"], strict=True):
        assert entry["udim"] == 1001 + i + 10 * j and entry["width"] == res
        tex, _ = decode_image(z.read(entry["file"]), "exr")
        cols, rows = np.meshgrid(np.arange(res), np.arange(res))
        u, v = (cols + 0.5) / res, 1.0 - (rows + 0.5) / res  # row 0 at the tile's top
        inside = (u > LO + 1e-3) & (u < HI - 1e-3) & (v > LO + 1e-3) & (v < HI - 1e-3)
        s, t = (u[inside] - LO) / (HI - LO), (v[inside] - LO) / (HI - LO)
        points = np.column_stack([x + s, y + t, np.full(s.shape, zz)])
        body = {"noise": NOISE, "mode": "solid", "points": points.tolist()}
        q = client.post("/v1/noise/points", json=body)
        assert q.status_code == 200, q.text
        want = np.asarray(q.json()["values"], dtype=np.float32)
        np.testing.assert_allclose(tex[:, :, 0][inside], want, atol=2e-5, err_msg=entry["file"])
        assert np.std(want) > 0.1


def test_normal_maps_and_pngs_per_tile(client):
    params = {"noise": NOISE, "resolution": 16, "udim": True, "normal_map": {"strength": 0.05}}
    z, manifest = tiles_of(post(client, "/v1/bake", quads_obj(), "tiles.obj", params))
    for entry in manifest["tiles"]:
        n = entry["udim"]
        assert (entry["file"], entry["normal_file"]) == (f"bake.{n}.png", f"bake_normal.{n}.png")
        grey, _ = decode_image(z.read(entry["file"]), "png")
        rgb, _ = decode_image(z.read(entry["normal_file"]), "png")
        assert grey.shape == (16, 16, 1) and rgb.shape == (16, 16, 3)


def test_mip_mapped_tiles(client):
    params = {"noise": NOISE, "resolution": 16, "udim": True, "mipmaps": True, "format": "tiff"}
    z, manifest = tiles_of(post(client, "/v1/bake", quads_obj(), "tiles.obj", params))
    for entry in manifest["tiles"]:
        assert entry["levels"] == 5
        levels, _ = mip_levels(z.read(entry["file"]), "tif")
        assert [lv.shape[0] for lv in levels] == [16, 8, 4, 2, 1]


@pytest.mark.parametrize(
    "quads",
    [[(10, 0, (0, 0, 0))], [(0, 10, (0, 0, 0))], [(-1, 0, (0, 0, 0))], [(0, -1, (0, 0, 0))]],
)
def test_uvs_outside_the_tiles_name_uv(client, quads):
    r = post(client, "/v1/bake", quads_obj(quads), "far.obj", {"udim": True, "resolution": 8})
    assert_problem(r, 422, "uv")


def test_what_udim_refuses(client):
    stl = trimesh.creation.box().export(file_type="stl")  # no UVs
    r = post(client, "/v1/bake", stl, "box.stl", {"udim": True, "resolution": 8})
    assert_problem(r, 422, "udim")
    data = quads_obj()
    r = post(client, "/v1/bake", data, "t.obj", {"udim": True, "resolution": 8, "format": "glb"})
    assert_problem(r, 422, "udim")
    r = post(client, "/v1/bake", data, "t.obj", {"udim": True, "resolution": 8},
             accept=encoding.GLB)  # fmt: skip
    assert_problem(r, 422, "udim")
    r = post(client, "/v1/bake", data, "t.obj", {"udim": True, "mipmaps": True, "resolution": 8})
    assert_problem(r, 422, "mipmaps")

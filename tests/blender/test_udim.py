"""A UDIM bake's zip, unpacked, opens in Blender as one tiled image (Blender's own UDIM
reading, as an artist's File > Open of `bake.1001.png` does)."""

from __future__ import annotations

import numpy as np
import pytest
from extension_env import API_KEY
from udim_meshes import quads_obj


def test_udim_tiles_open_as_one_tiled_image(server, tmp_path):
    bpy = pytest.importorskip("bpy", reason="Blender's bpy is not installed (make test-blender)")
    from gabortex_client import Client

    mesh = tmp_path / "tiles.obj"
    mesh.write_bytes(quads_obj())
    with Client(server.url, api_key=API_KEY) as gt:
        answer = gt.bake(str(mesh), {"frequency": 4.0, "seed": 3}, resolution=16, udim=True,
                         bit_depth=16)  # fmt: skip
    files = answer.unpack(tmp_path / "tiles")
    assert sorted(p.rsplit("/", 1)[-1] for p in files) == [
        "bake.1001.png", "bake.1002.png", "bake.1011.png", "bake.json"
    ]  # fmt: skip
    image = bpy.data.images.load(str(tmp_path / "tiles" / "bake.1001.png"))
    image.source = "TILED"
    image.colorspace_settings.name = "Non-Color"  # the noise is data, as a height map is
    assert sorted(t.number for t in image.tiles) == [1001, 1002, 1011]
    assert all(tuple(t.size) == (16, 16) for t in image.tiles)
    # Blender reads tile 1001's pixels as the PNG holds them (rows from the bottom up)
    pixels = np.asarray(image.pixels[:]).reshape(16, 16, 4)
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(tmp_path / "tiles" / "bake.1001.png"))
    want = inp.read_image("float")[::-1, :, 0]
    inp.close()
    np.testing.assert_allclose(pixels[:, :, 0], want, atol=1.0 / 65535 + 1e-6)

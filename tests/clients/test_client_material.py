"""The bake's glTF options through the client library and the CLI: `material`,
`texture_transform` and `compress` reach the request as the service names them
(`--material` inline JSON or @file, `--tile`, `--compress draco`), and a real server's
answer carries them."""

from __future__ import annotations

import json
import pathlib
import sys

import httpx
import pygltflib
import trimesh
from gabortex_client import _cli
from test_client_cli import NOISE_ARGS, run
from test_client_mock import client, multipart_fields

sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "service"))
from gltf_rules import problems  # noqa: E402  (the service tests' glTF rules)

GLB = b"glTF\x02\x00\x00\x00\x0c\x00\x00\x00"
MATERIAL = {
    "base_color": {"stops": [{"x": 0.2, "color": [0.1, 0.2, 0.6]}, {"x": 0.8, "color": [1, 1, 1]}]},
    "roughness": {"stops": [{"x": 0, "value": 0.3}, {"x": 1, "value": 0.9}]},
}


def test_the_options_reach_the_request(tmp_path, capsys):
    seen = []

    def handler(request):
        seen.append(request)
        return httpx.Response(200, content=GLB, headers={"content-type": "model/gltf-binary"})

    with client(handler) as gt:
        gt.bake(
            trimesh.creation.box(),
            material=MATERIAL,
            texture_transform={"scale": [4, 4]},
            compress="draco",
            glb=True,
        )
    assert json.loads(multipart_fields(seen[0])["params"]) == {
        "material": MATERIAL,
        "texture_transform": {"scale": [4, 4]},
        "compress": "draco",
    }
    assert seen[0].headers["accept"] == "model/gltf-binary"
    mesh = tmp_path / "m.obj"
    mesh.write_bytes(trimesh.creation.box().export(file_type="obj").encode())
    (tmp_path / "mat.json").write_text(json.dumps(MATERIAL))
    argv = [
        "bake",
        str(mesh),
        "-o",
        str(tmp_path / "m.glb"),
        "--material",
        f"@{tmp_path / 'mat.json'}",
        "--tile",
        "20,10",
        "--compress",
        "draco",
    ]
    assert _cli.main(argv, client=client(handler)) == 0
    argv = [
        "bake",
        str(mesh),
        "-o",
        str(tmp_path / "n.glb"),
        "--material",
        json.dumps({"metallic": {"stops": [{"x": 0.5, "value": 1}]}}),
        "--texture-transform",
        '{"rotation": 0.5, "scale": [2, 2]}',
        "--tile",
        "3,3",
    ]
    assert _cli.main(argv, client=client(handler)) == 0
    assert json.loads(multipart_fields(seen[1])["params"]) == {
        "material": MATERIAL,
        "texture_transform": {"scale": [20.0, 10.0]},
        "compress": "draco",
    }
    assert json.loads(multipart_fields(seen[2])["params"]) == {
        "material": {"metallic": {"stops": [{"x": 0.5, "value": 1}]}},
        "texture_transform": {"rotation": 0.5, "scale": [3.0, 3.0]},
    }
    capsys.readouterr()


def test_a_pbr_glb_from_the_command_line(server_url, tmp_path, capsys):
    trimesh.creation.icosphere(2).export(tmp_path / "ball.obj")
    (tmp_path / "mat.json").write_text(json.dumps(MATERIAL))
    out = tmp_path / "ball.glb"
    code, text, _ = run(
        server_url,
        "--json",
        "bake",
        str(tmp_path / "ball.obj"),
        "-o",
        str(out),
        "--resolution",
        "16",
        "--material",
        f"@{tmp_path / 'mat.json'}",
        "--tile",
        "4,4",
        "--compress",
        "draco",
        *NOISE_ARGS,
        capsys=capsys,
    )
    assert code == 0, text
    data = out.read_bytes()
    assert problems(data) == []
    gltf = pygltflib.GLTF2.load_from_bytes(data)
    (m,) = gltf.materials
    assert m.pbrMetallicRoughness.metallicRoughnessTexture is not None
    info = m.pbrMetallicRoughness.baseColorTexture
    assert info.extensions["KHR_texture_transform"]["scale"] == [4.0, 4.0]
    assert gltf.extensionsRequired == ["KHR_draco_mesh_compression"]
    code, _, err = run(
        server_url,
        "bake",
        str(tmp_path / "ball.obj"),
        "-o",
        str(out),
        "--material",
        '{"base_color": {"stops": [{"x": 0.9, "color": [0, 0, 0]}, '
        '{"x": 0.1, "color": [1, 1, 1]}]}}',
        capsys=capsys,
    )
    assert code != 0 and "material.base_color.stops[1].x" in err

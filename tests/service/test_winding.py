"""Mesh answers wind their triangles counter-clockwise around the outward normal, as glTF
requires (and as the upload did): a closed, outward-wound mesh uploaded in every format
comes back, in every answer that carries a mesh (noise/mesh as PLY and GLB, bake as GLB),
with a positive signed volume in world space (rotations keep its sign, a reversed winding
or a mirroring flips it) and, in glTF, with every triangle's winding normal on the side
of its corners' NORMAL attribute.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pygltflib
import pytest
import trimesh

NOISE = {"frequency": 2.0, "impulses": 8.0, "seed": 3}
UPLOADS = ["obj", "ply", "stl", "off", "glb"]
COMPONENTS = {5126: "<f4", 5125: "<u4", 5123: "<u2", 5121: "u1"}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def upload(fmt: str) -> bytes:
    """An icosphere (outward winding, positive volume) as a file of this format."""
    data = trimesh.creation.icosphere(1).export(file_type=fmt)
    return data.encode() if isinstance(data, str) else data


def post(client, route, fmt, params, accept):
    form = {"params": json.dumps(params)}
    return client.post(
        route, files={"mesh": (f"ball.{fmt}", upload(fmt))}, data=form, headers={"accept": accept}
    )


def signed_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """sum over triangles of p0 . (p1 x p2) / 6: positive for outward counter-clockwise."""
    p = vertices[triangles]
    return float(np.sum(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2]))) / 6.0)


def accessor(gltf: pygltflib.GLTF2, blob: bytes, index: int) -> np.ndarray:
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    assert view.byteStride in (None, 0)
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    width = WIDTH[acc.type]
    arr = np.frombuffer(blob, COMPONENTS[acc.componentType], acc.count * width, start)
    return arr.reshape(acc.count, width).astype(np.float64)


def node_matrix(node) -> np.ndarray:
    assert node.rotation is None and node.scale is None and node.translation is None
    return np.eye(4) if node.matrix is None else np.reshape(node.matrix, (4, 4)).T


def glb_triangles(data: bytes):
    """Every triangle primitive's world positions, triangles and world NORMALs."""
    gltf = pygltflib.GLTF2.load_from_bytes(data)
    blob = gltf.binary_blob()
    out = []

    def walk(k: int, parent: np.ndarray):
        node = gltf.nodes[k]
        world = parent @ node_matrix(node)
        if node.mesh is not None:
            for prim in gltf.meshes[node.mesh].primitives:
                if prim.mode not in (None, pygltflib.TRIANGLES):
                    continue
                pos = accessor(gltf, blob, prim.attributes.POSITION)
                nrm = accessor(gltf, blob, prim.attributes.NORMAL)
                tri = accessor(gltf, blob, prim.indices).astype(np.int64).reshape(-1, 3)
                lin = world[:3, :3]
                out.append((pos @ lin.T + world[:3, 3], tri, nrm @ np.linalg.inv(lin)))
        for child in node.children or []:
            walk(child, world)

    for root in gltf.scenes[gltf.scene or 0].nodes:
        walk(root, np.eye(4))
    return out


def check_glb(data: bytes):
    parts = glb_triangles(data)
    assert parts
    volume = 0.0
    for pos, tri, nrm in parts:
        p = pos[tri]
        winding = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        corners = nrm[tri].sum(axis=1)
        assert np.all(np.einsum("ij,ij->i", winding, corners) > 0), (
            "a triangle faces its NORMALs' back"
        )
        volume += signed_volume(pos, tri)
    # the icosphere of radius 1 (level 1) holds about 3.8 cubic units
    assert 3.0 < volume < 4.2


@pytest.mark.parametrize("fmt", UPLOADS)
def test_noise_mesh_ply_winds_outward(client, fmt):
    r = post(client, "/v1/noise/mesh", fmt, {"noise": NOISE}, "application/x-ply")
    assert r.status_code == 200, r.text
    back = trimesh.load(io.BytesIO(r.content), file_type="ply", process=False)
    volume = signed_volume(np.asarray(back.vertices, float), np.asarray(back.faces))
    assert 3.0 < volume < 4.2


@pytest.mark.parametrize("fmt", UPLOADS)
def test_noise_mesh_glb_winds_outward(client, fmt):
    r = post(client, "/v1/noise/mesh", fmt, {"noise": NOISE}, "model/gltf-binary")
    assert r.status_code == 200, r.text
    check_glb(r.content)


@pytest.mark.parametrize("fmt", UPLOADS)
def test_bake_glb_winds_outward(client, fmt):
    params = {"noise": NOISE, "resolution": 32}
    r = post(client, "/v1/bake", fmt, params, "model/gltf-binary")
    assert r.status_code == 200, r.text
    check_glb(r.content)

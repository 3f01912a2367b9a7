"""Draco-compressed glTF uploads (KHR_draco_mesh_compression): decoded as the extension
says, their counts held to the limits from the Draco header before decoding."""

from __future__ import annotations

import io
import json

import DracoPy
import numpy as np
import pygltflib
import pytest
import trimesh
from svc_helpers import app_client, assert_problem, from_npy

from service.meshio import draco

NPY = {"accept": "application/x-npy"}
NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 4}


def draco_glb(mesh: trimesh.Trimesh, data: bytes | None = None, declared=None) -> bytes:
    """A GLB of one Draco primitive (as glTF's encoders write it: accessors with counts and
    no buffer views, the Draco bytes in the extension's buffer view)."""
    if data is None:
        data = DracoPy.encode(mesh.vertices, mesh.faces, preserve_order=True)
    decoded = DracoPy.decode(data)
    ids = {"POSITION": decoded.attributes[0]["unique_id"]}
    n_points = len(decoded.points) if declared is None else declared
    lo, hi = np.min(decoded.points, axis=0), np.max(decoded.points, axis=0)
    gltf = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0"),
        scene=0,
        scenes=[pygltflib.Scene(nodes=[0])],
        nodes=[pygltflib.Node(mesh=0, name="squashed")],
        meshes=[
            pygltflib.Mesh(
                primitives=[
                    pygltflib.Primitive(
                        attributes=pygltflib.Attributes(POSITION=0),
                        indices=1,
                        extensions={draco.EXTENSION: {"bufferView": 0, "attributes": ids}},
                    )
                ]
            )
        ],
        accessors=[
            pygltflib.Accessor(
                componentType=5126, count=n_points, type="VEC3", min=lo.tolist(), max=hi.tolist()
            ),  # fmt: skip
            pygltflib.Accessor(componentType=5125, count=3 * len(decoded.faces), type="SCALAR"),
        ],
        bufferViews=[pygltflib.BufferView(buffer=0, byteOffset=0, byteLength=len(data))],
        buffers=[pygltflib.Buffer(byteLength=len(data))],
        extensionsUsed=[draco.EXTENSION],
        extensionsRequired=[draco.EXTENSION],
    )
    gltf.set_binary_blob(data)
    return b"".join(gltf.save_to_bytes())


def varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


@pytest.mark.parametrize("named", [False, True], ids=["plain", "metadata"])
@pytest.mark.parametrize("sequential", [True, False], ids=["sequential", "edgebreaker"])
def test_the_header_says_the_counts_before_decoding(sequential, named):
    """Both connectivity methods, with and without a metadata block (a named generic
    attribute, as a TANGENT is written) before the connectivity header."""
    mesh = trimesh.creation.icosphere(3)
    extra = {"TANGENT": np.ones((len(mesh.vertices), 4), np.float32)} if named else None
    data = DracoPy.encode(mesh.vertices, mesh.faces, preserve_order=sequential,
                          generic_attributes=extra)  # fmt: skip
    assert bool(int.from_bytes(data[9:11], "little") & draco.METADATA_FLAG) == named
    assert draco.header_counts(data) == (len(mesh.vertices), len(mesh.faces))


def test_a_draco_upload_is_its_decoded_mesh(client):
    """The values at the vertices of a Draco GLB are the noise at the decoded positions
    (Draco's quantised ones), in the decoded order."""
    mesh = trimesh.creation.icosphere(3)
    glb = draco_glb(mesh)
    decoded = DracoPy.decode(DracoPy.encode(mesh.vertices, mesh.faces, preserve_order=True))
    params = {"noise": NOISE, "mode": "solid"}
    r = client.post("/v1/noise/mesh", files={"mesh": ("m.glb", glb)},
                    data={"params": json.dumps(params)}, headers=NPY)  # fmt: skip
    assert r.status_code == 200, r.text
    values = from_npy(r.content)
    body = {"noise": NOISE, "mode": "solid", "points": np.asarray(decoded.points).tolist()}
    want = np.asarray(client.post("/v1/noise/points", json=body).json()["values"])
    np.testing.assert_allclose(values, want, atol=1e-5)
    glb_answer = {"accept": "model/gltf-binary"}
    r = client.post("/v1/noise/mesh", files={"mesh": ("m.glb", glb)},
                    data={"params": json.dumps(params)}, headers=glb_answer)  # fmt: skip
    back = trimesh.load(io.BytesIO(r.content), file_type="glb")
    assert sum(len(g.faces) for g in back.geometry.values()) == len(mesh.faces)


def test_a_header_past_the_limits_is_refused_before_decoding():
    """A Draco buffer whose header claims 10 million triangles: a 413 at the limit, the
    bytes never decoded (they could not be: the header is all there is)."""
    data = b"DRACO" + bytes([2, 2, 1, 0]) + b"\0\0" + varint(10_000_000) + varint(5_000_000)
    mesh = trimesh.creation.icosphere(1)
    with app_client(max_faces=1_000_000) as c:
        r = c.post("/v1/noise/mesh", files={"mesh": ("m.glb", draco_glb(mesh))}, headers=NPY)
        assert r.status_code == 200, r.text
        r = c.post("/v1/noise/mesh", files={"mesh": ("bomb.glb", bomb(mesh, data))}, headers=NPY)
        assert_problem(r, 413, "mesh")


def bomb(mesh, header: bytes) -> bytes:
    """A Draco GLB whose Draco bytes are `header` alone (its accessors as for `mesh`)."""
    good = DracoPy.encode(mesh.vertices, mesh.faces, preserve_order=True)
    glb = draco_glb(mesh, good)
    doc = pygltflib.GLTF2.load_from_bytes(glb)
    doc.bufferViews[0].byteLength = len(header)
    doc.buffers[0].byteLength = len(header)
    doc.set_binary_blob(header)
    return b"".join(doc.save_to_bytes())


def test_bad_draco_data_names_the_primitive(client):
    mesh = trimesh.creation.icosphere(1)
    good = DracoPy.encode(mesh.vertices, mesh.faces, preserve_order=True)
    cases = {
        "not draco": b"NOTDRACO" + good[8:],
        "old bitstream": good[:5] + bytes([1, 3]) + good[7:],
        "cut short": good[: len(good) // 2],
    }
    for name, data in cases.items():
        r = client.post("/v1/noise/mesh", files={"mesh": ("m.glb", bomb(mesh, data))}, headers=NPY)
        problem = assert_problem(r, 422, "mesh")
        assert "KHR_draco_mesh_compression" in problem["detail"], (name, problem)
    # accessors that say another count than the Draco mesh holds
    r = client.post("/v1/noise/mesh", files={"mesh": ("m.glb", draco_glb(mesh, good, 7))},
                    headers=NPY)  # fmt: skip
    problem = assert_problem(r, 422, "mesh")
    assert "POSITION accessor says 7" in problem["detail"]


def test_meshopt_is_still_a_422_naming_the_extension(client):
    mesh = trimesh.creation.icosphere(1)
    doc = pygltflib.GLTF2.load_from_bytes(draco_glb(mesh))
    doc.extensionsRequired = ["EXT_meshopt_compression"]
    r = client.post("/v1/noise/mesh", files={"mesh": ("m.glb", b"".join(doc.save_to_bytes()))},
                    headers=NPY)  # fmt: skip
    problem = assert_problem(r, 422, "mesh")
    assert "EXT_meshopt_compression" in problem["detail"]


def test_the_services_own_draco_bake_reads_back(client):
    """A bake answered with compress draco (normals, UVs and tangents in Draco) uploads
    again: as many vertex values as its Draco mesh holds vertices."""
    sphere = trimesh.creation.icosphere(2).export(file_type="stl")
    params = {"noise": NOISE, "resolution": 32, "normal_map": {"strength": 0.05},
              "compress": "draco"}  # fmt: skip
    glb_answer = {"accept": "model/gltf-binary"}
    r = client.post("/v1/bake", files={"mesh": ("b.stl", sphere)},
                    data={"params": json.dumps(params)}, headers=glb_answer)  # fmt: skip
    assert r.status_code == 200, r.text
    doc = pygltflib.GLTF2.load_from_bytes(r.content)
    ext = doc.meshes[0].primitives[0].extensions[draco.EXTENSION]
    assert {"POSITION", "NORMAL", "TEXCOORD_0"} <= set(ext["attributes"])
    count = doc.accessors[doc.meshes[0].primitives[0].attributes.POSITION].count
    back = client.post("/v1/noise/mesh", files={"mesh": ("baked.glb", r.content)}, headers=NPY)
    assert back.status_code == 200, back.text
    assert from_npy(back.content).shape == (count,)

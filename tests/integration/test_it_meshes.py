"""Stored meshes over HTTP (/v1/meshes): stored once, named by `mesh_id` in a render, a
bake and a vertex query with the same answers as the file uploaded, read back, listed,
deleted; then gone for every route."""

from __future__ import annotations

import json

import numpy as np
from it_helpers import NOISE, NPY, assert_problem, from_npy, sphere

SPHERE_PLY = sphere(2).export(file_type="ply")
RENDER = {"noise": NOISE, "camera": {"width": 48, "height": 32}}


def upload(client, path: str, params: dict, accept=None):
    files = {
        "mesh": ("sphere.ply", SPHERE_PLY, "application/octet-stream"),
        "params": (None, json.dumps(params), "application/json"),
    }
    return client.post(path, files=files, headers={"accept": accept} if accept else {})


def test_a_stored_mesh_is_used_by_id_then_deleted(client):
    r = client.post("/v1/meshes", files={"mesh": ("sphere.ply", SPHERE_PLY)})
    assert r.status_code == 201, r.text
    rec = r.json()
    assert r.headers["location"].endswith(f"/v1/meshes/{rec['id']}")
    assert (rec["format"], rec["faces"], rec["vertices"], rec["size"]) == (
        "ply",
        320,
        162,
        len(SPHERE_PLY),
    )
    got = client.get(f"/v1/meshes/{rec['id']}")
    assert got.status_code == 200 and got.json()["id"] == rec["id"]
    assert rec["id"] in [m["id"] for m in client.get("/v1/meshes").json()["meshes"]]

    by_id = client.post("/v1/render", json={**RENDER, "mesh_id": rec["id"]})
    want = upload(client, "/v1/render", RENDER)
    assert by_id.status_code == want.status_code == 200, by_id.text
    assert by_id.content == want.content
    bake = {"noise": NOISE, "resolution": 32}
    by_id = client.post("/v1/bake", json={**bake, "mesh_id": rec["id"]})
    want = upload(client, "/v1/bake", bake)
    assert by_id.status_code == want.status_code == 200 and by_id.content == want.content
    values = {"noise": NOISE, "mode": "solid"}
    by_id = client.post(
        "/v1/noise/mesh", json={**values, "mesh_id": rec["id"]}, headers={"accept": NPY}
    )
    want = upload(client, "/v1/noise/mesh", values, accept=NPY)
    np.testing.assert_array_equal(from_npy(by_id.content), from_npy(want.content))

    assert client.delete(f"/v1/meshes/{rec['id']}").status_code == 204
    assert_problem(client.get(f"/v1/meshes/{rec['id']}"), 404)
    assert_problem(client.delete(f"/v1/meshes/{rec['id']}"), 404)
    r = client.post("/v1/render", json={**RENDER, "mesh_id": rec["id"]})
    assert_problem(r, 422, "mesh_id")


def test_a_mesh_to_store_is_a_file_checked_as_renders_check_it(client):
    assert_problem(client.post("/v1/meshes", json={"ttl_s": 5}), 415, "content-type")
    bad = client.post("/v1/meshes", files={"mesh": ("x.ply", b"ply\nformat nonsense\n")})
    assert_problem(bad, 422, "mesh")
    r = client.post(
        "/v1/meshes",
        files={"mesh": ("sphere.ply", SPHERE_PLY), "params": (None, '{"ttl_s": 1e9}')},
    )
    assert_problem(r, 422, "ttl_s")

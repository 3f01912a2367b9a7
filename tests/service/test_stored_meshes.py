"""Stored meshes (`/v1/meshes`): a mesh uploaded once and named by `mesh_id` gives the
same renders, bakes and vertex values as the file uploaded with each request; its record
says what the file holds; a key sees only its own meshes, within its share; a mesh lives
`ttl_s` after its upload and after each use; bad requests are problem+json naming the
field."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from svc_helpers import app_client, assert_problem, from_npy

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
CAMERA = {"width": 64, "height": 48}


def sphere_ply() -> bytes:
    return trimesh.creation.icosphere(2).export(file_type="ply")


def box_obj() -> bytes:
    return trimesh.creation.box().export(file_type="obj").encode()


def store(client, data: bytes, name: str, params=None, headers=None):
    form = {"params": json.dumps(params)} if params is not None else {}
    return client.post("/v1/meshes", files={"mesh": (name, data)}, data=form, headers=headers or {})


def upload(client, route: str, data: bytes, name: str, params: dict):
    return client.post(route, files={"mesh": (name, data)}, data={"params": json.dumps(params)})


def key(k: str) -> dict:
    return {"authorization": f"Bearer {k}"}


def test_the_record_says_what_the_file_holds(client):
    data = sphere_ply()
    r = store(client, data, "ball.ply")
    assert r.status_code == 201, r.text
    rec = r.json()
    assert r.headers["location"] == f"/v1/meshes/{rec['id']}" == rec["url"]
    sphere = trimesh.creation.icosphere(2)
    assert rec["format"] == "ply" and rec["size"] == len(data)
    assert (rec["vertices"], rec["faces"], rec["objects"]) == (len(sphere.vertices), 320, 1)
    assert rec["has_uvs"] is False and rec["up"] == "+z"
    assert rec["expires"] - rec["created"] == pytest.approx(rec["ttl_s"]) == 3600.0
    got = client.get(rec["url"])
    assert got.status_code == 200 and got.json() == rec
    listed = client.get("/v1/meshes").json()["meshes"]
    assert rec["id"] in [m["id"] for m in listed]
    quad = store(client, box_obj(), "box.obj").json()
    assert (quad["format"], quad["faces"], quad["up"]) == ("obj", 12, "+y")
    assert client.delete(rec["url"]).status_code == 204
    assert client.delete(quad["url"]).status_code == 204


def test_a_stored_mesh_renders_bakes_and_evaluates_as_its_upload(client):
    data = sphere_ply()
    mesh_id = store(client, data, "ball.ply").json()["id"]
    render = {"noise": NOISE, "camera": CAMERA}
    want = upload(client, "/v1/render", data, "ball.ply", render)
    assert want.status_code == 200, want.text
    as_json = client.post("/v1/render", json={**render, "mesh_id": mesh_id})
    # multipart with a params part and no mesh part (httpx sends a file-less form
    # urlencoded unless a part is given as a file tuple)
    form = {"params": (None, json.dumps({**render, "mesh_id": mesh_id}), "application/json")}
    as_form = client.post("/v1/render", files=form)
    for got in (as_json, as_form):
        assert got.status_code == 200, got.text
        assert got.headers["content-type"] == "image/png"
        assert got.content == want.content
    # a PLY is +z up: another up axis is another render, and both are right
    turned = {**render, "up": "+y"}
    want_y = upload(client, "/v1/render", data, "ball.ply", turned)
    got_y = client.post("/v1/render", json={**turned, "mesh_id": mesh_id})
    assert got_y.content == want_y.content != want.content

    bake = {"noise": NOISE, "resolution": 32, "format": "exr"}
    want = upload(client, "/v1/bake", data, "ball.ply", bake)
    got = client.post("/v1/bake", json={**bake, "mesh_id": mesh_id})
    assert want.status_code == got.status_code == 200, got.text
    assert got.content == want.content

    values = {"noise": NOISE, "mode": "surface"}
    want = client.post(
        "/v1/noise/mesh",
        files={"mesh": ("ball.ply", data)},
        data={"params": json.dumps(values)},
        headers={"accept": "application/x-npy"},
    )
    got = client.post(
        "/v1/noise/mesh",
        json={**values, "mesh_id": mesh_id},
        headers={"accept": "application/x-npy"},
    )
    assert want.status_code == got.status_code == 200, got.text
    np.testing.assert_array_equal(from_npy(got.content), from_npy(want.content))
    client.delete(f"/v1/meshes/{mesh_id}")


def test_a_render_of_a_stored_mesh_skips_decoding_and_the_bvh(client):
    decoded = client.app.state.decoded
    mesh_id = store(client, sphere_ply(), "ball.ply").json()["id"]
    assert decoded.get((mesh_id, None)) is not None  # decoded at its upload, BVH built
    r = client.post("/v1/render", json={"noise": NOISE, "camera": CAMERA, "mesh_id": mesh_id})
    assert r.status_code == 200, r.text
    assert json.loads(r.headers["x-gabortex-timings"])["bvh_build"] == 0.0
    # the same mesh decoded for another up axis is held beside it
    r = client.post(
        "/v1/render", json={"noise": NOISE, "camera": CAMERA, "mesh_id": mesh_id, "up": "+x"}
    )
    assert r.status_code == 200 and decoded.get((mesh_id, "+x")) is not None
    assert client.delete(f"/v1/meshes/{mesh_id}").status_code == 204
    assert decoded.get((mesh_id, None)) is None and decoded.get((mesh_id, "+x")) is None
    r = client.post("/v1/render", json={"noise": NOISE, "camera": CAMERA, "mesh_id": mesh_id})
    assert_problem(r, 422, "mesh_id")


def test_a_mesh_evicted_from_the_cache_is_decoded_again_from_its_file():
    with app_client(mesh_cache_entries=1) as c:
        data = sphere_ply()
        first = store(c, data, "ball.ply").json()["id"]
        store(c, box_obj(), "box.obj")  # takes the one place
        assert c.app.state.decoded.get((first, None)) is None
        params = {"noise": NOISE, "camera": CAMERA}
        want = upload(c, "/v1/render", data, "ball.ply", params)
        got = c.post("/v1/render", json={**params, "mesh_id": first})
        assert got.status_code == 200 and got.content == want.content


def test_the_decoded_meshes_hold_a_bounded_number_of_bytes():
    """`mesh_cache_bytes` bounds the arrays (and BVHs) the decoded meshes hold: a mesh
    larger than it is decoded for each render (same bytes), smaller ones push the oldest
    out once their sum would pass it."""
    from service.meshstore.decoded import held_bytes

    small, big = box_obj(), trimesh.creation.icosphere(4).export(file_type="ply")
    with app_client() as probe:  # how much each costs decoded
        sizes = []
        for data, name in ((small, "box.obj"), (big, "ball.ply")):
            mesh_id = store(probe, data, name).json()["id"]
            sizes.append(held_bytes(probe.app.state.decoded.get((mesh_id, None))))
    assert 10 * sizes[0] < sizes[1]
    with app_client(mesh_cache_bytes=2 * sizes[0] + sizes[0] // 2) as c:
        decoded = c.app.state.decoded
        ids = [store(c, small, "box.obj").json()["id"]]
        big_id = store(c, big, "ball.ply").json()["id"]
        # larger than the bound: not held, and what was held stays
        assert decoded.get((big_id, None)) is None and decoded.get((ids[0], None)) is not None
        params = {"noise": NOISE, "camera": CAMERA}
        want = upload(c, "/v1/render", big, "ball.ply", params)
        got = c.post("/v1/render", json={**params, "mesh_id": big_id})
        assert got.status_code == 200 and got.content == want.content
        assert decoded.get((big_id, None)) is None and decoded.bytes == sizes[0]
        ids += [store(c, small, "box.obj").json()["id"] for _ in range(2)]
        held = [decoded.get((i, None)) is not None for i in ids]
        assert held == [False, True, True] and decoded.bytes <= decoded.max_bytes


def test_each_key_sees_only_its_own_meshes():
    with app_client(api_keys="key-a,key-b") as c:
        rec = store(c, sphere_ply(), "ball.ply", headers=key("key-a")).json()
        url = rec["url"]
        assert c.get(url, headers=key("key-a")).status_code == 200
        assert_problem(c.get(url, headers=key("key-b")), 404)
        assert_problem(c.delete(url, headers=key("key-b")), 404)
        assert c.get("/v1/meshes", headers=key("key-b")).json() == {"meshes": []}
        body = {"camera": CAMERA, "mesh_id": rec["id"]}
        assert_problem(c.post("/v1/render", json=body, headers=key("key-b")), 422, "mesh_id")
        assert c.post("/v1/render", json=body, headers=key("key-a")).status_code == 200


def test_a_key_holds_its_share_of_meshes_and_bytes():
    data = sphere_ply()
    with app_client(api_keys="key-a,key-b", key_meshes=2, key_mesh_bytes=3 * len(data)) as c:
        a = [store(c, data, "ball.ply", headers=key("key-a")) for _ in range(2)]
        assert [r.status_code for r in a] == [201, 201]
        r = store(c, data, "ball.ply", headers=key("key-a"))
        full = assert_problem(r, 429)
        assert full["type"].endswith("meshes-full")
        assert 3590 <= int(r.headers["retry-after"]) <= 3600  # the first mesh's expiry
        # refused before its decoding: even a file that would not decode is a 429 here
        assert_problem(store(c, b"not a mesh", "x.obj", headers=key("key-a")), 429)
        # another key's share is its own
        assert store(c, data, "ball.ply", headers=key("key-b")).status_code == 201
        # deleting one frees its place
        assert c.delete(a[0].json()["url"], headers=key("key-a")).status_code == 204
        assert store(c, data, "ball.ply", headers=key("key-a")).status_code == 201
    with app_client(key_mesh_bytes=len(data) + 10) as c:
        assert store(c, data, "ball.ply").status_code == 201
        assert_problem(store(c, data, "ball.ply"), 429)  # the bytes of two > the share
        # one file larger than the whole share: waiting would not help
        assert_problem(store(c, box_obj() + b" " * (len(data) + 11), "box.obj"), 413, "mesh")


def test_the_servers_mesh_bytes_bound_every_key():
    data, box = sphere_ply(), box_obj()
    limits = {"max_mesh_bytes": len(data) + len(box) + 10, "key_mesh_bytes": len(data) + 100}
    with app_client(api_keys="key-a,key-b", **limits) as c:
        assert store(c, data, "ball.ply", headers=key("key-a")).status_code == 201
        assert store(c, box, "box.obj", headers=key("key-b")).status_code == 201
        # key-b's own share has room for a second box; the server's bytes do not
        assert 2 * len(box) < limits["key_mesh_bytes"]
        r = store(c, box, "box.obj", headers=key("key-b"))
        assert "server" in assert_problem(r, 429)["detail"]
        assert int(r.headers["retry-after"]) >= 1


def test_a_mesh_lives_ttl_after_its_upload_and_each_use():
    with app_client() as c:
        meshes = c.app.state.meshes
        now = [1000.0]
        meshes.clock = lambda: now[0]
        rec = store(c, box_obj(), "box.obj", {"ttl_s": 10}).json()
        assert rec["ttl_s"] == 10 and rec["expires"] == 1010.0
        now[0] = 1008.0
        body = {"camera": {"width": 8, "height": 8}, "mesh_id": rec["id"]}
        assert c.post("/v1/render", json=body).status_code == 200  # a use: life renewed
        assert c.get(rec["url"]).json()["expires"] == 1018.0
        now[0] = 1015.0  # 15 s after the upload, 7 after the use
        assert c.get(rec["url"]).status_code == 200
        now[0] = 1018.5
        assert_problem(c.get(rec["url"]), 404)
        assert_problem(c.post("/v1/render", json=body), 422, "mesh_id")
        assert c.get("/v1/meshes").json() == {"meshes": []}


@pytest.mark.parametrize(
    ("request_kw", "status", "field"),
    [
        ({"json": {"camera": CAMERA}}, 422, "mesh_id"),  # JSON without a mesh to name
        ({"json": {"mesh_id": "../../etc"}}, 422, "mesh_id"),
        ({"json": {"mesh_id": "x" * 65}}, 422, "mesh_id"),
        ({"json": {"mesh_id": 7}}, 422, "mesh_id"),
        ({"json": ["not", "an", "object"]}, 422, "body"),
        ({"content": b"{", "headers": {"content-type": "application/json"}}, 422, "body"),
        ({"content": b"mesh", "headers": {"content-type": "text/plain"}}, 415, "content-type"),
    ],
)
def test_bad_requests_naming_a_mesh(client, request_kw, status, field):
    assert_problem(client.post("/v1/render", **request_kw), status, field)


def test_a_request_names_a_stored_mesh_or_uploads_one_not_both(client):
    data = box_obj()
    mesh_id = store(client, data, "box.obj").json()["id"]
    r = upload(client, "/v1/render", data, "box.obj", {"mesh_id": mesh_id})
    assert_problem(r, 422, "mesh_id")
    big = json.dumps({"mesh_id": mesh_id, "noise": NOISE, "pad": "x" * (3 * 1024 * 1024)})
    r = client.post("/v1/render", content=big, headers={"content-type": "application/json"})
    assert_problem(r, 413)
    client.delete(f"/v1/meshes/{mesh_id}")


def test_uploads_are_checked_as_renders_check_them(client):
    before = client.get("/v1/meshes").json()["meshes"]
    assert_problem(
        store(client, b"ply\nformat ascii 1.0\nelement vertex 9\n", "x.ply"), 422, "mesh"
    )
    assert_problem(store(client, b"solid", "x.xyz"), 415, "format")
    assert_problem(store(client, box_obj(), "box.obj", {"ttl_s": 10**6}), 422, "ttl_s")
    assert_problem(store(client, box_obj(), "box.obj", {"ttl_s": -1}), 422, "ttl_s")
    assert_problem(store(client, box_obj(), "box.obj", {"mesh_id": "abc"}), 422, "mesh_id")
    r = client.post("/v1/meshes", json={"ttl_s": 5})  # a mesh to store needs its file
    assert_problem(r, 415, "content-type")
    assert client.get("/v1/meshes").json()["meshes"] == before  # nothing stored
    # a point cloud is stored (its vertices take values) but has no surface to render
    cloud = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    cloud += b"property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
    rec = store(client, cloud, "cloud.ply").json()
    assert (rec["vertices"], rec["faces"]) == (3, 0)
    r = client.post("/v1/render", json={"camera": CAMERA, "mesh_id": rec["id"]})
    assert_problem(r, 422, "mesh")
    r = client.post("/v1/noise/mesh", json={"mode": "solid", "mesh_id": rec["id"]})
    assert r.status_code == 200 and len(r.json()["values"]) == 3
    client.delete(rec["url"])


def test_the_openapi_document_lists_the_mesh_routes(client):
    doc = client.get("/openapi.json").json()
    paths = doc["paths"]
    assert {"post", "get"} <= set(paths["/v1/meshes"])
    assert {"get", "delete"} <= set(paths["/v1/meshes/{mesh_id}"])
    assert {"201", "413", "415", "422", "429"} <= set(paths["/v1/meshes"]["post"]["responses"])
    assert "404" in paths["/v1/meshes/{mesh_id}"]["delete"]["responses"]
    render_body = paths["/v1/render"]["post"]["requestBody"]["content"]
    assert "application/json" in render_body and "multipart/form-data" in render_body
    assert "mesh_id" in doc["components"]["schemas"]["RenderParams"]["properties"]


def test_the_memory_store_decides_each_share_when_it_stores():
    """`put` holds the shares itself (the route's check before decoding is not atomic: two
    uploads of one key may pass it together): the key's count, its bytes, the server's."""
    import asyncio

    from service.meshstore.memory import MemoryMeshStore
    from service.problems import Problem

    found = {"format": "ply", "vertices": 3, "faces": 1, "objects": 1, "has_uvs": False}
    found["up"] = "+z"
    limits = {"ttl_s": 10.0, "max_ttl_s": 10.0, "key_meshes": 2, "key_bytes": 100}
    store = MemoryMeshStore(max_bytes=150, **limits)

    def put(owner: str, size: int):
        return asyncio.run(store.put(owner, b"x" * size, found, 10.0))

    put("a", 10), put("a", 10)
    put("b", 90)  # the server holds 110 of its 150 bytes
    for owner, size, what in (("a", 10, "stored meshes"), ("b", 11, "key's"), ("c", 50, "server")):
        with pytest.raises(Problem) as refused:
            put(owner, size)
        assert refused.value.status == 429 and what in refused.value.detail
    put("c", 40)  # what fits is stored

"""Stored meshes in Redis (`RedisMeshStore`) with a clock the test moves: two store
instances on one Redis (two processes' views) see one set of meshes and hold each key to
one share; a use renews a mesh's life; expired and deleted meshes free their share and
their bytes; and two service processes render a mesh stored through the other."""

from __future__ import annotations

import asyncio
import json

import httpx
import pytest
from scale_helpers import KEY_A, KEY_B, NOISE, auth, ball, servers

from service.meshstore.redis_store import RedisMeshStore
from service.problems import Problem

FOUND = {"format": "ply", "vertices": 3, "faces": 1, "objects": 1, "has_uvs": False, "up": "+z"}


def pair_of_stores(redis_server, prefix: str, **limits):
    import redis

    client = redis.Redis.from_url(redis_server.url)
    client.delete(*client.keys(prefix + ":*") or ["none"])
    now = [1000.0]
    args = {"ttl_s": 10.0, "max_ttl_s": 100.0, "key_meshes": 2, "key_bytes": 100}
    args |= {"max_bytes": 1000, **limits}
    stores = [
        RedisMeshStore(
            redis.Redis.from_url(redis_server.url), prefix=prefix, clock=lambda: now[0], **args
        )
        for _ in range(2)
    ]
    return stores, now, client


def run(coro):
    return asyncio.run(coro)


def test_two_instances_share_the_meshes(redis_server):
    (a, b), _, _ = pair_of_stores(redis_server, "m-share")
    stored = run(a.put("owner-1", b"x" * 40, FOUND, 10.0))
    assert run(b.get("owner-1", stored.id)) == stored
    assert run(b.data("owner-1", stored.id)) == b"x" * 40
    assert run(b.get("owner-2", stored.id)) is None  # another key's id is unknown
    assert run(b.data("owner-2", stored.id)) is None
    assert run(b.delete("owner-2", stored.id)) is False
    assert [s.id for s in run(b.list("owner-1"))] == [stored.id]
    assert run(b.delete("owner-1", stored.id)) is True
    assert run(a.get("owner-1", stored.id)) is None
    assert run(a.list("owner-1")) == []


def test_one_share_per_key_across_instances(redis_server):
    (a, b), _, client = pair_of_stores(redis_server, "m-quota")
    run(a.put("k", b"x" * 10, FOUND, 10.0))
    run(b.put("k", b"x" * 10, FOUND, 10.0))
    with pytest.raises(Problem) as full:
        run(a.put("k", b"x" * 10, FOUND, 10.0))
    assert full.value.status == 429 and full.value.kind == "meshes-full"
    assert full.value.headers["Retry-After"] == "10"
    (c, d), _, _ = pair_of_stores(redis_server, "m-bytes", key_meshes=8)
    run(c.put("k", b"x" * 60, FOUND, 10.0))
    with pytest.raises(Problem) as over:
        run(d.put("k", b"x" * 50, FOUND, 10.0))  # 110 bytes > the key's 100
    assert over.value.status == 429 and "key's" in over.value.detail
    run(d.put("k", b"x" * 40, FOUND, 10.0))
    (e, f), _, client = pair_of_stores(redis_server, "m-server", key_meshes=8, max_bytes=150)
    run(e.put("k1", b"x" * 100, FOUND, 10.0))
    with pytest.raises(Problem) as server:
        run(f.put("k2", b"x" * 60, FOUND, 10.0))
    assert server.value.status == 429 and "server" in server.value.detail
    # a refused file leaves nothing behind
    assert int(client.get("m-server:mesh-bytes")) == 100
    assert len(client.keys("m-server:mesh:*")) == 2  # the one record and its data


def test_a_use_renews_and_expiry_frees_the_share(redis_server):
    (a, b), now, client = pair_of_stores(redis_server, "m-ttl")
    first = run(a.put("k", b"x" * 30, FOUND, 10.0))
    run(a.put("k", b"x" * 20, FOUND, 20.0))
    now[0] = 1008.0
    renewed = run(b.get("k", first.id, touch=True))
    assert renewed.expires == 1018.0 and run(a.get("k", first.id)).expires == 1018.0
    now[0] = 1015.0
    assert run(a.get("k", first.id)) is not None
    now[0] = 1018.5
    assert run(a.get("k", first.id)) is None
    assert run(b.get("k", first.id, touch=True)) is None  # an expired mesh is not renewed
    # its place and bytes are free again: a third mesh fits beside the second
    third = run(b.put("k", b"x" * 50, FOUND, 10.0))
    assert int(client.get("m-ttl:mesh-bytes")) == 70
    assert run(a.delete("k", third.id))
    assert int(client.get("m-ttl:mesh-bytes")) == 20


@pytest.fixture(scope="module")
def pair(redis_server):
    env = {
        "GABORTEX_JOB_STORE": redis_server.url,
        "GABORTEX_JOB_STORE_PREFIX": "mesh-pair",
        "GABORTEX_API_KEYS": f"{KEY_A},{KEY_B}",
        "GABORTEX_WORKERS": "1",
        "GABORTEX_KEY_MESHES": "1",
    }
    with servers(env, env) as both:
        yield both


def test_a_mesh_stored_through_one_process_renders_through_the_other(pair):
    a, b = (httpx.Client(base_url=s.url, timeout=120, headers=auth(KEY_A)) for s in pair)
    with a, b:
        params = {"noise": NOISE, "camera": {"width": 64, "height": 48}}
        stored = a.post("/v1/meshes", files={"mesh": ("ball.ply", ball())})
        assert stored.status_code == 201, stored.text
        mesh_id = stored.json()["id"]
        # the key's one place is taken on both processes
        again = b.post("/v1/meshes", files={"mesh": ("ball.ply", ball())})
        assert again.status_code == 429 and "retry-after" in again.headers
        want = a.post(
            "/v1/render",
            files={"mesh": ("ball.ply", ball())},
            data={"params": json.dumps(params)},
        )
        got = b.post("/v1/render", json={**params, "mesh_id": mesh_id})
        assert want.status_code == got.status_code == 200, got.text
        assert got.content == want.content
        other = httpx.post(
            f"{pair[1].url}/v1/render", json={**params, "mesh_id": mesh_id}, headers=auth(KEY_B)
        )
        assert other.status_code == 422 and other.json()["errors"][0]["field"] == "mesh_id"
        assert b.delete(f"/v1/meshes/{mesh_id}").status_code == 204
        gone = a.post("/v1/render", json={**params, "mesh_id": mesh_id})
        assert gone.status_code == 422
        assert a.get(f"/v1/meshes/{mesh_id}").status_code == 404

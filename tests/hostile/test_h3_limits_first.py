"""Issue item 3: limits checked before the work. Vertex and face counts (instances
included) come from the file's headers before decoding; a full queue answers 429 before
the body is read; memory goes back to its level after large requests."""

from __future__ import annotations

import io
import json
import time

import httpx
import numpy as np
import pytest
import trimesh
from hostile_helpers import KEY_A, Probe, auth, record, rss_kib, worker_free_after
from server_process import Server, slow_body


def instanced_glb(copies: int) -> bytes:
    """One 2562-vertex sphere placed `copies` times: a small file, a large mesh."""
    ball = trimesh.creation.icosphere(4)
    scene = trimesh.Scene()
    for k in range(copies):
        transform = np.eye(4)
        transform[0, 3] = 3.0 * k
        scene.add_geometry(ball, geom_name="ball", node_name=f"n{k}", transform=transform)
    return scene.export(file_type="glb")


def test_an_instanced_glb_is_refused_from_its_headers(server, a):
    """1000 instances of one sphere (2.56 M vertices, limit 1 M): 413 naming the mesh,
    without the 2.56 M vertices ever being built."""
    data = instanced_glb(1000)
    with Probe(server, f"item 3: {len(data) // 1024} KiB GLB of 1000 instances") as probe:
        with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
            for route in ("/v1/noise/mesh", "/v1/render", "/v1/bake"):
                r = c.post(route, files={"mesh": ("many.glb", data)})
                assert r.status_code == 413, r.text
                body = r.json()
                assert body["errors"][0]["field"] == "mesh"
                assert "2562000 vertices" in body["detail"] and "instances" in body["detail"]
    assert probe.health_failures == 0
    assert probe.peak_rss_growth_mib < 200  # decoding it would take gigabytes


def declared(fmt: str) -> bytes:
    """A file whose header declares more vertices than the server's 1 M limit."""
    if fmt == "ply":
        return b"ply\nformat binary_little_endian 1.0\nelement vertex 1500000\n" + (
            b"property float x\nproperty float y\nproperty float z\nend_header\n"
        )
    if fmt == "off":
        return b"OFF\n1500000 1 0\n0 0 0\n"
    if fmt == "stl":  # binary: 80-byte header, count, 50 bytes per triangle
        n = 340_000
        return bytes(80) + n.to_bytes(4, "little") + bytes(50 * n)
    if fmt == "gltf":  # an accessor of 1.5 M positions over a 12-byte data: buffer
        gltf = {
            "asset": {"version": "2.0"},
            "scenes": [{"nodes": [0]}],
            "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
            "accessors": [
                {"bufferView": 0, "componentType": 5126, "count": 1_500_000, "type": "VEC3"}
            ],
            "bufferViews": [{"buffer": 0, "byteLength": 12}],
            "buffers": [
                {"byteLength": 12, "uri": "data:application/octet-stream;base64,AAAAAAAAAAAAAAAA"}
            ],
        }
        return json.dumps(gltf).encode()
    return b"v 0 0 0\n" * 1_000_001 + b"f 1 2 3\n"


@pytest.mark.parametrize("fmt", ["ply", "stl", "off", "obj", "gltf"])
def test_header_counts_of_every_format_are_checked(server, a, fmt):
    with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
        r = c.post("/v1/noise/mesh", files={"mesh": (f"m.{fmt}", declared(fmt))})
    assert r.status_code == 413, r.text
    assert r.json()["errors"][0]["field"] == "mesh" and "declares" in r.json()["detail"]


@pytest.fixture(scope="module")
def one_slot():
    """One request admitted at a time; no work budget (what it runs depends on no speed)."""
    srv = Server(
        {
            "GABORTEX_API_KEYS": KEY_A,
            "GABORTEX_QUEUE_DEPTH": "1",
            "GABORTEX_WORK_BUDGET_S": "1000000",
        }
    )
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def test_a_full_queue_answers_429_before_reading_the_mesh(one_slot):
    headers = auth(KEY_A)
    json_headers = {**headers, "content-type": "application/json"}
    big = trimesh.creation.icosphere(7).export(file_type="ply")  # ~4 MB
    with Probe(one_slot, "item 3: full queue, 4 MB meshes x 20") as probe:
        with (
            httpx.Client(base_url=one_slot.url, timeout=120, headers=headers) as c,
            # a request whose body is still arriving holds the one place in the queue
            slow_body(one_slot.url, "/v1/noise/points", json_headers, b'{"points": [', 1 << 20),
        ):
            deadline = time.monotonic() + 60
            while c.post("/v1/noise/points", json={"points": [[0, 0, 0]]}).status_code != 429:
                assert time.monotonic() < deadline, "the held request took no place"
                time.sleep(0.05)
            for route in ("/v1/noise/mesh", "/v1/render", "/v1/bake") * 6 + ("/v1/render",) * 2:
                t0 = time.perf_counter()
                r = c.post(route, files={"mesh": ("big.ply", big)})
                assert r.status_code == 429, r.text
                assert int(r.headers["retry-after"]) >= 1
            record(
                "item 3: full queue", "time to a 429", f"{(time.perf_counter() - t0) * 1000:.0f} ms"
            )
    assert probe.health_failures == 0


def test_memory_returns_to_its_level_after_large_requests(one_slot):
    """Ten 1 M-point requests (Perlin noise: cheap per point, so the arrays dominate): the
    RSS after them is within 64 MiB of the RSS after the first (freed pages go back)."""
    points = np.random.default_rng(0).uniform(-1, 1, (1_000_000, 3)).astype(np.float32)
    buf = io.BytesIO()
    np.save(buf, points)
    worker_free_after(one_slot.url, auth(KEY_A), time.perf_counter())  # the last case's request
    with Probe(one_slot, "item 3: ten 1M-point requests") as probe:
        with httpx.Client(base_url=one_slot.url, timeout=120, headers=auth(KEY_A)) as c:
            levels = []
            for _ in range(10):
                r = c.post(
                    "/v1/noise/points",
                    files={"points": ("p.npy", buf.getvalue())},
                    data={"params": json.dumps({"noise": {"type": "perlin"}})},
                    headers={"accept": "application/x-npy"},
                )
                assert r.status_code == 200, r.text
                levels.append(rss_kib(one_slot.pid))
    growth = (levels[-1] - levels[0]) / 1024
    record(
        "item 3: ten 1M-point requests",
        "RSS after the last minus after the first",
        f"{growth:.1f} MiB",
    )
    assert probe.health_failures == 0
    assert growth < 64

"""Issue 24 item 1: decoding under a clock and a memory bound.

Every mesh reader is linear in its input with a small constant, checks counts before it
allocates, bounds a polygon's corners and triangulates in linear time; a glTF's JSON and
its object count are bounded before it is parsed and its nodes must form a forest; and
decoding runs in its own bounded pool, under its time limit, stopped when its client
leaves. The goal, checked for every upload here: `/healthz` answers within 1 s, and the
server's RSS grows by at most 64 MiB plus 10 times the upload's size (figures printed).
"""

from __future__ import annotations

import base64
import concurrent.futures
import io
import json
import pathlib
import struct
import time

import httpx
import numpy as np
import pytest
from hostile_helpers import KEY_A, KEY_B, METRICS_KEY, Probe, auth, record
from server_process import Server

MiB = 1024 * 1024
NPY = {"accept": "application/x-npy"}
TRIANGLE = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)


# -- hostile files ------------------------------------------------------------------------


def obj_cycle(corners: int, size: int) -> bytes:
    """Faces of `corners` corners cycling over three vertices, repeated up to `size`."""
    face = ("f " + " ".join(str(k % 3 + 1) for k in range(corners)) + "\n").encode()
    head = b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"
    return head + face * max(1, (size - len(head)) // len(face))


def off_cycle(corners: int, size: int) -> bytes:
    face = (f"{corners} " + " ".join(str(k % 3) for k in range(corners)) + "\n").encode()
    n = max(1, size // len(face))
    return f"OFF\n3 {n} 0\n0 0 0\n1 0 0\n0 1 0\n".encode() + face * n


def ply_cycle(corners: int, size: int) -> bytes:
    face = struct.pack(f"<i{corners}i", corners, *[k % 3 for k in range(corners)])
    n = max(1, size // len(face))
    head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
        b"property float y\nproperty float z\n"
        + f"element face {n}\n".encode()
        + b"property list int int vertex_indices\nend_header\n"
    )
    return head + TRIANGLE + face * n


CYCLES = {"obj": obj_cycle, "off": off_cycle, "ply": ply_cycle}


def obj_jittered(corners: int, size: int) -> bytes:
    """One ring of distinct, nearly coincident corners (three clusters 1e-9 wide, visited
    in turn), repeated: ear clipping's quadratic case (43 ms a ring of 1024)."""
    rng = np.random.default_rng(0)
    base = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]] * (corners // 3 + 1))[:corners]
    base += rng.normal(0.0, 1e-9, base.shape)
    v = "".join(f"v {x:.12f} {y:.12f} 0\n" for x, y in base).encode()
    face = ("f " + " ".join(str(k + 1) for k in range(corners)) + "\n").encode()
    return v + face * max(1, (size - len(v)) // len(face))


def hexagons(size: int) -> bytes:
    """Concave hexagons over six shared vertices: every face ear-clipped, a valid mesh."""
    head = b"v 0 0 0\nv 2 0 0\nv 2 2 0\nv 1 1 0\nv 0 2 0\nv -1 1 0\n"
    line = b"f 1 2 3 4 5 6\n"
    return head + line * ((size - len(head)) // len(line))


def gltf_dag(depth: int, cycle: bool = False) -> bytes:
    """Two nodes a layer, each listing both nodes of the next layer as children: 2^depth
    paths through 2 x depth nodes. cycle: the last layer's children are the first's."""
    nodes = []
    for d in range(depth):
        last = d == depth - 1
        kids = [0, 1] if (last and cycle) else ([] if last else [2 * d + 2, 2 * d + 3])
        node = {"children": kids} if kids else {"mesh": 0}
        nodes += [node, dict(node)]
    doc = {
        "asset": {"version": "2.0"},
        "scenes": [{"nodes": [0, 1]}],
        "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"}],
        "bufferViews": [{"buffer": 0, "byteLength": 36}],
        "buffers": [
            {
                "byteLength": 36,
                "uri": "data:application/octet-stream;base64,"
                + base64.b64encode(TRIANGLE).decode(),
            }
        ],
    }
    return json.dumps(doc, separators=(",", ":")).encode()


def off_tokens(size: int) -> bytes:
    """An OFF whose lines hold one number each (three vertices' worth a line declared)."""
    n = size // 2
    return f"OFF\n{n // 3} 0 0\n".encode() + b"1\n" * n


def obj_mixed(size: int) -> bytes:
    """Triangles whose corners mix `v/vt` and `v` forms (no fast path of one form)."""
    head = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\n"
    line = b"f 1/1 2 3/2\n"
    return head + line * ((size - len(head)) // len(line))


def gltf_empty_accessors(size: int) -> bytes:
    head = b'{"asset":{"version":"2.0"},"accessors":['
    return head + b"{}," * ((size - len(head)) // 3) + b"{}]}"


def ply_ascii_faces(size: int) -> bytes:
    """An ASCII PLY of one-digit triangles: plyfile made an array object per face."""
    head = (
        b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        b"property float z\n"
    )
    n = (size - 200) // 8
    head += f"element face {n}\n".encode() + b"property list uchar int vertex_indices\n"
    return head + b"end_header\n0 0 0\n1 0 0\n0 1 0\n" + b"3 0 1 2\n" * n


def ply_unread_element(size: int) -> bytes:
    """A binary PLY whose first element (no one reads it) fills the file: lists of 0 and
    1 one-byte items in turn (1.5 bytes a record, no run to gallop over), then one
    triangle."""
    tail = b"element vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    tail += b"element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    rec = b"\x00" + b"\x01\x00"
    n = 2 * (size // len(rec))
    head = b"ply\nformat binary_little_endian 1.0\n"
    head += f"element junk {n}\nproperty list uchar uchar v\n".encode()
    return head + tail + rec * (n // 2) + TRIANGLE + b"\x03" + struct.pack("<3i", 0, 1, 2)


# -- measuring ----------------------------------------------------------------------------


def within_bounds(probe: Probe, size: int) -> None:
    """The issue's goal for one upload: /healthz within 1 s, RSS within 64 MiB + 10x."""
    bound = 64 + 10 * size / MiB
    record(probe.case, "RSS bound", f"{bound:.1f} MiB")
    assert probe.health_failures == 0
    assert probe.max_health_s < 1.0, f"/healthz took {probe.max_health_s:.2f} s"
    assert probe.peak_rss_growth_mib <= bound, f"{probe.peak_rss_growth_mib:.0f} MiB"


def upload(server, headers, case: str, name: str, data: bytes, route="/v1/noise/mesh"):
    """POST `data` as the mesh `name` under a Probe: (response, probe), figures recorded."""
    with Probe(server, case, interval_s=0.02) as probe:
        with httpx.Client(base_url=server.url, timeout=300, headers=headers) as c:
            t0 = time.perf_counter()
            r = c.post(route, files={"mesh": (name, data)}, headers=NPY)
            answered = time.perf_counter() - t0
    record(case, "answered", f"{r.status_code} after {answered:.2f} s")
    return r, probe


def refused_naming_mesh(r: httpx.Response, status: int, *words: str) -> None:
    assert r.status_code == status, r.text
    body = r.json()
    assert body["errors"][0]["field"] == "mesh", body
    for word in words:
        assert word in body["detail"], body["detail"]


# -- polygons -----------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["obj", "off", "ply"])
@pytest.mark.parametrize("size", [12_000, MiB])
def test_a_polygon_of_thousands_of_corners_is_refused(server, a, fmt, size):
    """One 6000-corner face cycling over three vertices (a minute of ear clipping, the
    GIL held): 422 naming mesh and the corner limit, at once."""
    data = CYCLES[fmt](6000, size)
    case = f"item 1: {len(data) // 1024} KiB {fmt.upper()} of 6000-corner faces"
    r, probe = upload(server, a, case, f"m.{fmt}", data)
    refused_naming_mesh(r, 422, "6000 corners", "1024")
    within_bounds(probe, len(data))


@pytest.mark.parametrize("fmt", ["obj", "off", "ply"])
def test_polygons_within_the_corner_limit_triangulate_in_linear_time(server, a, fmt):
    """3 MiB of 1000-corner faces over three vertices (1.5 M triangles, each ring turning
    hundreds of times around): fanned in numpy, answered (200) within the bounds."""
    data = CYCLES[fmt](1000, 3 * MiB)
    case = f"item 1: 3 MiB {fmt.upper()} of 1000-corner faces"
    r, probe = upload(server, a, case, f"m.{fmt}", data)
    assert r.status_code == 200, r.text
    assert np.load(io.BytesIO(r.content)).shape == (3,)
    assert "triangulated" in r.headers["x-gabortex-mesh-changes"]
    within_bounds(probe, len(data))


def test_rings_of_nearly_coincident_corners_are_fanned(server, a):
    """1 MiB of 1024-corner rings over three clusters of distinct corners (ear clipping's
    quadratic case, 18 s for this file): such a ring turns ~340 times, so it is no simple
    polygon and is fanned; answered (200) within the bounds."""
    data = obj_jittered(1024, MiB)
    r, probe = upload(server, a, "item 1: 1 MiB OBJ of 1024-corner jittered rings", "m.obj", data)
    assert r.status_code == 200, r.text
    within_bounds(probe, len(data))


# -- glTF ---------------------------------------------------------------------------------


@pytest.mark.parametrize("cycle", [False, True])
def test_a_gltf_whose_nodes_are_no_forest_is_refused(server, a, cycle):
    """A 1 KB .gltf whose nodes form a DAG 30 layers deep (2^30 paths), or a cycle:
    422 naming mesh and the node's children, before any walk."""
    data = gltf_dag(30, cycle=cycle)
    assert len(data) < 2048
    what = "cycle" if cycle else "DAG"
    case = f"item 1: {len(data)} B .gltf node {what}"
    r, probe = upload(server, a, case, "m.gltf", data)
    refused_naming_mesh(r, 422, ".children")
    assert "nodes[" in r.json()["detail"]
    within_bounds(probe, len(data))
    # through the render route too
    r, probe = upload(server, a, case + " (render)", "m.gltf", data, route="/v1/render")
    refused_naming_mesh(r, 422, ".children")
    within_bounds(probe, len(data))


def test_a_gltf_json_is_bounded_before_it_is_parsed(server, a):
    """A 4 MiB .gltf of empty accessors (over the 2 MiB JSON limit), and a 1.9 MiB one
    (633 k objects, over the object limit): 422 naming mesh, nothing parsed."""
    for size, words in ((4 * MiB, ("bytes", "limit")), (19 * MiB // 10, ("objects", "limit"))):
        data = gltf_empty_accessors(size)
        case = f"item 1: {size / MiB:.1f} MiB .gltf of empty accessors"
        r, probe = upload(server, a, case, "m.gltf", data)
        refused_naming_mesh(r, 422, *words)
        within_bounds(probe, len(data))


# -- memory per byte ----------------------------------------------------------------------

MEMORY_CASES = {
    "OFF of one-token lines": ("m.off", lambda: off_tokens(4 * MiB), (422,)),
    "OBJ mixing v/vt and v corners": ("m.obj", lambda: obj_mixed(4 * MiB), (200,)),
    "ASCII PLY of one-digit triangles": ("m.ply", lambda: ply_ascii_faces(4 * MiB), (200,)),
    "binary PLY with an unread element": ("m.ply", lambda: ply_unread_element(4 * MiB), (200,)),
}


@pytest.mark.parametrize("what", list(MEMORY_CASES))
def test_memory_per_byte_is_bounded(server, a, what):
    """4 MiB uploads that cost 35-110x their size before (Python objects per token, per
    face or per record of an element no one reads): read over their bytes, within
    64 MiB + 10x their size."""
    name, make, statuses = MEMORY_CASES[what]
    data = make()
    r, probe = upload(server, a, f"item 1: 4 MiB {what}", name, data)
    assert r.status_code in statuses, r.text
    if r.status_code != 200:
        assert r.json()["errors"][0]["field"] == "mesh"
    within_bounds(probe, len(data))


# -- the decoding pool --------------------------------------------------------------------

POOL_ENV = {
    "GABORTEX_API_KEYS": f"{KEY_A},{KEY_B}",
    "GABORTEX_METRICS_KEY": METRICS_KEY,
    "GABORTEX_KEY_RATE": "1000/second",
    "GABORTEX_WORKERS": "1",
    "GABORTEX_MAX_VERTICES": "1000000",
    "GABORTEX_MAX_FACES": "2000000",
    "GABORTEX_KEY_CONCURRENCY": "8",
    "GABORTEX_QUEUE_DEPTH": "16",
    # key A may hold 8 of the 16 queue places (the default share is a quarter): the six
    # uploads all reach the decoding pool, which is what these cases measure
    "GABORTEX_KEY_QUEUE_SLOTS": "8",
    "GABORTEX_DECODE_WORKERS": "2",
    "GABORTEX_DECODE_TIMEOUT_S": "3",
}


@pytest.fixture(scope="module")
def pool_server():
    """A server whose keys may send 8 requests at once (and hold 8 queue places), decoding 2
    uploads at a time, each within 3 s."""
    srv = Server(POOL_ENV)
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process `pid` so far (Linux /proc)."""
    fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / 100.0  # utime, stime in clock ticks


def one_point(url: str) -> tuple[int, float]:
    with httpx.Client(base_url=url, timeout=120, headers=auth(KEY_B)) as c:
        t0 = time.perf_counter()
        r = c.post("/v1/noise/points", json={"points": [[0.1, 0.2, 0.3]]})
        return r.status_code, time.perf_counter() - t0


@pytest.mark.parametrize("kind", ["6000-corner OBJ", "gltf DAG", "512 KiB hexagon OBJ"])
def test_six_uploads_do_not_hold_up_another_keys_request(pool_server, kind):
    """Six uploads of key A at once, then key B's one-point JSON request: answered 200
    (figure: its latency), /healthz within 1 s. The uploads are tiny hostile ones (before,
    each held a thread of asyncio's default pool for a minute or more), or valid ones of
    about a second of ear clipping each: those wait for the 2 decoding threads (the
    later ones may reach the 3 s limit: 503), and B's request, whose JSON is parsed in
    asyncio's default pool, is answered before the first of them (before, six decodes
    shared that pool's six threads, and B's parsing waited for one to end)."""
    data, name, statuses = {
        "6000-corner OBJ": (obj_cycle(6000, 12_000), "m.obj", {422}),
        "gltf DAG": (gltf_dag(30), "m.gltf", {422}),
        "512 KiB hexagon OBJ": (hexagons(MiB // 2), "m.obj", {200, 503}),
    }[kind]
    case = f"item 1: six {kind} uploads + key B's one point"

    def post() -> tuple[int, float]:
        with httpx.Client(base_url=pool_server.url, timeout=120, headers=auth(KEY_A)) as c:
            r = c.post("/v1/noise/mesh", files={"mesh": (name, data)}, headers=NPY)
            if r.status_code not in statuses:
                record(case, "unexpected answer", r.text[:300])
            return r.status_code, time.perf_counter()

    with Probe(pool_server, case, interval_s=0.02) as probe:
        with concurrent.futures.ThreadPoolExecutor(7) as pool:
            uploads = [pool.submit(post) for _ in range(6)]
            time.sleep(0.2)
            status_b, latency_b = one_point(pool_server.url)
            answered_b = time.perf_counter()
            results = [u.result() for u in uploads]
    record(case, "key B's one-point latency", f"{latency_b * 1000:.0f} ms")
    first = min(t for _, t in results)
    record(case, "first upload answered after key B's", f"{first - answered_b:.2f} s")
    record(case, "upload statuses", " ".join(str(s) for s, _ in results))
    assert status_b == 200
    assert {s for s, _ in results} <= statuses
    if 200 in statuses:  # uploads that take their time: B does not wait for them
        assert answered_b < first
    within_bounds(probe, 6 * len(data))


def test_decoding_stops_at_its_time_limit(pool_server, a):
    """4 MiB of concave hexagons (about 5 s of ear clipping) on a server that gives
    decoding 3 s: 503 naming mesh after about 3 s, and the decoding stops then (the
    server's CPU idle in the second after; figure: its CPU seconds)."""
    data = hexagons(4 * MiB)
    case = "item 1: 4 MiB hexagon OBJ past a 3 s decoding limit"
    r, probe = upload(pool_server, a, case, "m.obj", data)
    assert r.status_code == 503, r.text
    assert r.json()["errors"][0]["field"] == "mesh" and "time limit" in r.json()["detail"]
    time.sleep(0.3)  # the reader's next checkpoint
    before = cpu_seconds(pool_server.pid)
    time.sleep(1.0)
    busy = cpu_seconds(pool_server.pid) - before
    record(case, "server CPU in the second after the 503", f"{busy:.2f} s")
    assert busy < 0.5
    within_bounds(probe, len(data))


def test_decoding_stops_when_the_client_leaves(pool_server, a):
    """The same upload from a client that leaves after 0.5 s: the decoding stops (the
    server's CPU idle in the second after), well before its 3 s limit."""
    data = hexagons(4 * MiB)
    case = "item 1: 4 MiB hexagon OBJ, client gone after 0.5 s"
    with Probe(pool_server, case, interval_s=0.02) as probe:
        with httpx.Client(base_url=pool_server.url, timeout=0.5, headers=a) as c:
            with pytest.raises(httpx.TimeoutException):
                c.post("/v1/noise/mesh", files={"mesh": ("m.obj", data)}, headers=NPY)
        time.sleep(0.4)  # noticed within a poll, stopped at the reader's next checkpoint
        before = cpu_seconds(pool_server.pid)
        time.sleep(1.0)
        busy = cpu_seconds(pool_server.pid) - before
    record(case, "server CPU in the second after", f"{busy:.2f} s")
    assert busy < 0.5
    within_bounds(probe, len(data))

"""Issue 24 item 6: the rest of the edges. Two Authorization headers are a 400 naming
`authorization`; texture coordinates beyond float32's reach are a 422 naming `mesh`
(not `points`, not NaN in an EXR); a ranged read of a job's result is a 206 that leaves
the job, HEAD is answered wherever GET is; the statuses the server sends are in the
OpenAPI document; a PLY element with a negative count is a 422; problem details are in
the service's words, never a library's (`<ast.Call object at 0x...>`)."""

from __future__ import annotations

import io
import json
import socket
import time

import httpx
import numpy as np
from hostile_helpers import KEY_A, KEY_B, auth

PROBLEM = "application/problem+json"


def assert_problem(r: httpx.Response, status: int, field: str) -> dict:
    assert r.status_code == status, r.text[:500]
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert field in [e["field"] for e in body["errors"]], body
    return body


def test_two_authorization_headers_are_a_400_naming_authorization(server):
    with httpx.Client(base_url=server.url, timeout=30) as c:
        for second in (KEY_B, "not-a-key"):
            twice = [("authorization", f"Bearer {KEY_A}"), ("authorization", f"Bearer {second}")]
            body = assert_problem(c.get("/v1/info", headers=twice), 400, "authorization")
            assert "more than one" in body["detail"]
        assert c.get("/v1/info", headers=auth(KEY_A)).status_code == 200


def uv_obj(u: float) -> bytes:
    """A quad with texture coordinates reaching `u`."""
    return (
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
        f"vt 0 0\nvt {u!r} 0\nvt {u!r} 1\nvt 0 1\n"
        "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
    ).encode()


def mesh_post(c: httpx.Client, route: str, mesh: bytes, name: str, params: dict):
    files = {"mesh": (name, mesh)}
    return c.post(route, files=files, data={"params": json.dumps(params)})


def test_texture_coordinates_beyond_float32_are_a_422_naming_mesh(server, a):
    render = {"mode": "uv", "camera": {"width": 16, "height": 16}, "format": "exr"}
    with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
        for u in (3e38, 1e300, -1e300):
            r = mesh_post(c, "/v1/render", uv_obj(u), "quad.obj", render)
            body = assert_problem(r, 422, "mesh")
            assert "uvs" in body["detail"] and "points" not in body["detail"], body
            r = mesh_post(c, "/v1/bake", uv_obj(u), "quad.obj", {"resolution": 16})
            assert "uvs" in assert_problem(r, 422, "mesh")["detail"]
        r = mesh_post(c, "/v1/render", uv_obj(2.0), "quad.obj", render)
        assert r.status_code == 200, r.text[:300]


def done_job(c: httpx.Client) -> tuple[str, dict]:
    """A small bake job, finished: (its URL, its status)."""
    faces = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"
    r = mesh_post(c, "/v1/bake", faces, "t.obj", {"resolution": 64, "async": True})
    assert r.status_code == 202, r.text[:300]
    url = r.headers["location"]
    deadline = time.monotonic() + 120
    while (status := c.get(url).json())["state"] not in ("done", "failed"):
        assert time.monotonic() < deadline, status
        time.sleep(0.05)
    assert status["state"] == "done", status
    return url, status


def test_a_ranged_read_of_a_result_is_a_206_and_leaves_the_job(server, a):
    with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
        url, _ = done_job(c)
        first = c.get(url + "/result", headers={"range": "bytes=0-9"})
        assert first.status_code == 206, first.text[:300]
        assert len(first.content) == 10 and first.content[:4] == b"\x89PNG"
        size = int(first.headers["content-range"].split("/")[1])
        assert first.headers["content-range"] == f"bytes 0-9/{size}"
        tail = c.get(url + "/result", headers={"range": "bytes=-6"})
        assert tail.status_code == 206 and len(tail.content) == 6
        rest = c.get(url + "/result", headers={"range": "bytes=10-"})
        assert rest.status_code == 206 and len(rest.content) == size - 10
        past = c.get(url + "/result", headers={"range": f"bytes={size}-"})
        assert assert_problem(past, 416, "range")["title"] == "Range not satisfiable"
        assert past.headers["content-range"] == f"bytes */{size}"
        assert c.get(url).status_code == 200  # every ranged read left the job
        head = c.head(url + "/result")
        assert head.status_code == 200 and head.content == b""
        assert int(head.headers["content-length"]) == size
        whole = c.get(url + "/result")
        assert whole.status_code == 200 and whole.headers["accept-ranges"] == "bytes"
        assert whole.content == first.content + rest.content
        assert whole.content.endswith(tail.content)
        assert c.get(url).status_code == 404  # read whole: gone


def test_head_is_answered_wherever_get_is(server, a):
    with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
        for path in ("/healthz", "/readyz", "/v1/info", "/openapi.json", "/ui/"):
            got, head = c.get(path), c.head(path)
            assert head.status_code == got.status_code == 200, path
            assert head.content == b"", path
            assert head.headers["content-type"] == got.headers["content-type"], path
            assert head.headers.get("content-length") == got.headers.get("content-length"), path
        url, status = done_job(c)
        head = c.head(url)
        assert head.status_code == 200 and int(head.headers["content-length"]) > 0
        events = c.head(url + "/events")  # the stream's headers, not its events
        assert events.status_code == 200 and events.content == b""
        assert events.headers["content-type"].startswith("text/event-stream")
        assert c.head("/v1/jobs/nope").status_code == 404
        assert c.get(url + "/result").status_code == 200  # HEADs took nothing
        r = c.head("/v1/render")
        assert r.status_code == 405 and r.headers["allow"] == "POST"
        jobs_allow = c.put("/v1/jobs/abc").headers["allow"]
        assert set(jobs_allow.split(", ")) == {"GET", "HEAD", "DELETE"}


def raw(url: str, request: bytes) -> tuple[int, bytes]:
    where = httpx.URL(url)
    with socket.create_connection((where.host, where.port), timeout=30) as sock:
        sock.sendall(request)
        data = b""
        while b"\r\n\r\n" not in data and (chunk := sock.recv(65536)):
            data += chunk
    return int(data.split(b" ", 2)[1]), data


def test_every_status_sent_is_in_the_openapi_document(server, a):
    document = httpx.get(server.url + "/openapi.json").json()
    ops = [(p, m, op) for p, item in document["paths"].items() for m, op in item.items()]
    for path, method, op in ops:
        for code in ("400", "403", "413", "503"):  # any request may get these
            assert code in op["responses"], (path, method, code)
    result = document["paths"]["/v1/jobs/{job_id}/result"]["get"]["responses"]
    assert {"206", "416"} <= set(result)
    assert "Allow" in document["components"]["responses"]["MethodNotAllowed"]["headers"]
    # a GET with a body over the limit: the 413 the document now lists
    head = f"GET /v1/info HTTP/1.1\r\nhost: localhost\r\nauthorization: Bearer {KEY_A}\r\n"
    status, _ = raw(server.url, (head + "content-length: 1000000000\r\n\r\n").encode())
    assert status == 413


def ply(count_line: str, binary: bool = False) -> bytes:
    head = (
        f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\nelement vertex 3\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"{count_line}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    if not binary:
        return head + b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4").tobytes()
    return head + vertices + b"\x03" + np.array([0, 1, 2], "<i4").tobytes()


def test_a_ply_element_with_a_negative_count_is_a_422_naming_it(server, a):
    with httpx.Client(base_url=server.url, timeout=60, headers=a) as c:
        for binary in (True, False):
            for line in ("element face -1", "element face -2147483648"):
                r = mesh_post(c, "/v1/noise/mesh", ply(line, binary), "neg.ply", {})
                body = assert_problem(r, 422, "mesh")
                assert "element face" in body["detail"] and "negative" in body["detail"], body
            ok = mesh_post(c, "/v1/noise/mesh", ply("element face 1", binary), "ok.ply", {})
            assert ok.status_code == 200, ok.text[:300]


def npy_with_header(header: str) -> bytes:
    text = header.encode("latin-1")
    text += b" " * (-(len(text) + 11) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + len(text).to_bytes(2, "little") + text + bytes(12)


LEAKS = ("object at 0x", "<ast.", "Traceback", "Error:")


def test_problem_details_are_in_our_words(server, a):
    evil = "{'descr': f(), 'fortran_order': False, 'shape': (1, 3), }"
    bodies = {
        "npy header with a call": npy_with_header(evil),
        "npy header not a dict": npy_with_header("[1, 2, 3]"),
    }
    with httpx.Client(base_url=server.url, timeout=60, headers=a) as c:
        for case, data in bodies.items():
            r = c.post("/v1/noise/points", files={"points": ("p.npy", data)})
            detail = assert_problem(r, 422, "points")["detail"]
            assert not any(leak in detail for leak in LEAKS), (case, detail)
            r = c.post(
                "/v1/noise/points", content=data, headers={"content-type": "application/x-npy"}
            )
            detail = assert_problem(r, 422, "points")["detail"]
            assert not any(leak in detail for leak in LEAKS), (case, detail)
        meshes = {
            "glTF nodes not a list": (b'{"asset": {"version": "2.0"}, "nodes": 5}', "m.gltf"),
            "GLB truncated": (b"glTF\x02\x00\x00\x00\xff\xff\x00\x00JSON", "m.glb"),
            "STL garbage": (b"solid x\nfacet normal 0 0 banana\n", "m.stl"),
            "PLY list count past uchar": (ply("element face 1")[:-8] + b"300 0 1 2\n", "m.ply"),
        }
        for case, (data, name) in meshes.items():
            r = mesh_post(c, "/v1/noise/mesh", data, name, {})
            detail = assert_problem(r, 422, "mesh")["detail"]
            assert not any(leak in detail for leak in LEAKS), (case, detail)
            assert detail.startswith("mesh: "), (case, detail)
        buf = io.BytesIO()
        np.save(buf, np.zeros((1, 3), np.float32))
        good = c.post("/v1/noise/points", files={"points": ("p.npy", buf.getvalue())})
        assert good.status_code == 200, good.text[:300]

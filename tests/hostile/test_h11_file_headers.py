"""Issue 24 item 4: headers built from a file's data. Object names go into
`X-Gabortex-Mesh-Changes` and `X-Gabortex-Atlas`: a name outside latin-1, one holding CR,
LF or NUL, or one 70,000 characters long still gets its answer (200, or a job's 202 whose
job is there to fetch), the header ASCII, percent-encoded and bounded with a cut marker."""

from __future__ import annotations

import base64
import json
import struct
import urllib.parse

import httpx
import numpy as np
from hostile_helpers import Probe, record

CHANGES = "x-gabortex-mesh-changes"
ATLAS = "x-gabortex-atlas"
LIMIT = 1024  # service.answers.headers.MAX_HEADER_CHARS


def obj_file(names: list[str]) -> bytes:
    """One triangle per object, no UVs (the bake unwraps each and names it)."""
    lines, k = [], 0
    for name in names:
        lines += [f"o {name}", "v 0 0 0", "v 1 0 0", "v 0 1 0", f"f {k + 1} {k + 2} {k + 3}"]
        k += 3
    return ("\n".join(lines) + "\n").encode("utf-8")


def gltf_file(name: str) -> bytes:
    """A glTF with one triangle whose node and mesh are called `name` (any characters)."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes()
    idx = np.array([0, 1, 2], np.uint16).tobytes() + b"\0\0"
    blob = pos + idx
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [
            {
                "byteLength": len(blob),
                "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode(),
            }
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36},
            {"buffer": 0, "byteOffset": 36, "byteLength": 6},
        ],
        "accessors": [
            {
                "bufferView": 0,
                "componentType": 5126,
                "count": 3,
                "type": "VEC3",
                "min": [0, 0, 0],
                "max": [1, 1, 0],
            },
            {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"},
        ],
        "meshes": [{"name": name, "primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "nodes": [{"name": name, "mesh": 0}],
        "scenes": [{"nodes": [0]}],
        "scene": 0,
    }
    return json.dumps(doc).encode()


def bake(c: httpx.Client, mesh: bytes, filename: str, **params) -> httpx.Response:
    body = {"resolution": 16, **params}
    files = {"mesh": (filename, mesh)}
    return c.post("/v1/bake", files=files, data={"params": json.dumps(body)})


def assert_header_safe(value: str) -> None:
    assert all(0x20 <= ord(ch) < 0x7F for ch in value), repr(value[:200])
    assert len(value) <= LIMIT, len(value)


NAMES = {
    "outside latin-1": "立方体 Würfel €",
    "CR LF NUL": "a\r\nX-Injected: 1\r\n\0b",
    "percent": "100% ok",
    "DEL": "a\x7fb",
}


def test_names_of_any_characters_are_percent_encoded(server, a):
    with (
        Probe(server, "item 4: names outside latin-1, CR/LF/NUL"),
        httpx.Client(base_url=server.url, timeout=120, headers=a) as c,
    ):
        for case, name in NAMES.items():
            r = bake(c, gltf_file(name), "named.gltf")
            assert r.status_code == 200, (case, r.status_code, r.text[:300])
            assert "x-injected" not in r.headers, case
            value = r.headers[CHANGES]
            assert_header_safe(value)
            assert urllib.parse.unquote(value) == f"uvs generated (xatlas): {name}", case


def test_a_job_whose_name_is_outside_latin_1_gets_its_202_and_its_job(server, a):
    name = NAMES["outside latin-1"]
    with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
        r = bake(c, obj_file([name]), "named.obj", **{"async": True})
        assert r.status_code == 202, r.text[:300]
        assert urllib.parse.unquote(r.headers[CHANGES]) == f"uvs generated (xatlas): {name}"
        location = r.headers["location"]
        for _ in range(600):
            status = c.get(location).json()
            if status["state"] in ("done", "failed"):
                break
        assert status["state"] == "done", status
        result = c.get(location + "/result")
        assert result.status_code == 200
        assert urllib.parse.unquote(result.headers[CHANGES]).endswith(name)
        assert c.get(location).status_code == 404  # fetched: its slot is free


def test_a_70000_character_name_makes_a_bounded_header_marked_cut(server, a):
    long = "n" * 70_000
    with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
        r = bake(c, obj_file([long, "short"]), "long.obj")
        assert r.status_code == 200, r.text[:300]
        changes = r.headers[CHANGES]
        record("item 4: a 70,000-character name", "mesh changes header", f"{len(changes)} chars")
        assert_header_safe(changes)
        assert changes.startswith("uvs generated (xatlas): nnnn")
        assert changes.endswith("...[cut]")
        atlas = r.headers[ATLAS]
        assert_header_safe(atlas)
        layout = json.loads(atlas)
        assert layout[-1] == {"cut": 2}  # neither entry fits in 1024 characters


def test_the_atlas_of_names_of_any_characters_is_ascii_json(server, a):
    names = ["Würfel\x7f", "立方体", 'q"uote\\']
    with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
        r = bake(c, obj_file(names), "three.obj")
        assert r.status_code == 200, r.text[:300]
        atlas = r.headers[ATLAS]
        assert_header_safe(atlas)
        assert [e["object"] for e in json.loads(atlas)] == names


def glb_json(glb: bytes) -> dict:
    length, kind = struct.unpack_from("<I4s", glb, 12)
    assert kind == b"JSON"
    return json.loads(glb[20 : 20 + length])


def test_a_glb_answer_keeps_the_whole_list_the_header_cut(server, a):
    long = "ü" * 70_000
    with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
        files = {"mesh": ("long.obj", obj_file([long, "short"]))}
        params = {"params": json.dumps({"resolution": 16, "format": "glb"})}
        r = c.post("/v1/bake", files=files, data=params)
        assert r.status_code == 200, r.text[:300]
        assert r.headers[CHANGES].endswith("...[cut]")
        changes = glb_json(r.content)["asset"]["extras"]["gabortex"]["mesh_changes"]
        assert changes[0] == f"uvs generated (xatlas): {long}, short"
        assert changes[1] == "uvs of 2 objects laid out in a 2 x 2 atlas"

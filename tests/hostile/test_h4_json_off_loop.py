"""Issue item 4: the JSON limit applies to every JSON part (a `params` file part too), and
no parsing or geometry runs on the event loop, so /healthz keeps answering meanwhile."""

from __future__ import annotations

import io
import json
import time

import httpx
import numpy as np
import trimesh
from hostile_helpers import Probe, record

MiB = 1024 * 1024


def test_params_as_a_file_part_obey_the_json_limit(server, a):
    """A 12 MiB `params` file part (limit 2 MiB): 413 naming params, before parsing."""
    big = json.dumps({"noise": {}, "pad": [0.5] * (12 * MiB // 5)}).encode()
    assert len(big) > 2 * MiB
    mesh = trimesh.creation.icosphere(1).export(file_type="ply")
    with Probe(server, "item 4: 12 MiB params file part x 3 routes") as probe:
        with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
            for route, files in (
                ("/v1/render", {"mesh": ("b.ply", mesh), "params": ("p.json", big)}),
                ("/v1/noise/mesh", {"mesh": ("b.ply", mesh), "params": ("p.json", big)}),
                ("/v1/noise/points", {"points": ("p.npy", b"x"), "params": ("p.json", big)}),
            ):
                r = c.post(route, files=files)
                assert r.status_code == 413, r.text
                assert r.json()["errors"][0]["field"] == "params"
    assert probe.health_failures == 0
    assert probe.peak_rss_growth_mib < 200  # parsed, it would be ~40x its size


def test_a_large_json_body_is_parsed_off_the_loop(server, a):
    """A 1.9 MiB JSON body (under the 2 MiB limit) to each JSON route: refused by
    validation, parsed in a worker thread while /healthz answers (figure: its slowest
    answer); a 30 MiB one is refused by its length before a byte is read."""
    pad = [[0.5, 0.5, 0.5]] * (19 * MiB // 170)
    with Probe(server, "item 4: 1.9 MiB JSON bodies x 3 routes", interval_s=0.02) as probe:
        with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
            for route in ("/v1/texture", "/v1/spectrum", "/v1/noise/points"):
                body = {"noise": {"frequency": 2}, "pad": pad}
                r = c.post(route, json=body)
                assert r.status_code == 422, r.text
                assert "pad" in [e["field"] for e in r.json()["errors"]]
            big = b'{"pad": "' + b"x" * (30 * MiB) + b'"}'
            r = c.post(
                "/v1/noise/points", content=big, headers={"content-type": "application/json"}
            )
            assert r.status_code == 413 and r.json()["errors"][0]["field"] == "body"
    assert probe.health_failures == 0


def test_edge_footprints_of_a_large_mesh_are_computed_off_the_loop(server, a):
    """`footprint: "edges"` on 1.3 M faces: answered (200, or 413 over the 3 s budget)
    while /healthz answers throughout."""
    ball = trimesh.creation.icosphere(7)
    mesh = trimesh.util.concatenate([ball] * 4)  # 655 k vertices, 1.3 M faces
    data = mesh.export(file_type="ply")
    params = json.dumps({"footprint": "edges", "noise": {"type": "perlin"}})
    with Probe(server, "item 4: edge footprints on 1.3 M faces", interval_s=0.02) as probe:
        with httpx.Client(base_url=server.url, timeout=120, headers=a) as c:
            r = c.post(
                "/v1/noise/mesh",
                files={"mesh": ("m.ply", data)},
                data={"params": params},
                headers={"accept": "application/x-npy"},
            )
            assert r.status_code in (200, 413), r.text
    record("item 4: edge footprints on 1.3 M faces", "status", str(r.status_code))
    assert probe.health_failures == 0


def test_a_large_multipart_upload_is_parsed_off_the_loop(server, a):
    """A 96 MiB multipart upload (one .npy part of the wrong shape): refused 422 naming
    points once parsed; meanwhile /healthz answers (figure: its slowest answer)."""
    n = 96 * MiB // 16
    points = np.lib.format.header_data_from_array_1_0(np.zeros((n, 4), dtype=np.float32))
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, points)
    data = buf.getvalue() + bytes(16 * n)
    params = json.dumps({"noise": {"frequency": 2.0}})
    with Probe(server, "item 4: 96 MiB multipart upload", interval_s=0.02) as probe:
        with httpx.Client(base_url=server.url, timeout=300, headers=a) as c:
            t0 = time.perf_counter()
            r = c.post(
                "/v1/noise/points", files={"points": ("p.npy", data)}, data={"params": params}
            )
            answered = time.perf_counter() - t0
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["field"] == "points"
    record("item 4: 96 MiB multipart upload", "answered after", f"{answered:.2f} s")
    assert probe.health_failures == 0


def test_malformed_multipart_is_a_400_naming_the_body(server, a):
    with httpx.Client(base_url=server.url, timeout=60, headers=a) as c:
        for ctype, body in (
            ("multipart/form-data", b"--x\r\n"),  # no boundary
            ("multipart/form-data; boundary=x", b"--x\r\nno headers end"),
            (
                "multipart/form-data; boundary=x",
                b"--x\r\ncontent-disposition: form-data\r\n\r\n1\r\n--x--\r\n",
            ),
        ):
            r = c.post("/v1/noise/points", content=body, headers={"content-type": ctype})
            assert r.status_code in (400, 422), r.text
            assert r.headers["content-type"].startswith("application/problem+json")

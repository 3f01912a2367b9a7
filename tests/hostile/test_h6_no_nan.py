"""Issue item 6: NaN in JSON answers. Coordinates beyond the range renders use (float32
overflows at 1e39, finite in float64) are 422s naming the field on every endpoint, and a
value that is still not finite is never written into JSON."""

from __future__ import annotations

import io
import json

import httpx
import numpy as np
from hostile_helpers import Probe
from test_h5_no_500s import assert_422, strict_json


def npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(arr))
    return buf.getvalue()


def test_coordinates_beyond_float32_are_422s_never_nan(server, a):
    """Points at 1e39 (finite in float64, not in float32) in JSON and .npy, a texture
    extent, mesh vertices and a camera there: 422 naming the field, never NaN in JSON."""
    obj = b"v 1e39 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\n"
    with Probe(server, "item 6: coordinates at 1e39") as probe:
        with httpx.Client(base_url=server.url, timeout=60, headers=a) as c:
            assert_422(c.post("/v1/noise/points", json={"points": [[1e39, 0, 0]]}), "points")
            r = c.post(
                "/v1/noise/points",
                json={"mode": "planar", "points": [[0, 1e13]]},
            )
            assert_422(r, "points")
            r = c.post(
                "/v1/noise/points",
                files={"points": ("p.npy", npy([[1e39, 0.0, 0.0]]))},
                data={"params": "{}"},
            )
            assert_422(r, "points")
            r = c.post(
                "/v1/noise/points",
                files={
                    "points": ("p.npy", npy([[0.0, 0.0, 0.0]])),
                    "footprint": ("f.npy", npy(np.full((1, 3, 2), 1e39))),
                },
            )
            assert_422(r, "footprint")
            assert_422(c.post("/v1/texture", json={"extent": [0, 0, 1e39, 1]}), "extent")
            for path in ("/v1/noise/mesh", "/v1/render", "/v1/bake"):
                r = c.post(path, files={"mesh": ("t.obj", obj)})
                assert_422(r, "mesh")
            cam = {"camera": {"position": [1e39, 0, 0], "width": 8, "height": 8}}
            r = c.post(
                "/v1/render",
                files={"mesh": ("t.obj", obj.replace(b"1e39", b"1"))},
                data={"params": json.dumps(cam)},
            )
            assert_422(r, "camera.position")
            # the largest accepted coordinates still give finite JSON values
            r = c.post("/v1/noise/points", json={"points": [[1e12, -1e12, 1e12]]})
            assert r.status_code == 200 and np.isfinite(strict_json(r.text)["values"]).all()
    assert probe.health_failures == 0

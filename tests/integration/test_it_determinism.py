"""The same request gives the same bytes: twice in a row, and across a server restart.

The restart test runs last in this file: locally it stops and starts the server process;
against GABORTEX_URL it runs GABORTEX_RESTART_CMD, or is skipped saying so.
"""

from __future__ import annotations

import hashlib
import json
import time

import pytest
from it_helpers import NOISE, NPY, decode_image, mesh_bytes, npy, rng_points, sphere

MESH = mesh_bytes(sphere(2), "ply")


def _points(client):
    files = {
        "params": (None, json.dumps({"noise": {**NOISE, "octaves": 3}}), "application/json"),
        "points": ("p.npy", npy(rng_points(500, seed=9)), NPY),
    }
    return client.post("/v1/noise/points", files=files, headers={"accept": NPY})


def _points_json(client):
    body = {"noise": NOISE, "mode": "planar", "points": rng_points(200, 2, seed=8).tolist()}
    return client.post("/v1/noise/points", json=body)


def _mesh(accept):
    def request(client):
        files = {
            "mesh": ("s.ply", MESH, "application/octet-stream"),
            "params": (None, json.dumps({"noise": NOISE, "footprint": "edges"})),
        }
        return client.post("/v1/noise/mesh", files=files, headers={"accept": accept})

    return request


def _texture(fmt):
    def request(client):
        body = {"noise": NOISE, "width": 40, "height": 24, "format": fmt, "tileable": True}
        return client.post("/v1/texture", json=body)

    return request


def _spectrum(fmt):
    def request(client):
        body = {"noise": {**NOISE, "spectrum": "anisotropic"}, "size": 17, "format": fmt}
        return client.post("/v1/spectrum", json=body)

    return request


def _render_or_bake(path: str, params: dict):
    def request(client):
        files = {
            "mesh": ("s.ply", MESH, "application/octet-stream"),
            "params": (None, json.dumps({"noise": NOISE, **params})),
        }
        return client.post(path, files=files)

    return request


REQUESTS = {
    "points-npy": _points,
    "points-json": _points_json,
    "mesh-npy": _mesh(NPY),
    "mesh-ply": _mesh("application/x-ply"),
    "mesh-glb": _mesh("model/gltf-binary"),
    "texture-png": _texture("png"),
    "texture-exr": _texture("exr"),
    "texture-tiff": _texture("tiff"),
    "spectrum-json": _spectrum("json"),
    "spectrum-png": _spectrum("png"),
    "render-png": _render_or_bake("/v1/render", {"camera": {"width": 40, "height": 30}}),
    "bake-png": _render_or_bake("/v1/bake", {"resolution": 32}),
}


# OpenImageIO stamps EXR and TIFF files with the time of writing (a DateTime attribute),
# so their bytes change from one second to the next: their pixels must still be equal.
# The fix belongs to service/encoding.image_bytes (spec.attribute("DateTime", "")); then
# test_exr_and_tiff_bytes_do_not_depend_on_the_clock passes and these go.
CLOCK_STAMPED = {"texture-exr": ".exr", "texture-tiff": ".tif"}


def digests(client, names=REQUESTS, raw_bytes=False) -> dict[str, str]:
    """sha256 of each response's bytes (of the decoded pixels for CLOCK_STAMPED ones)."""
    out = {}
    for name in names:
        r = REQUESTS[name](client)
        assert r.status_code == 200, (name, r.text[:300])
        data = r.content
        if name in CLOCK_STAMPED and not raw_bytes:
            data = decode_image(data, CLOCK_STAMPED[name])[2].tobytes()
        out[name] = hashlib.sha256(data).hexdigest()
    return out


@pytest.fixture(scope="module")
def before(client):
    return digests(client)


def test_same_request_twice_same_bytes(client, before):
    assert digests(client) == before


def test_exr_and_tiff_bytes_do_not_depend_on_the_clock(client):
    first = digests(client, CLOCK_STAMPED, raw_bytes=True)
    time.sleep(1.05 - time.time() % 1.0)  # into the next second of the wall clock
    assert digests(client, CLOCK_STAMPED, raw_bytes=True) == first


def test_restart_keeps_the_values(server, client, before):
    server.restart()  # skips with a reason when the server cannot be restarted
    assert client.get("/readyz").status_code == 200
    assert digests(client) == before

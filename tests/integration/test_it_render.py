"""POST /v1/render and /v1/bake, and the jobs they become (/v1/jobs/...), over HTTP.

A flat square z = 0, |x|, |y| <= 1, with uvs (x + 1, y + 1) / 2, viewed straight down from
z = 3, has hits and texels whose surface points are known in closed form, so the raw noise
of an EXR render or bake can be compared with /v1/noise/points at those points.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
import trimesh
from it_helpers import NOISE, NPY, assert_problem, decode_image, from_npy, npy, sphere

BEHIND_LB = os.environ.get("GABORTEX_BEHIND_LB") == "1"
RAW = {**NOISE, "filter": False}
W, H, FOV = 48, 32, 40.0
CAMERA = {"position": [0, 0, 3], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_deg": FOV}


def square() -> trimesh.Trimesh:
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float)
    uv = (v[:, :2] + 1.0) / 2.0
    visual = trimesh.visual.TextureVisuals(uv=uv)
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], visual=visual, process=False)


SQUARE_OBJ = square().export(file_type="obj").encode()
SPHERE_PLY = sphere(2).export(file_type="ply")


def post(client, path: str, params: dict, mesh=SQUARE_OBJ, name="square.obj", accept=None):
    files = {
        "mesh": (name, mesh, "application/octet-stream"),
        "params": (None, json.dumps(params), "application/json"),
    }
    headers = {"accept": accept} if accept else {}
    return client.post(path, files=files, headers=headers)


def point_values(client, points: np.ndarray) -> np.ndarray:
    files = {
        "params": (None, json.dumps({"noise": RAW, "mode": "solid"}), "application/json"),
        "points": ("p.npy", npy(points), NPY),
    }
    r = client.post("/v1/noise/points", files=files, headers={"accept": NPY})
    assert r.status_code == 200, r.text
    return from_npy(r.content)


def filtered_values(client, points, footprint, mode="solid", noise=NOISE) -> np.ndarray:
    """/v1/noise/points with footprints (filtered), normals +z in surface mode."""
    params = {"noise": noise, "mode": mode}
    files = {
        "params": (None, json.dumps(params), "application/json"),
        "points": ("p.npy", npy(points), NPY),
        "footprint": ("f.npy", npy(footprint), NPY),
    }
    if mode == "surface":
        files["normals"] = ("n.npy", npy(np.tile([0.0, 0.0, 1.0], (len(points), 1))), NPY)
    r = client.post("/v1/noise/points", files=files, headers={"accept": NPY})
    assert r.status_code == 200, r.text
    return from_npy(r.content)


def square_hits():
    """Pixel centres seen from z = 3 straight down: (inside, outside, hit points (N, 3),
    film scale s). Every ray's depth is 3, so dp/dx = 3 s x^ and dp/dy = -3 s y^."""
    s = np.tan(np.radians(FOV) / 2.0) / (H / 2.0)
    j, i = np.mgrid[0:H, 0:W]
    x = 3.0 * (i + 0.5 - W / 2) * s
    y = -3.0 * (j + 0.5 - H / 2) * s
    inside = (np.abs(x) < 0.98) & (np.abs(y) < 0.98)
    outside = (np.abs(x) > 1.02) | (np.abs(y) > 1.02)
    hits = np.column_stack([x[inside], y[inside], np.zeros(inside.sum())])
    return inside, outside, hits, s


def channels(spec, pixels) -> dict[str, np.ndarray]:
    return {name: pixels[:, :, k] for k, name in enumerate(spec.channelnames)}


@pytest.fixture(scope="module")
def exr_render(client):
    params = {"noise": RAW, "mode": "solid", "format": "exr", "camera": {**CAMERA, "width": W,
              "height": H}}  # fmt: skip
    r = post(client, "/v1/render", params)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/x-exr"
    assert set(json.loads(r.headers["x-gabortex-timings"])) >= {"ray_cast", "noise"}
    name, spec, pixels = decode_image(r.content, ".exr")
    assert name == "openexr" and (spec.width, spec.height) == (W, H)
    return channels(spec, pixels)


def test_render_exr_channels_are_the_hits(client, exr_render):
    ch = exr_render
    assert {"R", "G", "B", "A", "noise", "Z", "N.x", "N.y", "N.z"} <= set(ch)
    # film position of each pixel centre -> the hit on z = 0 seen from z = 3
    s = np.tan(np.radians(FOV) / 2.0) / (H / 2.0)
    j, i = np.mgrid[0:H, 0:W]
    x = 3.0 * (i + 0.5 - W / 2) * s
    y = -3.0 * (j + 0.5 - H / 2) * s
    inside = (np.abs(x) < 0.98) & (np.abs(y) < 0.98)
    outside = (np.abs(x) > 1.02) | (np.abs(y) > 1.02)
    assert inside.sum() > 0.5 * W * H and outside.sum() > 0
    np.testing.assert_array_equal(ch["A"][inside], 1.0)
    np.testing.assert_array_equal(ch["A"][outside], 0.0)
    np.testing.assert_allclose(ch["Z"][inside], 3.0, rtol=1e-5)
    assert np.all(np.isinf(ch["Z"][outside]))
    np.testing.assert_allclose(np.abs(ch["N.z"][inside]), 1.0, atol=1e-5)
    hits = np.column_stack([x[inside], y[inside], np.zeros(inside.sum())])
    want = point_values(client, hits)
    got = ch["noise"][inside]
    np.testing.assert_allclose(got, want, atol=1e-3 * want.std())
    np.testing.assert_array_equal(ch["noise"][outside], 0.0)


def analytic_sigma(client, noise: dict) -> float:
    """The unfiltered noise's standard deviation in solid mode, from /v1/spectrum."""
    r = client.post("/v1/spectrum", json={"noise": noise, "mode": "solid", "size": 3})
    assert r.status_code == 200, r.text
    return float(np.sqrt(r.json()["variance"]))


@pytest.fixture(scope="module")
def sphere_exr(client):
    """The float colours of the framed sphere (EXR R, G, B) the 8- and 16-bit renders encode."""
    params = {"noise": NOISE, "format": "exr", "camera": {"width": W, "height": H},
              "background": [0.0, 0.0, 1.0]}  # fmt: skip
    r = post(client, "/v1/render", params, SPHERE_PLY, "sphere.ply")
    assert r.status_code == 200, r.text
    _, spec, pixels = decode_image(r.content, ".exr")
    ch = channels(spec, pixels)
    assert ch["noise"][ch["A"] > 0].std() > 0.05  # the sphere wears noise
    return np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)


@pytest.mark.parametrize("mode", ["solid", "surface"])
def test_filtered_render_is_the_noise_filtered_with_the_pixel_footprint(client, mode):
    """Filtered (the default): each hit's value is the noise at that point filtered with
    J = 0.5 [dp/dx, dp/dy] = 1.5 s diag(1, -1) over x, y (s the film scale); the filter
    matters at this frequency (the unfiltered values differ by far more)."""
    params = {"noise": NOISE, "mode": mode, "format": "exr", "camera": {**CAMERA, "width": W,
              "height": H}}  # fmt: skip
    r = post(client, "/v1/render", params)
    assert r.status_code == 200, r.text
    ch = channels(*decode_image(r.content, ".exr")[1:])
    inside, _, hits, s = square_hits()
    jac = np.zeros((len(hits), 3, 2))
    jac[:, 0, 0], jac[:, 1, 1] = 1.5 * s, -1.5 * s
    want = filtered_values(client, hits, jac, mode)
    got = ch["noise"][inside]
    np.testing.assert_allclose(got, want, atol=1e-3 * want.std())
    raw = point_values(client, hits)
    assert np.sqrt(np.mean((raw - want) ** 2)) > 0.1 * raw.std()


def test_filtered_bake_is_the_noise_filtered_with_the_texel_footprint(client):
    """Texel (i, j) of the square is at (2u - 1, 2v - 1, 0): dP/du = 2 x^, dP/dv = 2 y^,
    so its footprint is J = 0.5 [dP/du, dP/dv] / R = diag(1, 1) / R over x, y."""
    res = 24
    params = {"noise": NOISE, "resolution": res, "format": "exr", "padding": 0}
    r = post(client, "/v1/bake", params)
    assert r.status_code == 200, r.text
    _, spec, pixels = decode_image(r.content, ".exr")
    j, i = np.mgrid[0:res, 0:res]
    u, v = (i + 0.5) / res, 1.0 - (j + 0.5) / res
    points = np.column_stack([(2 * u - 1).ravel(), (2 * v - 1).ravel(), np.zeros(res * res)])
    jac = np.zeros((len(points), 3, 2))
    jac[:, 0, 0] = jac[:, 1, 1] = 1.0 / res
    want = filtered_values(client, points, jac).reshape(res, res)
    np.testing.assert_allclose(pixels[:, :, 0], want, atol=1e-3 * want.std())
    raw = point_values(client, points).reshape(res, res)
    assert np.sqrt(np.mean((raw - want) ** 2)) > 0.1 * raw.std()


@pytest.mark.parametrize(
    ("fmt", "suffix", "oiio_name", "dtype", "top"),
    [("png", ".png", "png", "uint8", 255), ("jpeg", ".jpg", "jpeg", "uint8", 255),
     ("tiff", ".tif", "tiff", "uint16", 65535)],
)  # fmt: skip
def test_render_images(client, sphere_exr, fmt, suffix, oiio_name, dtype, top):
    """PNG and TIFF are round(clamp(colour, 0, 1) top) of the EXR's float colours, exactly;
    JPEG (lossy) the same picture within a few levels."""
    params = {"noise": NOISE, "format": fmt, "camera": {"width": W, "height": H},
              "background": [0.0, 0.0, 1.0]}  # fmt: skip
    if fmt == "jpeg":
        params["quality"] = 95
    r = post(client, "/v1/render", params, SPHERE_PLY, "sphere.ply")
    assert r.status_code == 200, r.text
    name, spec, pixels = decode_image(r.content, suffix)
    assert name == oiio_name and str(spec.format) == dtype
    assert (spec.width, spec.height, spec.nchannels) == (W, H, 3)
    got = np.round(pixels.astype(np.float64) * top)
    # in float32, as the colours are: float64 rounds a few 16-bit levels the other way
    want = np.round(np.clip(sphere_exr, 0.0, 1.0) * np.float32(top)).astype(np.float64)
    if fmt == "jpeg":
        # quality 95 moves a pixel by a few levels; 4:2:0 chroma smears the sphere's edge
        # against the blue background by more, so the bound is on the mean
        assert np.abs(got - want).mean() < 10.0
    else:
        np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(pixels[0, 0], [0.0, 0.0, 1.0], atol=0.08 if fmt == "jpeg" else 0.002)


def test_bake_exr_texels_are_the_noise_at_their_points(client):
    res = 24
    params = {"noise": RAW, "resolution": res, "format": "exr", "padding": 0}
    r = post(client, "/v1/bake", params)
    assert r.status_code == 200, r.text
    name, spec, pixels = decode_image(r.content, ".exr")
    assert name == "openexr" and (spec.width, spec.height, spec.nchannels) == (res, res, 1)
    # texel (i, j) at u = (i + 1/2) / R, v = 1 - (j + 1/2) / R: the point (2u - 1, 2v - 1, 0)
    j, i = np.mgrid[0:res, 0:res]
    u, v = (i + 0.5) / res, 1.0 - (j + 0.5) / res
    points = np.column_stack([(2 * u - 1).ravel(), (2 * v - 1).ravel(), np.zeros(res * res)])
    want = point_values(client, points).reshape(res, res)
    np.testing.assert_allclose(pixels[:, :, 0], want, atol=1e-3 * want.std())


def test_bake_png_and_glb_of_an_unwrapped_mesh(client):
    """The 16-bit PNG is the documented grey map of the EXR bake's raw texels,
    clamp(1/2 + x / (6 sigma), 0, 1), sigma the analytic one of /v1/spectrum."""
    params = {"noise": NOISE, "resolution": 32, "format": "png", "bit_depth": 16}
    r = post(client, "/v1/bake", params, SPHERE_PLY, "sphere.ply")
    assert r.status_code == 200, r.text
    name, spec, pixels = decode_image(r.content, ".png")
    assert name == "png" and str(spec.format) == "uint16" and spec.nchannels == 1
    r = post(client, "/v1/bake", {**params, "format": "exr"}, SPHERE_PLY, "sphere.ply")
    assert r.status_code == 200, r.text
    raw = decode_image(r.content, ".exr")[2][:, :, 0].astype(np.float64)
    assert raw.std() > 0.05  # charts hold noise, the rest 0
    sigma = analytic_sigma(client, NOISE)
    want = np.round(np.clip(0.5 + raw / (6.0 * sigma), 0.0, 1.0) * 65535)
    np.testing.assert_array_equal(np.round(pixels[:, :, 0] * 65535.0), want)
    r = post(client, "/v1/bake", {**params, "bit_depth": 8}, SPHERE_PLY, "sphere.ply",
             "model/gltf-binary")  # fmt: skip
    assert r.status_code == 200 and r.headers["content-type"] == "model/gltf-binary"
    scene = trimesh.load(trimesh.util.wrap_as_stream(r.content), file_type="glb")
    mesh = scene.to_geometry()
    assert len(mesh.faces) == len(sphere(2).faces)
    assert mesh.visual.uv.shape == (len(mesh.vertices), 2)
    assert 0.0 <= mesh.visual.uv.min() and mesh.visual.uv.max() <= 1.0


@pytest.mark.parametrize(
    ("path", "params", "field", "status"),
    [
        ("/v1/render", {"camera": {"fov_deg": 0}}, "camera.fov_deg", 422),
        ("/v1/render", {"camera": {"look_at": [0, 0, 0]}}, "camera.position", 422),
        ("/v1/render", {"spp": 0}, "spp", 422),
        ("/v1/render", {"format": "bmp"}, "format", 415),
        ("/v1/bake", {"resolution": 0}, "resolution", 422),
        ("/v1/bake", {"mode": "planar"}, "mode", 422),
        ("/v1/bake", {"format": "gif"}, "format", 415),
    ],
)
def test_render_and_bake_errors(client, path, params, field, status):
    assert_problem(post(client, path, params), status, field)


def test_render_and_bake_refuse_bad_meshes(client, info):
    for path in ("/v1/render", "/v1/bake"):
        small = {"resolution": 16} if path == "/v1/bake" else {}
        assert_problem(post(client, path, small, b"not a mesh", "x.ply"), 422, "mesh")
        assert_problem(post(client, path, small, SQUARE_OBJ, "x.fbx"), 415, "format")
    side = int(np.sqrt(info["limits"]["max_image_pixels"])) + 1
    r = post(client, "/v1/render", {"camera": {"width": side, "height": side}})
    assert_problem(r, 413, "camera.width")


# -- jobs ----------------------------------------------------------------------------------

# behind a balancer, jobs must live in a store every replica shares (GABORTEX_SHARED_JOBS=1:
# GABORTEX_JOB_STORE=redis://..., as in the compose lb profile)
jobs_here = pytest.mark.skipif(
    BEHIND_LB and os.environ.get("GABORTEX_SHARED_JOBS") != "1",
    reason="jobs live in one replica's memory: behind a balancer without affinity a "
    "job's follow-up requests reach the other replica",
)


def events(client, job_id: str) -> list[tuple[str, dict]]:
    """The job's server-sent events, read to the end of the stream (its `done` event)."""
    out, event = [], None
    with client.stream("GET", f"/v1/jobs/{job_id}/events") as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line.startswith("event:"):
                event = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                out.append((event, json.loads(line.split(":", 1)[1])))
    return out


@jobs_here
def test_async_render_job_gives_the_synchronous_bytes(client):
    params = {"noise": NOISE, "camera": {"width": W, "height": H}}
    sync = post(client, "/v1/render", params, SPHERE_PLY, "sphere.ply")
    assert sync.status_code == 200, sync.text
    r = post(client, "/v1/render", {**params, "async": True}, SPHERE_PLY, "sphere.ply")
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["kind"] == "render" and job["state"] in ("queued", "running", "done")
    assert r.headers["location"] == f"/v1/jobs/{job['id']}"
    stream = events(client, job["id"])
    assert stream[-1][0] == "done" and stream[-1][1]["state"] == "done"
    done = [e for e in stream if e[1]["progress"]["done"] == e[1]["progress"]["total"]]
    assert done, stream
    status = client.get(f"/v1/jobs/{job['id']}").json()
    assert status["state"] == "done" and status["result"] == f"/v1/jobs/{job['id']}/result"
    result = client.get(status["result"])
    assert result.status_code == 200 and result.headers["content-type"] == "image/png"
    assert result.content == sync.content
    # fetched results are removed once the answer is sent (with a shared job store, by the
    # replica that sent it, just after: another replica may still serve it for a moment)
    gone = client.get(status["result"])
    deadline = time.monotonic() + 5.0
    while gone.status_code == 200 and time.monotonic() < deadline:
        time.sleep(0.05)
        gone = client.get(status["result"])
    assert_problem(gone, 404)
    assert_problem(client.get(f"/v1/jobs/{job['id']}"), 404)


def wait_running(client, job_id: str) -> None:
    """Follow the job's event stream until it reports `running` (its worker is taken)."""
    with client.stream("GET", f"/v1/jobs/{job_id}/events") as r:
        assert r.status_code == 200
        for line in r.iter_lines():
            if line.startswith("data:"):
                state = json.loads(line.split(":", 1)[1])["state"]
                if state == "running":
                    return
                assert state == "queued", state
    raise AssertionError(f"job {job_id} ended without running")


@jobs_here
@pytest.mark.skipif(
    BEHIND_LB,
    reason="holding every worker needs one server: behind a balancer the bake may reach "
    "another replica's free worker",
)
def test_async_bake_job_and_cancel(client, info):
    """A bake queued behind renders that hold every job worker has not started, so DELETE
    must find it queued and answer `cancelled` (the renders are checked to be still running
    after the DELETE, which is what makes the answer certain)."""
    limits = info["limits"]
    side = min(512, int(np.sqrt(limits["max_image_pixels"])))
    spp = max(1, min(64, limits["max_render_samples"] // (side * side)))
    assert limits["key_active_jobs"] > limits["job_workers"], limits
    held = {"noise": NOISE, "camera": {"width": side, "height": side}, "spp": spp, "async": True}
    blockers = []
    for _ in range(limits["job_workers"]):
        r = post(client, "/v1/render", held, SPHERE_PLY, "sphere.ply")
        assert r.status_code == 202, r.text
        blockers.append(r.json()["id"])
        wait_running(client, blockers[-1])
    try:
        r = post(client, "/v1/bake", {"noise": NOISE, "resolution": 16, "async": True})
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        assert r.json()["state"] == "queued"
        last = client.delete(f"/v1/jobs/{job_id}")
        for b in blockers:  # every worker was busy all along: the bake cannot have run
            assert client.get(f"/v1/jobs/{b}").json()["state"] == "running"
    finally:
        for b in blockers:
            client.delete(f"/v1/jobs/{b}")
    assert last.status_code == 200, last.text
    assert last.json()["id"] == job_id and last.json()["kind"] == "bake"
    assert last.json()["state"] == "cancelled"
    assert_problem(client.get(f"/v1/jobs/{job_id}"), 404)
    assert_problem(client.get(f"/v1/jobs/{job_id}/result"), 404)
    assert_problem(client.delete(f"/v1/jobs/{job_id}"), 404)


def test_unknown_job_is_a_404(client):
    assert_problem(client.get("/v1/jobs/no-such-job"), 404)
    assert_problem(client.get("/v1/jobs/no-such-job/events"), 404)

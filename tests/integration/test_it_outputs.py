"""`output` over HTTP, as a client sees it: the outputs agree with one another (the
complex noise's identities), the gradient with finite differences of the value, mesh
files and normal maps with the points' answers, and what a noise lacks is a 422."""

from __future__ import annotations

import json

import numpy as np
import pytest
from it_helpers import (
    NOISE,
    NPY,
    assert_problem,
    decode_image,
    from_npy,
    mesh_bytes,
    read_glb_attribute,
    read_ply_vertices,
    rng_points,
    sphere,
)


def points(client, pts, output, mode="solid", noise=NOISE, **arrays):
    body = {"noise": noise, "mode": mode, "points": np.asarray(pts).tolist(), "output": output}
    body.update({k: np.asarray(v).tolist() for k, v in arrays.items()})
    r = client.post("/v1/noise/points", json=body)
    assert r.status_code == 200, r.text
    return np.asarray(r.json()["values"], dtype=np.float64)


def test_the_outputs_are_one_complex_noise(client, info):
    """value = Re z, quadrature = Im z: intensity = |z|, phase = arg z, and the phasor
    profiles of that phase, at the same filtered points."""
    if "phase" not in info["outputs"]["gabor"]["solid"]:
        pytest.skip("this server lists no phasor outputs for gabor noise")
    p = rng_points(400, seed=11)
    fp = np.tile(0.02 * np.eye(3)[:, :2], (400, 1, 1)).tolist()
    out = {o: points(client, p, o, footprint=fp) for o in info["outputs"]["gabor"]["solid"]}
    re, im = out["value"], out["quadrature"]
    np.testing.assert_allclose(out["intensity"] ** 2, re**2 + im**2, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(out["phase"], np.arctan2(im, re), atol=1e-5)
    np.testing.assert_allclose(out["sine"], np.sin(out["phase"]), atol=1e-5)
    np.testing.assert_allclose(out["sawtooth"], out["phase"] / np.pi, atol=1e-6)
    assert set(np.unique(out["square"])) <= {-1.0, 1.0}
    clear = np.abs(np.sin(out["phase"])) > 1e-3
    np.testing.assert_array_equal(out["square"][clear], np.sign(np.sin(out["phase"]))[clear])
    assert out["gradient"].shape == (400, 3)


def test_the_gradient_is_the_values_slope(client):
    """Central differences of the unfiltered value over HTTP against the gradient output,
    in solid mode (3 components) and planar mode (2). Kernels are cut where they fall to
    `truncation` of their peak, a jump that a difference across it would read as a huge
    slope (at t = 0.05, 7 of these 50 points lie that close to some kernel's edge); at 1e-6 the
    jumps are below the differences' own error."""
    noise = {**NOISE, "filter": False, "truncation": 1e-6}
    h = 1e-3
    for dim, mode in ((3, "solid"), (2, "planar")):
        p = rng_points(50, dim, seed=12)
        grad = points(client, p, "gradient", mode=mode, noise=noise)
        assert grad.shape == (50, dim)
        for k in range(dim):
            step = np.zeros(dim)
            step[k] = h
            up = points(client, p + step, "value", mode=mode, noise=noise)
            down = points(client, p - step, "value", mode=mode, noise=noise)
            fd = (up - down) / (2 * h)
            scale = np.abs(grad[:, k]).max()
            np.testing.assert_allclose(grad[:, k], fd, atol=0.02 * scale)


def test_mesh_files_carry_the_points_answers(client):
    """A sphere's PLY and GLB answers hold the values that /v1/noise/points gives at its
    vertices: `phase` and `_PHASE`, and the solid gradient as gradient_x/_y/_z."""
    mesh = sphere(1)
    data = mesh_bytes(mesh, "ply")
    params = {"noise": NOISE, "mode": "solid"}

    def post(output, accept):
        r = client.post(
            "/v1/noise/mesh",
            files={"mesh": ("s.ply", data)},
            data={"params": json.dumps({**params, "output": output})},
            headers={"accept": accept},
        )
        assert r.status_code == 200, r.text
        return r.content

    vert = read_ply_vertices(post("phase", "application/x-ply"))
    xyz = np.column_stack([vert["x"], vert["y"], vert["z"]]).astype(np.float64)
    want = points(client, xyz, "phase")
    np.testing.assert_allclose(vert["phase"], want, atol=1e-6)
    vert = read_ply_vertices(post("gradient", "application/x-ply"))
    got = np.column_stack([vert["gradient_x"], vert["gradient_y"], vert["gradient_z"]])
    want = points(client, xyz, "gradient")
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4 * np.abs(want).max())
    glb = post("phase", "model/gltf-binary")
    assert read_glb_attribute(glb, "_PHASE").shape == (len(mesh.vertices),)
    values = from_npy(post("intensity", NPY))
    assert values.shape == (len(mesh.vertices),) and (values >= 0).all()


def test_a_normal_map_beside_its_texture(client):
    """The PNG normal map decodes to normalize(-s dn/dx, -s dn/dy, 1) of the gradient
    EXR (x right, y up the image: -v), within 8-bit steps."""
    body = {"noise": NOISE, "width": 32, "height": 24, "extent": [0, 0, 2, 1.5]}
    r = client.post("/v1/texture", json={**body, "format": "exr", "output": "gradient"})
    assert r.status_code == 200, r.text
    _, spec, grad = decode_image(r.content, ".exr")
    assert list(spec.channelnames) == ["gradient.u", "gradient.v"]
    s = 0.02
    r = client.post("/v1/texture", json={**body, "output": "normal", "strength": s})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    _, spec, rgb = decode_image(r.content, ".png")
    assert spec.nchannels == 3
    n = np.stack([-s * grad[..., 0], s * grad[..., 1], np.ones(grad.shape[:2])], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    assert np.abs(rgb - (0.5 + 0.5 * n)).max() <= 0.5 / 255 + 1e-6


def test_outputs_a_noise_lacks_are_refused(client, info):
    lacking = {
        kind: [o for o in ("phase", "gradient") if o not in modes["solid"]]
        for kind, modes in info["outputs"].items()
    }
    # what /v1/info says is what the server does: gabor noise has both, some type lacks one
    assert lacking.get("gabor") == [] and any(lacking.values()), lacking
    for kind, missing in lacking.items():
        for output in missing:
            r = client.post(
                "/v1/noise/points",
                json={"noise": {"type": kind}, "points": [[0, 0, 0]], "output": output},
            )
            assert_problem(r, 422, "output")
    r = client.post("/v1/texture", json={"width": 4, "height": 4, "strength": 1.0})
    assert_problem(r, 422, "strength")
    r = client.post("/v1/noise/points", json={"points": [[0, 0, 0]], "output": "normal"})
    assert_problem(r, 422, "output")

"""POST /v1/noise/mesh: per-vertex values for every allowed format, meshes back, errors."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import trimesh
from svc_helpers import app_client, assert_problem, from_npy

from warp_kernels import GaborNoise

NOISE = {"frequency": 2.0, "impulses": 8.0, "seed": 3}


def tilted_plane(n: int = 6):
    """A triangulated square in a tilted plane: every vertex normal is exactly R @ z."""
    u, v = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    flat = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, 0.3)])
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.array(
        [[np.cos(0.3), 0, np.sin(0.3)], [0, 1, 0], [-np.sin(0.3), 0, np.cos(0.3)]]
    )
    faces = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            faces += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    mesh = trimesh.Trimesh(flat @ rot.T, np.array(faces), process=False)
    return mesh, rot @ np.array([0.0, 0.0, 1.0])


def export(mesh, fmt: str) -> bytes:
    data = mesh.export(file_type=fmt)
    return data.encode() if isinstance(data, str) else data


def reparse_mesh(data: bytes, fmt: str):
    """The mesh at the file's own vertices for this upload (trimesh, unprocessed); an STL's
    corners welded by equal position, in order of first appearance (a plain dict: the
    obvious reference for the service's vectorised weld)."""
    loaded = trimesh.load(io.BytesIO(data), file_type=fmt, process=False)
    if isinstance(loaded, trimesh.Scene):
        loaded = list(loaded.dump())[0]
    if fmt == "stl":
        first = {}
        corners = [
            first.setdefault(tuple(p), len(first))
            for p in np.asarray(loaded.vertices)[np.asarray(loaded.faces)].reshape(-1, 3)
        ]
        faces = np.reshape(corners, (-1, 3))
        loaded = trimesh.Trimesh(np.array(list(first)), faces, process=False)
    return loaded


def reparse(data: bytes, fmt: str) -> np.ndarray:
    """The file's own vertices for this upload (see `reparse_mesh`)."""
    return np.asarray(reparse_mesh(data, fmt).vertices, dtype=np.float64)


def half_mean_edges(mesh) -> np.ndarray:
    """(V,) half the mean length of the distinct edges at each vertex: the "edges" radius."""
    edges, lengths = mesh.edges_unique, mesh.edges_unique_length
    total = np.bincount(edges.ravel(), np.repeat(lengths, 2), minlength=len(mesh.vertices))
    return 0.5 * total / np.bincount(edges.ravel(), minlength=len(mesh.vertices))


def tangent_footprints(normals, radius) -> np.ndarray:
    """(V, 3, 2) footprints spanning each vertex's tangent plane, 1-sigma radius (V,).

    Any orthonormal tangent pair gives the same filter (J J^T = r^2 (I - n n^T)).
    """
    normals = np.asarray(normals, dtype=np.float64)
    axis = np.eye(3)[np.argmin(np.abs(normals), axis=1)]  # the least parallel axis
    t1 = np.cross(normals, axis)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    return np.stack([t1, t2], axis=2) * np.asarray(radius, dtype=np.float64).reshape(-1, 1, 1)


def random_normals(n: int, seed: int = 9) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def post_mesh(client, data, name, params=None, accept=None, **fields):
    form = {"params": json.dumps(params)} if params is not None else {}
    form.update(fields)
    headers = {"accept": accept} if accept else {}
    return client.post("/v1/noise/mesh", files={"mesh": (name, data)}, data=form, headers=headers)


@pytest.mark.parametrize("fmt", ["obj", "ply", "stl", "off", "glb"])
def test_surface_values_at_vertices_for_every_format(client, device, fmt):
    """Unfiltered surface noise at a point equals solid noise whatever the normal (the slice
    plane passes through the point, Sec. 2), so only filtered values show that the service
    uses the mesh's normals: each vertex filtered over its edges ("edges") must equal the
    core given the plane's true normal and tangent footprints, and wrong normals would move
    the values by far more than the tolerance."""
    mesh, normal = tilted_plane()
    data = export(mesh, fmt)
    loaded = reparse_mesh(data, fmt)
    verts = np.asarray(loaded.vertices, dtype=np.float64)
    nrm = np.tile(normal, (len(verts), 1))
    g = GaborNoise(**NOISE)
    r = post_mesh(client, data, f"model.{fmt}", {"noise": NOISE, "mode": "surface"})
    assert r.status_code == 200, r.text
    got = np.float32(r.json()["values"])
    want = g.evaluate(verts, normals=nrm, mode="surface", device=device)
    assert got.shape == (len(verts),)
    np.testing.assert_allclose(got, want, atol=2e-5)
    assert got.std() > 0.05

    params = {"noise": NOISE, "mode": "surface", "footprint": "edges"}
    r = post_mesh(client, data, f"model.{fmt}", params)
    assert r.status_code == 200, r.text
    got = np.float32(r.json()["values"])
    radius = half_mean_edges(loaded)
    want = g.evaluate(
        verts, normals=nrm, footprint=tangent_footprints(nrm, radius), mode="surface", device=device
    )
    np.testing.assert_allclose(got, want, atol=2e-5)
    wrong = random_normals(len(verts))
    moved = g.evaluate(
        verts,
        normals=wrong,
        footprint=tangent_footprints(wrong, radius),
        mode="surface",
        device=device,
    )
    sigma = np.sqrt(g.variance("surface"))
    assert np.sqrt(np.mean((moved - want) ** 2)) > 0.1 * sigma


def test_solid_mode_npy_and_format_field(client, device):
    mesh = trimesh.creation.icosphere(1)
    data = export(mesh, "ply")
    r = post_mesh(
        client,
        data,
        "upload.bin",
        {"noise": NOISE, "mode": "solid"},
        accept="application/x-npy",
        format="ply",
    )
    assert r.status_code == 200, r.text
    want = GaborNoise(**NOISE).evaluate(reparse(data, "ply"), device=device)
    np.testing.assert_array_equal(from_npy(r.content), want)


def test_ply_and_glb_back_carry_values_and_colours(client):
    mesh, _ = tilted_plane()
    data = export(mesh, "ply")
    params = {"noise": NOISE, "mode": "surface"}
    values = np.float32(post_mesh(client, data, "m.ply", params).json()["values"])
    sigma = np.sqrt(GaborNoise(**NOISE).variance("surface"))
    grey = np.round(np.clip(0.5 + values / (6 * sigma), 0, 1) * 255).astype(np.uint8)

    r = post_mesh(client, data, "m.ply", params, accept="application/x-ply")
    assert r.status_code == 200 and r.headers["content-type"] == "application/x-ply"
    back = trimesh.load(io.BytesIO(r.content), file_type="ply", process=False)
    raw = back.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(raw["noise"].astype(np.float32), values)
    np.testing.assert_array_equal(raw["red"], grey)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-6)
    assert "x-gabortex-mesh-changes" not in r.headers  # nothing was changed

    r = post_mesh(client, data, "m.ply", params, accept="model/gltf-binary")
    assert r.status_code == 200 and r.headers["content-type"] == "model/gltf-binary"
    scene = trimesh.load(io.BytesIO(r.content), file_type="glb", process=False)
    geom = list(scene.geometry.values())[0]
    np.testing.assert_array_equal(
        geom.vertex_attributes["_NOISE"].ravel().astype(np.float32), values
    )
    # COLOR_0 is linear RGB (glTF): the sRGB grey decoded (IEC 61966-2-1)
    g = np.clip(0.5 + values / (6 * sigma), 0, 1)
    linear = np.where(g <= 0.04045, g / 12.92, ((g + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(geom.visual.vertex_colors[:, 0] / 255.0, linear, atol=0.6 / 255)
    assert len(geom.faces) == len(mesh.faces)
    # the PLY was +z up: the GLB (+y up) turns it at its root node
    assert "written as +y" in r.headers["x-gabortex-mesh-changes"]
    world = scene.graph[scene.graph.nodes_geometry[0]][0]
    np.testing.assert_allclose(world[:3, :3], [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-12)


def tangent_footprint(normal, radius):
    """Footprints (V, 3, 2) spanning the tangent plane of one normal, 1-sigma radius (V,)."""
    t1 = np.cross(normal, [0.0, 0.0, 1.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(normal, t1)
    return np.stack([t1, t2], axis=1)[None] * np.asarray(radius).reshape(-1, 1, 1)


def test_vertex_footprints_filter_over_the_surface(client, device):
    mesh, normal = tilted_plane(8)
    data = export(mesh, "ply")
    verts = reparse(data, "ply")
    nrm = np.tile(normal, (len(verts), 1))
    noise = {**NOISE, "frequency": 6.0}
    g = GaborNoise(**noise)

    r = post_mesh(client, data, "m.ply", {"noise": noise, "mode": "surface", "footprint": 0.05})
    assert r.status_code == 200, r.text
    want = g.evaluate(
        verts,
        normals=nrm,
        footprint=tangent_footprint(normal, np.full(64, 0.05)),
        mode="surface",
        device=device,
    )
    np.testing.assert_allclose(np.float32(r.json()["values"]), want, atol=2e-5)

    r = post_mesh(client, data, "m.ply", {"noise": noise, "footprint": "edges"})
    assert r.status_code == 200, r.text
    edges, lengths = mesh.edges_unique, mesh.edges_unique_length
    total = np.bincount(edges.ravel(), np.repeat(lengths, 2), minlength=64)
    mean = total / np.bincount(edges.ravel(), minlength=64)
    want = g.evaluate(
        verts,
        normals=nrm,
        footprint=tangent_footprint(normal, 0.5 * mean),
        mode="surface",
        device=device,
    )
    got = np.float32(r.json()["values"])
    np.testing.assert_allclose(got, want, atol=2e-5)
    point = g.evaluate(verts, normals=nrm, mode="surface", device=device)
    assert got.std() < 0.5 * point.std()  # detail finer than the edges is averaged away

    pc = export(trimesh.PointCloud(verts), "ply")
    r = post_mesh(client, pc, "c.ply", {"mode": "solid", "footprint": 0.1})
    assert_problem(r, 422, "footprint")
    assert_problem(post_mesh(client, data, "m.ply", {"footprint": -1}), 422, "footprint")


def test_point_cloud_ply_works_in_solid_mode_only(client, device):
    pts = np.random.default_rng(2).uniform(-1, 1, (50, 3))
    data = export(trimesh.PointCloud(pts), "ply")
    r = post_mesh(client, data, "cloud.ply", {"noise": NOISE, "mode": "solid"})
    assert r.status_code == 200, r.text
    want = GaborNoise(**NOISE).evaluate(reparse(data, "ply"), device=device)
    np.testing.assert_array_equal(np.float32(r.json()["values"]), want)
    r = post_mesh(client, data, "cloud.ply", {"noise": NOISE, "mode": "surface"})
    assert_problem(r, 422, "mode")
    r = post_mesh(
        client, data, "cloud.ply", {"noise": NOISE, "mode": "solid"}, accept="application/x-ply"
    )
    assert r.status_code == 200
    back = trimesh.load(io.BytesIO(r.content), file_type="ply", process=False)
    assert len(back.vertices) == 50


@pytest.mark.parametrize(
    ("data", "name", "status", "field"),
    [
        (b"solid x\n", "m.fbx", 415, "format"),
        (b"solid x\n", "noextension", 415, "format"),
        (b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n", "m.ply", 422, "mesh"),
        (b"v 0 0 0\nv 1 0 0\nf 1 2 9\n", "m.obj", 422, "mesh"),
        (b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "m.obj", 422, "mesh"),
        (b"glTF\x02\x00\x00\x00broken", "m.glb", 422, "mesh"),
        (b"", "m.stl", 422, "mesh"),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n", "m.off", 422, "mesh"),
    ],
)
def test_bad_meshes_are_problems(client, data, name, status, field):
    assert_problem(post_mesh(client, data, name), status, field)


def test_bad_requests_and_limits():
    mesh, _ = tilted_plane(6)  # 36 vertices, 50 faces
    data = export(mesh, "ply")
    with app_client(max_vertices=30) as c:
        assert_problem(post_mesh(c, data, "m.ply"), 413, "mesh")
    with app_client(max_faces=40) as c:
        assert_problem(post_mesh(c, data, "m.ply"), 413, "mesh")
        # JSON names a stored mesh; it cannot carry a file
        r = c.post("/v1/noise/mesh", json={"mesh": "x"})
        assert_problem(r, 422, "mesh")
        r = c.post("/v1/noise/mesh", content=b"x", headers={"content-type": "text/plain"})
        assert_problem(r, 415, "content-type")
        r = c.post("/v1/noise/mesh", data={"params": "{}"}, files={"other": ("a", b"x")})
        assert_problem(r, 422, "mesh")
        r = post_mesh(c, data, "m.ply", {"noise": {"frequency": 0}})
        assert_problem(r, 422, "noise.frequency")
        r = post_mesh(c, data, "m.ply", {"mode": "planar"})
        assert_problem(r, 422, "mode")
        small, normal = tilted_plane(4)
        r = post_mesh(c, export(small, "obj"), "m.obj", {"noise": NOISE})
        assert r.status_code == 200  # and it keeps serving


def test_mesh_upload_parts_in_memory(client, device):
    """Mesh bodies are split in place (`npy_body.split_multipart`): `params` as a file part
    reads as the field does, the mesh must be a file part (422), a body of more parts than
    the form has fields is a 413 naming the body, and one without a boundary a 400."""
    mesh = trimesh.creation.icosphere(1)
    data = export(mesh, "ply")
    params = json.dumps({"noise": NOISE, "mode": "solid"}).encode()
    want = GaborNoise(**NOISE).evaluate(reparse(data, "ply"), device=device)
    r = client.post(
        "/v1/noise/mesh",
        files={"mesh": ("m.ply", data), "params": ("p.json", params)},
        headers={"accept": "application/x-npy"},
    )
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(from_npy(r.content), want)
    r = client.post(
        "/v1/noise/mesh", data={"mesh": "v 0 0 0", "format": "obj"}, files={"x": ("x", b"1")}
    )
    assert_problem(r, 422, "mesh")
    extra = {f"x{k}": "1" for k in range(6)}
    r = client.post("/v1/noise/mesh", files={"mesh": ("m.ply", data)}, data=extra)
    assert_problem(r, 413, "body")
    body = b'--b0\r\ncontent-disposition: form-data; name="mesh"; filename="m.ply"\r\n\r\n'
    r = client.post(  # no boundary named
        "/v1/noise/mesh", content=body + data, headers={"content-type": "multipart/form-data"}
    )
    assert_problem(r, 400, "body")

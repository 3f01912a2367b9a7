"""POST /v1/noise/mesh with real OBJ, PLY, STL, OFF and GLB files, values and meshes back."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import trimesh
from it_helpers import (
    NOISE,
    NPY,
    area_weighted_normals,
    assert_problem,
    from_npy,
    half_mean_edges,
    mesh_bytes,
    read_glb_attribute,
    read_ply_vertices,
    sphere,
    tangent_footprints,
)

MIME = {"obj": "text/plain", "ply": "application/octet-stream", "stl": "model/stl"}


def post_mesh(client, data: bytes, filename: str, params: dict | None = None, accept=NPY):
    files = {"mesh": (filename, data, MIME.get(filename.rsplit(".", 1)[-1], "application/x"))}
    if params is not None:
        files["params"] = (None, json.dumps(params), "application/json")
    return client.post("/v1/noise/mesh", files=files, headers={"accept": accept})


def point_values(
    client, points: np.ndarray, mode="solid", normals=None, footprint=None
) -> np.ndarray:
    body = {"noise": NOISE, "mode": mode, "points": points.tolist()}
    if normals is not None:
        body["normals"] = normals.tolist()
    if footprint is not None:
        body["footprint"] = footprint.tolist()
    r = client.post("/v1/noise/points", json=body)
    assert r.status_code == 200, r.text
    return np.asarray(r.json()["values"], dtype=np.float32)


@pytest.fixture(scope="module")
def mesh():
    return sphere(2)  # 162 vertices, 320 faces


@pytest.mark.parametrize("fmt", ["obj", "ply", "off", "glb"])
def test_solid_values_at_vertices_equal_point_values(client, mesh, fmt):
    r = post_mesh(client, mesh_bytes(mesh, fmt), f"sphere.{fmt}", {"noise": NOISE, "mode": "solid"})
    assert r.status_code == 200, r.text
    got = from_npy(r.content)
    assert got.shape == (len(mesh.vertices),)
    # the file's own vertex coordinates (OBJ and OFF round them to text)
    loaded = trimesh.load(io.BytesIO(mesh_bytes(mesh, fmt)), file_type=fmt, process=False)
    if isinstance(loaded, trimesh.Scene):
        loaded = loaded.to_geometry()
    np.testing.assert_allclose(loaded.vertices, mesh.vertices, atol=1e-6)
    want = point_values(client, np.asarray(loaded.vertices))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6 * np.abs(want).max())


def test_stl_triangle_soup(client, mesh):
    """STL repeats each vertex per face: the service welds equal positions, one value per
    position in order of first appearance, equal to the point values there."""
    r = post_mesh(client, mesh_bytes(mesh, "stl"), "sphere.stl", {"noise": NOISE, "mode": "solid"})
    assert r.status_code == 200, r.text
    assert "welded" in r.headers["x-gabortex-mesh-changes"]
    got = from_npy(r.content)
    soup = np.float32(mesh.vertices[mesh.faces].reshape(-1, 3))  # STL stores float32
    first = {}
    for p in map(tuple, soup):
        first.setdefault(p, len(first))
    welded = np.array(list(first), dtype=np.float64)
    assert got.shape == (len(mesh.vertices),) == (len(welded),)
    np.testing.assert_allclose(got, point_values(client, welded), rtol=1e-5, atol=1e-5)


def test_surface_mode_uses_the_mesh_normals(client, mesh):
    """Unfiltered surface noise at a point equals solid noise whatever the normal (the slice
    plane passes through the point, Sec. 2), so only filtered values tell the normals apart:
    each vertex filtered over its edges must equal the point values given the mesh's own
    area-weighted normals and tangent footprints, and random normals must move them."""
    params = {"noise": NOISE, "mode": "surface", "footprint": "edges"}
    r = post_mesh(client, mesh_bytes(mesh, "ply"), "sphere.ply", params)
    assert r.status_code == 200, r.text
    got = from_npy(r.content)
    verts = np.asarray(mesh.vertices)
    normals = area_weighted_normals(verts, mesh.faces)
    radius = half_mean_edges(mesh)
    want = point_values(client, verts, "surface", normals, tangent_footprints(normals, radius))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6 * np.abs(want).max())
    wrong = np.random.default_rng(9).normal(size=verts.shape)
    wrong /= np.linalg.norm(wrong, axis=1, keepdims=True)
    moved = point_values(client, verts, "surface", wrong, tangent_footprints(wrong, radius))
    sigma = point_values(client, verts).std()  # the unfiltered noise's spread
    assert np.sqrt(np.mean((moved - want) ** 2)) > 0.1 * sigma


def test_format_field_overrides_the_file_name(client, mesh):
    a = post_mesh(client, mesh_bytes(mesh, "ply"), "sphere.ply", {"noise": NOISE})
    files = {
        "mesh": ("upload.bin", mesh_bytes(mesh, "ply"), "application/octet-stream"),
        "format": (None, "ply"),
        "params": (None, json.dumps({"noise": NOISE})),
    }
    b = client.post("/v1/noise/mesh", files=files, headers={"accept": NPY})
    assert a.status_code == b.status_code == 200, b.text
    assert a.content == b.content


def test_ply_back_carries_the_values(client, mesh):
    r0 = post_mesh(client, mesh_bytes(mesh, "obj"), "sphere.obj", {"noise": NOISE})
    r = post_mesh(
        client, mesh_bytes(mesh, "obj"), "sphere.obj", {"noise": NOISE}, "application/x-ply"
    )
    assert r.status_code == 200 and r.headers["content-type"] == "application/x-ply"
    vert = read_ply_vertices(r.content)
    assert len(vert) == len(mesh.vertices)
    np.testing.assert_array_equal(vert["noise"], from_npy(r0.content))
    # OBJ is +y up, PLY +z up: the answer is turned (x, y, z) -> (x, -z, y) and says so
    x, y, z = np.asarray(mesh.vertices).T
    np.testing.assert_allclose(
        np.column_stack([vert["x"], vert["y"], vert["z"]]), np.column_stack([x, -z, y]), atol=1e-6
    )
    assert "+y written as +z" in r.headers["x-gabortex-mesh-changes"]
    # grey colours rise with the value
    assert np.all(np.diff(vert["red"][np.argsort(vert["noise"])].astype(int)) >= 0)


def test_glb_back_carries_the_values(client, mesh):
    r0 = post_mesh(client, mesh_bytes(mesh, "glb"), "sphere.glb", {"noise": NOISE})
    r = post_mesh(
        client, mesh_bytes(mesh, "glb"), "sphere.glb", {"noise": NOISE}, "model/gltf-binary"
    )
    assert r.status_code == 200 and r.headers["content-type"] == "model/gltf-binary"
    values = read_glb_attribute(r.content, "_NOISE")
    np.testing.assert_array_equal(values, from_npy(r0.content))
    colors = read_glb_attribute(r.content, "COLOR_0")
    assert colors.shape == (len(mesh.vertices), 4) and np.all(colors[:, 3] == 1.0)
    # linear RGB, as glTF defines COLOR_0: the grey map decoded from sRGB rises with values
    assert np.all(np.diff(colors[np.argsort(values), 0]) >= 0)
    assert colors[:, 0].min() >= 0.0 and colors[:, 0].max() <= 1.0


def test_point_cloud_ply_in_solid_mode(client, mesh):
    cloud = trimesh.PointCloud(mesh.vertices)
    data = mesh_bytes(cloud, "ply")
    r = post_mesh(client, data, "cloud.ply", {"noise": NOISE, "mode": "solid"})
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(
        from_npy(r.content), point_values(client, np.asarray(mesh.vertices)), rtol=1e-5, atol=1e-6
    )
    assert_problem(post_mesh(client, data, "cloud.ply", {"noise": NOISE}), 422, "mode")


def test_mesh_errors(client, mesh, info):
    assert_problem(post_mesh(client, b"solid nonsense\x00\x01", "bad.stl"), 422, "mesh")
    assert_problem(post_mesh(client, b"", "empty.obj"), 422, "mesh")
    assert_problem(post_mesh(client, mesh_bytes(mesh, "obj"), "sphere.fbx"), 415, "format")
    assert_problem(
        post_mesh(client, mesh_bytes(mesh, "obj"), "s.obj", {"noise": {"impulses": -2}}),
        422,
        "noise.impulses",
    )
    # a JSON body names a stored mesh (mesh_id); it cannot carry the file
    r = client.post("/v1/noise/mesh", json={"mesh": "sphere"})
    assert_problem(r, 422, "mesh")
    r = client.post("/v1/noise/mesh", content=b"sphere", headers={"content-type": "text/plain"})
    assert_problem(r, 415, "content-type")
    limit = info["limits"]["max_vertices"]
    if limit > 200_000:
        pytest.skip(f"max_vertices={limit}: too large a mesh to send in a test")
    big = trimesh.PointCloud(np.random.default_rng(0).uniform(-1, 1, (limit + 1, 3)))
    assert_problem(post_mesh(client, mesh_bytes(big, "ply"), "big.ply"), 413, "mesh")

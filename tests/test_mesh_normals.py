"""Smooth vertex normals on the device (`warp_kernels.mesh.smooth_normals`) against the
numpy computation the service used before (`Scene.split_normals` / `render_mesh`), on the
fixture files, with degenerate faces and vertices on no face; and the same bits on every
run (no float atomics), which is what makes a render answered as a job equal to the same
render answered at once.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh
import warp as wp

import warp_kernels
from service import meshio
from service.bodies import meshes
from warp_kernels import GaborNoise, mesh, render
from warp_kernels.camera import frame_mesh
from warp_kernels.mesh import RayMesh

FIXTURES = os.path.join(os.path.dirname(__file__), "fixtures")


def _cuda() -> bool:
    warp_kernels._runtime.init()
    return wp.is_cuda_available()


DEVICES = [
    "cpu",
    pytest.param("cuda:0", marks=pytest.mark.skipif(not _cuda(), reason="no CUDA device")),
]


def read(name: str) -> bytes:
    with open(os.path.join(FIXTURES, name), "rb") as f:
        return f.read()


def without_obj_normals(name: str) -> bytes:
    """An OBJ fixture with its `vn` lines and the corners' normal indices dropped (UVs
    kept: split vertices at the seams share their file vertex's group)."""
    lines = []
    for line in read(name).decode().splitlines():
        if line.startswith("vn "):
            continue
        if line.startswith("f "):
            line = "f " + " ".join("/".join(c.split("/")[:2]) for c in line.split()[1:])
        lines.append(line)
    return "\n".join(lines).encode()


def split_into_two_objects(name: str) -> bytes:
    """An OBJ fixture's faces as two objects over the same `v` lines: the file vertices
    where they meet belong to both (smoothed apart, once per object)."""
    lines = read(name).decode().splitlines()
    faces = [k for k, line in enumerate(lines) if line.startswith("f ")]
    half = faces[len(faces) // 2]
    out = [line for line in lines if not line.startswith(("o ", "g "))]
    at = out.index(lines[faces[0]])
    out.insert(out.index(lines[half]), "o second")
    out.insert(at, "o first")
    return "\n".join(out).encode()


# files without their own normals (the device makes them), one or several objects
FILES = {
    "blender/cylinder.stl": (lambda: read("blender/cylinder.stl"), "stl"),
    "blender/two_objects_shared.obj, no vn": (
        lambda: without_obj_normals("blender/two_objects_shared.obj"),
        "obj",
    ),
    "blender/suzanne.obj, no vn": (lambda: without_obj_normals("blender/suzanne.obj"), "obj"),
    "vtk/nut.ply": (lambda: read("vtk/nut.ply"), "ply"),
    "vtk/nut.obj as two objects": (lambda: split_into_two_objects("vtk/nut.obj"), "obj"),
    "vtk/ant.ply": (lambda: read("vtk/ant.ply"), "ply"),
    "vtk/globe.gltf": (lambda: read("vtk/globe.gltf"), "gltf"),
    "vtk/two_actors.gltf": (lambda: read("vtk/two_actors.gltf"), "gltf"),
}


def assert_float32_of(got: np.ndarray, want: np.ndarray) -> None:
    """got (float32) is want (float64) rounded to float32: the same float64 operations in
    the same order (the mesh module is compiled without fused multiply-adds), rounded."""
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_array_equal(got, want.astype(np.float32))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("name", FILES)
def test_device_normals_are_the_numpy_normals_of_the_fixtures(name, device):
    """read_mesh(device_normals=True) + checked_mesh on a device give the normals of the
    numpy path (render_mesh with normals) rounded to float32, to the bit."""
    make, fmt = FILES[name]
    data = make()
    host = meshes.read_mesh(data, fmt, 10**7, 10**7)
    lazy = meshes.read_mesh(data, fmt, 10**7, 10**7, device_normals=True)
    assert lazy.normals is None and lazy.normal_groups is not None
    np.testing.assert_array_equal(lazy.vertices, host.vertices)
    _, _, normals, _ = meshes.checked_mesh(lazy, device)
    assert isinstance(normals, wp.array) and str(normals.device) == device
    assert_float32_of(normals.numpy(), host.normals)
    # and the kernel's numpy twin is the scene's computation
    ref = mesh.smooth_normals_reference(lazy.vertices, lazy.faces, lazy.normal_groups)
    np.testing.assert_allclose(ref, host.normals, rtol=0, atol=1e-15)


def test_several_objects_sharing_file_vertices_are_smoothed_apart():
    """Two OBJ objects over the same `v` lines: their groups differ (no smoothing across
    objects), and within an object the split vertices of a file vertex share one."""
    scene = meshio.read_mesh(split_into_two_objects("vtk/nut.obj"), "obj")
    faced = [o for o in scene.objects if len(o.triangles)]
    assert len(faced) == 2
    assert len(np.intersect1d(faced[0].vertex, faced[1].vertex)) > 0
    groups = scene.normal_groups()
    first = groups[: len(faced[0].vertex)]
    second = groups[len(faced[0].vertex) :]
    assert len(np.intersect1d(first, second)) == 0
    for o, g in zip(faced, (first, second), strict=True):
        pairs = np.unique(np.column_stack([o.vertex, g]), axis=0)
        assert len(pairs) == len(np.unique(o.vertex)) == len(np.unique(g))


def degenerate_mesh():
    """An icosphere plus: a zero-area face (a repeated corner), a face of three collinear
    points, three vertices on no face, and a vertex only on degenerate faces."""
    sphere = trimesh.creation.icosphere(2)
    v = np.asarray(sphere.vertices, dtype=np.float64)
    f = np.asarray(sphere.faces, dtype=np.int64)
    n = len(v)
    extra = np.array(
        [[5.0, 5.0, 5.0], [6.0, 6.0, 6.0], [7.0, 7.0, 7.0], [0.0, 0.0, 9.0], [0.0, 0.0, 10.0]]
    )
    v = np.vstack([v, extra])
    degenerate = np.array([[0, 0, 1], [n + 3, n + 4, n + 3], [n, n + 1, n + 2]])
    return v, np.vstack([f, degenerate]), n


@pytest.mark.parametrize("device", DEVICES)
def test_degenerate_faces_and_vertices_on_no_face(device):
    v, f, n = degenerate_mesh()
    v = np.vstack([v, [[1.0, 2.0, 3.0]]])  # one more, on no face at all
    got = mesh.smooth_normals(v, f, device=device).numpy()
    want = mesh.smooth_normals_reference(v, f)
    assert_float32_of(got, want)
    # collinear corners (n..n+2), a vertex only on zero-area faces, one on none: +z
    for k in (n, n + 1, n + 2, n + 3, n + 4, n + 5):
        np.testing.assert_array_equal(got[k], [0.0, 0.0, 1.0])
    # the zero-area face changes nothing at the sphere's vertices 0 and 1
    sphere = mesh.smooth_normals_reference(v[:n], f[:-3])
    np.testing.assert_allclose(got[:n], sphere, rtol=0, atol=2e-7)
    # unit everywhere
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, rtol=0, atol=3e-7)


@pytest.mark.parametrize("device", DEVICES)
def test_random_groups_match_the_numpy_twin(device):
    """Arbitrary groups (several vertices summed as one, groups on no face) and faces in
    random order: the kernel is its numpy twin to float32 rounding."""
    rng = np.random.default_rng(7)
    v = rng.normal(size=(400, 3)) * [1.0, 1e-3, 1e3]  # badly scaled on purpose
    f = rng.integers(0, 400, size=(1500, 3))
    groups = rng.integers(0, 150, size=400) * 2  # odd groups are on no vertex
    got = mesh.smooth_normals(v, f, groups, device=device).numpy()
    want = mesh.smooth_normals_reference(v, f, groups)
    assert_float32_of(got, want)
    # vertices of one group share one normal
    for g in np.unique(groups)[:20]:
        rows = got[groups == g]
        assert (rows == rows[0]).all()


@pytest.mark.parametrize("device", DEVICES)
def test_the_same_bits_on_every_run(device):
    """No float atomics: a million corners' sums come out the same on every launch."""
    big = trimesh.creation.icosphere(6)  # 82 k faces
    groups = np.arange(len(big.vertices)) // 2
    first = mesh.smooth_normals(big.vertices, big.faces, groups, device=device).numpy()
    for _ in range(3):
        again = mesh.smooth_normals(big.vertices, big.faces, groups, device=device).numpy()
        assert first.tobytes() == again.tobytes()


def test_bad_groups_are_value_errors():
    v, f, _ = degenerate_mesh()
    with pytest.raises(ValueError, match="normal_groups"):
        mesh.smooth_normals(v, f, np.zeros(3, dtype=np.int64), device="cpu")
    with pytest.raises(ValueError, match="normal_groups"):
        mesh.smooth_normals(v, f, -np.ones(len(v), dtype=np.int64), device="cpu")
    with pytest.raises(ValueError, match="vertex_normals"):
        mesh.check_mesh(v, f, wp.zeros(3, dtype=wp.vec3, device="cpu"))


@pytest.mark.parametrize("device", DEVICES)
def test_a_render_is_the_same_bytes_on_every_build(device):
    """Two BVH builds, two normal computations, two renders of one mesh: the same pixels
    (the BVH builder is named per device, and nothing in the render adds floats in an
    order that depends on thread timing)."""
    sphere = trimesh.creation.icosphere(4)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    camera = frame_mesh(v, 96, 72)
    noise = GaborNoise(frequency=4.0, impulses=8.0, seed=2)
    images = []
    for _ in range(3):
        ray_mesh = RayMesh(v, f, device=device, normal_groups=np.arange(len(v)))
        result = render.render_mesh(ray_mesh, noise, camera, "surface", spp=2)
        images.append(result.rgb8().tobytes() + result.value.tobytes())
    assert images[0] == images[1] == images[2]
    # and the device normals are the numpy ones: the same render from a host array
    host = RayMesh(v, f, mesh.smooth_normals_reference(v, f), device=device)
    again = render.render_mesh(host, noise, camera, "surface", spp=2)
    assert again.rgb8().tobytes() + again.value.tobytes() == images[0]


@pytest.mark.parametrize("device", DEVICES)
def test_the_uploaded_render_mesh_is_checked_once_and_renders_as_a_fresh_one(device):
    """`meshes.ray_mesh` (the render route's decode): the mesh checked and on the device
    with its smooth normals, no BVH yet; the normals are `checked_mesh`'s to the bit, and
    rendering it (its BVH built then) gives the bytes of a RayMesh built at once from the
    file's arrays; a bad mesh is a 422 naming `mesh`."""
    from service.problems import Problem

    data = trimesh.creation.icosphere(3).export(file_type="ply")
    lazy = meshes.read_mesh(data, "ply", 10**7, 10**7, device_normals=True)
    ray_mesh = meshes.ray_mesh(lazy, device)
    assert ray_mesh.mesh is None and ray_mesh.build_seconds == 0.0
    _, _, normals, _ = meshes.checked_mesh(lazy, device)
    np.testing.assert_array_equal(ray_mesh.normals.numpy(), normals.numpy())
    np.testing.assert_array_equal(ray_mesh.vertices_np, lazy.vertices)
    camera = frame_mesh(lazy.vertices, 80, 60)
    noise = GaborNoise(frequency=4.0, impulses=8.0, seed=2)
    got = render.render_mesh(ray_mesh, noise, camera, "surface")
    assert ray_mesh.mesh is not None
    fresh = RayMesh(lazy.vertices, lazy.faces, normals, device=device)
    want = render.render_mesh(fresh, noise, camera, "surface")
    assert got.rgb8().tobytes() + got.value.tobytes() == want.rgb8().tobytes() + (
        want.value.tobytes()
    )
    assert got.mask.sum() > 1000
    lazy.faces = lazy.faces.copy()
    lazy.faces[0, 0] = len(lazy.vertices)  # past the last vertex
    with pytest.raises(Problem) as exc:
        meshes.ray_mesh(lazy, device)
    assert exc.value.status == 422 and exc.value.field == "mesh"


@pytest.mark.parametrize("device", DEVICES)
def test_a_parked_render_mesh_holds_no_device_arrays_and_renders_the_same(device):
    """`RayMesh.park` (a render that becomes a job, before it waits in the queue): its
    device arrays freed, kept on the host; rendering it puts them back and gives the bytes
    of the same mesh never parked, smooth device normals included."""
    sphere = trimesh.creation.icosphere(3)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    camera = frame_mesh(v, 80, 60)
    noise = GaborNoise(frequency=4.0, impulses=8.0, seed=2)
    kept = RayMesh(v, f, device=device, normal_groups=np.arange(len(v)), build=False)
    parked = RayMesh(v, f, device=device, normal_groups=np.arange(len(v)), build=False)
    parked.park()
    assert parked.vertices is None and parked.faces is None and parked.normals is None
    got = render.render_mesh(parked, noise, camera, "surface")
    want = render.render_mesh(kept, noise, camera, "surface")
    assert got.mask.sum() > 1000
    assert got.rgb8().tobytes() + got.value.tobytes() == want.rgb8().tobytes() + (
        want.value.tobytes()
    )
    np.testing.assert_array_equal(parked.normals.numpy(), kept.normals.numpy())


def test_check_mesh_refuses_what_the_kernels_cannot_take():
    """One min and max per array stand for the value tests: NaN, inf and coordinates past
    MAX_COORDINATE anywhere are refused, faces in any integer type (or integral floats)
    within the vertices are accepted as int32, and every other face array is refused."""
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    f = np.array([[0, 1, 2], [1, 3, 2]])
    for bad, message in (
        (np.nan, "NaN or infinite"),
        (-np.inf, "NaN or infinite"),
        (-2 * mesh.MAX_COORDINATE, "within"),
    ):
        w = v.copy()
        w[3, 1] = bad
        with pytest.raises(ValueError, match=f"^vertices: .*{message}"):
            mesh.check_mesh(w, f)
    for dtype in (np.int32, np.int64, np.uint16, np.uint64, np.float32):
        got_v, got_f, _, _ = mesh.check_mesh(v, f.astype(dtype))
        assert got_f.dtype == np.int32 and np.array_equal(got_f, f)
        assert got_v.dtype == np.float64 and np.array_equal(got_v, v)
    for faces, message in (
        (np.array([[0, 1, 4]], np.uint32), "indices must be in"),
        (np.array([[0, -1, 2]], np.int32), "indices must be in"),
        (np.array([[0, 1, 2.5]]), "integer"),
        (np.zeros((0, 3), np.int32), "at least one"),
        (np.array([[0, 1]], np.int32), "shape"),
    ):
        with pytest.raises(ValueError, match=f"^faces: .*{message}"):
            mesh.check_mesh(v, faces)
    with pytest.raises(ValueError, match="^vertices: expected shape"):
        mesh.check_mesh(v[:, :2], f)

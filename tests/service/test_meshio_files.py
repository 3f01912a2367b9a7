"""Files written by Blender 4.5's own exporters (tests/fixtures/blender, made by
tests/fixtures/make_blender_fixtures.py) read, answered and written back whole.

Every expectation comes from the file itself (its `v` lines, its PLY header, its glTF
accessors, read here with plain code or plyfile/pygltflib) or from what Blender reported
about the scene when it wrote the files (manifest.json): never from the service's reader.
"""

from __future__ import annotations

import base64
import io
import json
import os

import numpy as np
import plyfile
import pygltflib
import pytest
from svc_helpers import assert_problem, decode_image, from_npy

from service import meshio
from service.problems import Problem
from warp_kernels import GaborNoise

HERE = os.path.join(os.path.dirname(__file__), "..", "fixtures", "blender")
MANIFEST = json.load(open(os.path.join(HERE, "manifest.json")))
NOISE = {"frequency": 2.0, "impulses": 8.0, "seed": 3}
GABOR = GaborNoise(**NOISE)
FORMAT = {"ply_ascii": "ply", "stl_ascii": "stl"}
FILES = [
    (scene, name, FORMAT.get(kind, kind))
    for scene, info in MANIFEST["scenes"].items()
    for name, kind in info["files"].items()
]
NPY = "application/x-npy"
GLB = "model/gltf-binary"


def data(name: str) -> bytes:
    """A fixture's bytes: Blender's files by name, VTK's as vtk/<name>."""
    with open(
        os.path.join(HERE, "..", name) if name.startswith("vtk/") else os.path.join(HERE, name),
        "rb",
    ) as f:
        return f.read()


def post(client, route, name, params=None, accept=None, body=None):
    form = {"params": json.dumps(params)} if params is not None else {}
    headers = {"accept": accept} if accept else {}
    files = {"mesh": (name, data(name) if body is None else body)}
    return client.post(route, files=files, data=form, headers=headers)


def changes(r) -> str:
    return r.headers.get("x-gabortex-mesh-changes", "")


# -- the file's own vertices, read with the plainest code --------------------------------


def obj_vertices(name: str) -> np.ndarray:
    rows = [ln.split()[1:4] for ln in data(name).decode().splitlines() if ln.startswith("v ")]
    return np.array(rows, dtype=np.float64)


def ply_vertices(name: str) -> np.ndarray:
    v = plyfile.PlyData.read(io.BytesIO(data(name)))["vertex"].data
    return np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64)


def gltf_doc(name: str) -> pygltflib.GLTF2:
    raw = data(name)
    if name.endswith(".glb"):
        return pygltflib.GLTF2.load_from_bytes(raw)
    return pygltflib.GLTF2.gltf_from_json(raw.decode())


def gltf_world_vertices(name: str) -> tuple[np.ndarray, list[str]]:
    """Every primitive's POSITION, node by node (depth first), through the node's world
    matrix (Blender writes translation/rotation/scale); and the node names."""
    doc = gltf_doc(name)
    if name.endswith(".glb"):
        blobs = [doc.binary_blob()]
    else:
        blobs = [base64.b64decode(b.uri.split(",", 1)[1]) for b in doc.buffers]
    out, names = [], []

    def trs(node):
        if node.matrix:
            return np.array(node.matrix, float).reshape(4, 4).T  # column-major
        t = np.array(node.translation or [0, 0, 0], float)
        x, y, z, w = node.rotation or [0, 0, 0, 1]
        r = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        m = np.eye(4)
        m[:3, :3] = r * np.array(node.scale or [1, 1, 1], float)
        m[:3, 3] = t
        return m

    def visit(i, parent):
        node = doc.nodes[i]
        world = parent @ trs(node)
        if node.mesh is not None:
            names.append(node.name)
            for prim in doc.meshes[node.mesh].primitives:
                acc = doc.accessors[prim.attributes.POSITION]
                view = doc.bufferViews[acc.bufferView]
                start = (view.byteOffset or 0) + (acc.byteOffset or 0)
                blob = blobs[view.buffer or 0]
                p = np.frombuffer(blob, "<f4", acc.count * 3, start).reshape(-1, 3)
                out.append(p.astype(np.float64) @ world[:3, :3].T + world[:3, 3])
        for c in node.children or []:
            visit(c, world)

    for i in doc.scenes[doc.scene or 0].nodes:
        visit(i, np.eye(4))
    return np.concatenate(out), names


def file_vertices(name: str, fmt: str) -> np.ndarray:
    if fmt == "obj":
        return obj_vertices(name)
    if fmt == "ply":
        return ply_vertices(name)
    if fmt in ("glb", "gltf"):
        return gltf_world_vertices(name)[0]
    if fmt == "stl":  # welded by equal position, in order of first appearance
        import trimesh

        mesh = trimesh.load(io.BytesIO(data(name)), file_type="stl", process=False)
        first = {}
        for p in np.asarray(mesh.vertices)[mesh.faces].reshape(-1, 3):
            first.setdefault(tuple(p), len(first))
        return np.array(list(first))
    raise ValueError(fmt)


# -- 1, 2, 7, 8: one value per file vertex, in the file's order ---------------------------


@pytest.mark.parametrize(("scene", "name", "fmt"), FILES)
def test_one_value_per_file_vertex_in_the_files_order(client, scene, name, fmt):
    r = post(client, "/v1/noise/mesh", name, {"noise": NOISE, "mode": "solid"}, NPY)
    assert r.status_code == 200, r.text
    got = from_npy(r.content)
    verts = file_vertices(name, fmt)
    assert got.shape == (len(verts),)
    np.testing.assert_allclose(got, GABOR.evaluate(verts, device="cpu"), atol=2e-5)
    blender = sum(o["vertices"] for o in MANIFEST["scenes"][scene]["objects"])
    if fmt in ("obj", "stl"):  # these keep Blender's own vertices (PLY, glTF split seams)
        assert len(got) == blender
    if fmt == "stl":
        assert "welded" in changes(r)
    if fmt in ("obj", "ply") and any(
        o["max_face_size"] > 3 for o in MANIFEST["scenes"][scene]["objects"]
    ):
        assert "triangulated" in changes(r)


@pytest.mark.parametrize("name", ["cylinder.ply", "star.ply", "suzanne.ply", "cloud.ply"])
def test_binary_ply_decoding_equals_plyfile(name):
    """Blender's binary PLY (triangles, quads and n-gons mixed) decoded from numpy views
    equals plyfile's element-by-element reading."""
    ref = plyfile.PlyData.read(io.BytesIO(data(name)))
    scene = meshio.read_mesh(data(name), "ply")
    (obj,) = scene.objects
    v = ref["vertex"].data
    np.testing.assert_array_equal(obj.positions, np.column_stack([v["x"], v["y"], v["z"]]))
    np.testing.assert_array_equal(obj.normals, np.column_stack([v["nx"], v["ny"], v["nz"]]))
    if "face" in ref:
        lists = ref["face"].data["vertex_indices"]
        np.testing.assert_array_equal(obj.polygon_sizes, [len(f) for f in lists])
        np.testing.assert_array_equal(obj.polygon_corners, np.concatenate(lists))
        np.testing.assert_array_equal(obj.uvs, np.column_stack([v["s"], v["t"]]))


def test_binary_ply_with_mixed_lists_extra_properties_and_big_endian():
    """Random polygon sizes in random order, a property before and after the list, and
    both byte orders: the run-by-run views equal plyfile's reading."""
    rng = np.random.default_rng(4)
    n_v, n_f = 40, 300
    vert = np.empty(n_v, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("q", "u2")])
    for k in "xyz":
        vert[k] = rng.normal(size=n_v)
    vert["q"] = rng.integers(0, 9, n_v)
    sizes = rng.choice([3, 3, 3, 4, 4, 5, 7], n_f)
    sizes[100:180] = 3  # a long run too
    faces = np.empty(n_f, dtype=[("flag", "u1"), ("vertex_indices", "O"), ("w", "f8")])
    faces["flag"] = rng.integers(0, 255, n_f)
    faces["vertex_indices"] = [rng.choice(n_v, s, replace=False).astype("i4") for s in sizes]
    faces["w"] = rng.normal(size=n_f)
    for order, len_type in (("<", "u1"), (">", "u1"), ("<", "u4"), (">", "i2")):
        buf = io.BytesIO()
        plyfile.PlyData(
            [
                plyfile.PlyElement.describe(vert, "vertex"),
                plyfile.PlyElement.describe(faces, "face", len_types={"vertex_indices": len_type}),
            ],
            byte_order=order,
        ).write(buf)
        scene = meshio.read_mesh(buf.getvalue(), "ply")
        (obj,) = scene.objects
        np.testing.assert_array_equal(obj.polygon_sizes, sizes)
        np.testing.assert_array_equal(obj.polygon_corners, np.concatenate(faces["vertex_indices"]))
        np.testing.assert_array_equal(obj.positions[:, 1], vert["y"])
        assert len(obj.triangles) == int((sizes - 2).sum())
    # truncated by one byte: a 422 naming mesh, not a crash
    with pytest.raises(Problem) as info:
        meshio.read_mesh(buf.getvalue()[:-1], "ply")
    assert info.value.status == 422


def test_stl_welded_normals_are_smooth(client):
    """Welded STL corners share one vertex: surface values use area-weighted normals over
    every face at the position (computed here by loops), not one face's normal."""
    import trimesh

    mesh = trimesh.load(io.BytesIO(data("cylinder.stl")), file_type="stl", process=False)
    verts = file_vertices("cylinder.stl", "stl")
    index = {tuple(p): k for k, p in enumerate(verts)}
    normals = np.zeros_like(verts)
    for tri in np.asarray(mesh.vertices)[mesh.faces]:
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        for p in tri:
            normals[index[tuple(p)]] += n
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    r = post(client, "/v1/noise/mesh", "cylinder.stl", {"noise": NOISE}, NPY)
    assert r.status_code == 200, r.text
    want = GABOR.evaluate(verts, normals=normals, mode="surface", device="cpu")
    np.testing.assert_allclose(from_npy(r.content), want, atol=2e-5)
    # the rim vertices' normals lean out of the caps: neither the cap's nor the side's
    assert np.all(np.abs(normals[:, 2]) < 0.99) and np.all(np.abs(normals[:, 2]) > 0.01)


def test_gltf_with_embedded_buffers_reads_as_the_glb(client):
    a = post(client, "/v1/noise/mesh", "two_objects_shared.gltf", {"noise": NOISE}, NPY)
    b = post(client, "/v1/noise/mesh", "two_objects_shared.glb", {"noise": NOISE}, NPY)
    assert a.status_code == b.status_code == 200, a.text
    np.testing.assert_allclose(from_npy(a.content), from_npy(b.content), atol=1e-6)


@pytest.mark.parametrize(
    "where",
    [
        ("buffers", "scene.bin"),
        ("buffers", "file:///etc/passwd"),
        ("buffers", "https://example.com/scene.bin"),
        ("images", "texture.png"),
    ],
)
def test_gltf_external_references_are_refused(client, where):
    doc = json.loads(data("two_objects_shared.gltf"))
    key, uri = where
    if key == "images":
        doc["images"] = [{"uri": uri}]
    else:
        doc[key][0]["uri"] = uri
    r = post(client, "/v1/noise/mesh", "m.gltf", body=json.dumps(doc).encode())
    body = assert_problem(r, 422, "mesh")
    assert "external" in body["detail"]


@pytest.mark.parametrize(
    ("body", "name"),
    [
        (b'{"asset": {"version": "2.0"}, "buffers": [{"uri": "data:;base64,@@@"}]}', "m.gltf"),
        (b'{"asset": {"version": "2.0"}, "meshes": [{"primitives": [{}]}]}', "m.gltf"),
        (b"{not json", "m.gltf"),
        (
            b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\n"
            b"end_header\n\x00\x00",
            "m.ply",
        ),
        (
            b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 1\n"
            b"property list uchar int vertex_indices\nend_header\n"
            + bytes(36)
            + b"\x03"
            + bytes(4),
            "m.ply",
        ),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "m.obj"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1 2/1 3/1\n", "m.obj"),
        (b"v 0 0 0\nv 1 0 x\nv 0 1 0\nf 1 2 3\n", "m.obj"),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "m.off"),
    ],
)
def test_malformed_files_are_422_naming_mesh(client, body, name):
    assert_problem(post(client, "/v1/noise/mesh", name, body=body), 422, "mesh")


NEGATIVE_LIST = (
    b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
    b"property float y\nproperty float z\nelement face 2\nproperty list char int vertex_indices\n"
    b"end_header\n" + bytes(36) + b"\xff" + bytes(4) + b"\x03" + bytes(12)
)


@pytest.mark.parametrize(
    "name", ["cylinder.ply", "star.ply", "cylinder.stl", "star.glb", "star.obj", "cloud.ply"]
)
def test_corrupted_files_are_never_a_500(client, name):
    """Truncations and flipped bytes anywhere in real files: an answer, or a problem on
    `mesh` (422, or 413 where a corrupted count went over the limits), never a 500."""
    rng = np.random.default_rng(len(name))
    raw = data(name)
    bodies = [raw[: int(k)] for k in rng.integers(1, len(raw), 12)]
    for _ in range(24):
        b = bytearray(raw)
        for at in rng.integers(0, len(raw), 4):
            b[at] = int(rng.integers(0, 256))
        bodies.append(bytes(b))
    bodies.append(NEGATIVE_LIST)
    for body in bodies:
        r = post(client, "/v1/noise/mesh", name, {"mode": "solid"}, body=body)
        assert r.status_code in (200, 413, 422), (r.status_code, r.text)
        if r.status_code != 200:  # 413: a corrupted count over the server's limits
            assert_problem(r, r.status_code, "mesh")


# -- 3, 4, 6: UVs, objects, names, transforms kept ------------------------------------------


def glb_of(content: bytes) -> pygltflib.GLTF2:
    return pygltflib.GLTF2.load_from_bytes(content)


def accessor(doc: pygltflib.GLTF2, index: int) -> np.ndarray:
    acc = doc.accessors[index]
    view = doc.bufferViews[acc.bufferView]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc.type]
    dt = {5126: "<f4", 5125: "<u4", 5123: "<u2"}[acc.componentType]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    return np.frombuffer(doc.binary_blob(), dt, acc.count * width, start).reshape(acc.count, -1)


def test_glb_without_material_keeps_its_uvs(client):
    """Blender's UV sphere, smart-project UVs, no material: mode uv renders and the bake
    uses the file's own UVs (no xatlas, nothing reported as generated)."""
    r = post(client, "/v1/render", "sphere.glb", {"mode": "uv", "camera": {"width": 32}})
    assert r.status_code == 200, r.text
    r = post(client, "/v1/bake", "sphere.glb", {"resolution": 64}, accept=GLB)
    assert r.status_code == 200, r.text
    assert "uvs generated" not in changes(r)
    src, out = gltf_doc("sphere.glb"), glb_of(r.content)
    uv_in = accessor(src, src.meshes[0].primitives[0].attributes.TEXCOORD_0)
    uv_out = accessor(out, out.meshes[0].primitives[0].attributes.TEXCOORD_0)
    np.testing.assert_allclose(uv_out, uv_in, atol=1e-6)
    # an OBJ without vt lines: the answer says its UVs were generated
    obj = "\n".join(
        " ".join(w.split("/")[0] if i else w for i, w in enumerate(ln.split()))
        for ln in data("cylinder.obj").decode().splitlines()
        if not ln.startswith("vt")
    ).encode()
    r = post(client, "/v1/bake", "c.obj", {"resolution": 32}, body=obj)
    assert r.status_code == 200, r.text
    assert "uvs generated (xatlas): Cylinder" in changes(r)


@pytest.mark.parametrize("name", ["two_objects_shared.glb", "two_objects_two_mat.glb"])
def test_bake_gives_each_object_its_own_texels(client, name):
    """Two objects whose UVs both span [0, 1]^2: each is baked in its own atlas cell, its
    layout kept up to the reported scale and offset, no texel claimed by both, and each
    covering as much of its cell as its own UVs do of [0, 1]^2."""
    res = 128
    r = post(client, "/v1/bake", name, {"resolution": res, "format": "glb", "padding": 0})
    assert r.status_code == 200, r.text
    layout = json.loads(r.headers["x-gabortex-atlas"])
    assert [c["object"] for c in layout] == ["Crate", "Ball"]
    out, src = glb_of(r.content), gltf_doc(name)
    assert [n.name for n in out.nodes] == [n.name for n in src.nodes]
    owners = np.zeros((res, res), dtype=int)
    for cell in layout:
        mesh_out = next(m for m in out.meshes if m.name == cell["object"])
        node_in = next(n for n in src.nodes if n.name == cell["object"])
        uv_in = np.concatenate(
            [accessor(src, p.attributes.TEXCOORD_0) for p in src.meshes[node_in.mesh].primitives]
        )
        uv_out = accessor(out, mesh_out.primitives[0].attributes.TEXCOORD_0)
        # glTF's v runs down: the cell's map in glTF terms
        s, (ou, ov) = cell["scale"], cell["offset"]
        want = np.column_stack([ou + s * uv_in[:, 0], 1 - (ov + s * (1 - uv_in[:, 1]))])
        np.testing.assert_allclose(uv_out, want, atol=1e-6)
        tri = accessor(out, mesh_out.primitives[0].indices).reshape(-1, 3)
        covered = _raster(uv_out, tri, res)
        assert not (owners[covered] > 0).any()  # no texel shared with another object
        owners[covered] = 1 + layout.index(cell)
        alone = _raster(uv_in, tri, int(round(s * res)))
        assert covered.sum() == pytest.approx(alone.sum(), rel=0.15)
        assert covered.sum() > 0.2 * (s * res) ** 2  # not a sliver of the cell
    png = post(client, "/v1/bake", name, {"resolution": res, "padding": 0})
    img, _ = decode_image(png.content, "png")
    assert (img[: res // 2] != 128).mean() > 0.3  # the objects' row is not almost empty


def _raster(uv: np.ndarray, tri: np.ndarray, res: int) -> np.ndarray:
    """(res, res) texels whose centres lie in a glTF-uv triangle (rows from the top)."""
    y, x = np.mgrid[0:res, 0:res]
    centre = np.column_stack([(x.ravel() + 0.5) / res, (y.ravel() + 0.5) / res])
    hit = np.zeros(res * res, dtype=bool)
    for a, b, c in uv[tri]:
        d = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if d == 0:
            continue
        w1 = (
            (b[0] - centre[:, 0]) * (c[1] - centre[:, 1])
            - (b[1] - centre[:, 1]) * (c[0] - centre[:, 0])
        ) / d
        w2 = (
            (c[0] - centre[:, 0]) * (a[1] - centre[:, 1])
            - (c[1] - centre[:, 1]) * (a[0] - centre[:, 0])
        ) / d
        hit |= (w1 >= 0) & (w2 >= 0) & (1 - w1 - w2 >= 0)
    return hit.reshape(res, res)


def test_answers_keep_names_transforms_normals_and_uvs(client):
    """/v1/noise/mesh as GLB: the file's nodes (names, transforms), each object's
    POSITION, NORMAL and TEXCOORD_0 as they came in, `_NOISE` the per-file-vertex values."""
    name = "two_objects_shared.glb"
    values = from_npy(post(client, "/v1/noise/mesh", name, {"noise": NOISE}, NPY).content)
    r = post(client, "/v1/noise/mesh", name, {"noise": NOISE}, GLB)
    assert r.status_code == 200, r.text
    src, out = gltf_doc(name), glb_of(r.content)
    assert [n.name for n in out.nodes] == [n.name for n in src.nodes]
    start = 0
    for node_in, node_out in zip(src.nodes, out.nodes, strict=True):
        m_out = np.array(node_out.matrix or np.eye(4).ravel()).reshape(4, 4).T
        m_in = np.eye(4)
        x, y, z, w = node_in.rotation or [0, 0, 0, 1]
        m_in[:3, :3] = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        ) * np.array(node_in.scale or [1, 1, 1])
        m_in[:3, 3] = node_in.translation or [0, 0, 0]
        np.testing.assert_allclose(m_out, m_in, atol=1e-6)
        prims_in = src.meshes[node_in.mesh].primitives
        prim = out.meshes[node_out.mesh].primitives[0]
        for key in ("POSITION", "NORMAL", "TEXCOORD_0"):
            want = np.concatenate([accessor(src, getattr(p.attributes, key)) for p in prims_in])
            np.testing.assert_allclose(
                accessor(out, getattr(prim.attributes, key)), want, atol=1e-6
            )
        noise = accessor(out, prim.attributes._NOISE).ravel()
        np.testing.assert_array_equal(noise, values[start : start + len(noise)])
        start += len(noise)
    assert start == len(values)


def test_point_cloud_glb_carries_noise_and_linear_colour(client):
    r = post(client, "/v1/noise/mesh", "cloud.ply", {"noise": NOISE, "mode": "solid"}, GLB)
    assert r.status_code == 200, r.text
    doc = glb_of(r.content)
    prim = doc.meshes[0].primitives[0]
    assert prim.mode == pygltflib.POINTS and prim.indices is None
    values = accessor(doc, prim.attributes._NOISE).ravel()
    verts = ply_vertices("cloud.ply")
    np.testing.assert_allclose(values, GABOR.evaluate(verts, device="cpu"), atol=2e-5)
    colour = accessor(doc, prim.attributes.COLOR_0)
    g = np.clip(0.5 + values / (6 * np.sqrt(GABOR.variance("solid"))), 0, 1)
    linear = np.where(g <= 0.04045, g / 12.92, ((g + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(colour[:, 0], linear, atol=1e-6)
    np.testing.assert_array_equal(colour[:, 3], 1.0)


def test_ply_answer_keeps_the_files_polygons_normals_and_uvs(client):
    name = "cylinder.ply"
    r = post(client, "/v1/noise/mesh", name, {"noise": NOISE}, "application/x-ply")
    assert r.status_code == 200, r.text
    back, ref = (
        plyfile.PlyData.read(io.BytesIO(r.content)),
        plyfile.PlyData.read(io.BytesIO(data(name))),
    )
    for key in ("x", "y", "z", "nx", "ny", "nz", "s", "t"):
        np.testing.assert_allclose(back["vertex"][key], ref["vertex"][key], atol=1e-6)
    got = back["face"].data["vertex_indices"]
    want = ref["face"].data["vertex_indices"]
    assert [list(f) for f in got] == [list(f) for f in want]  # n-gons stay n-gons
    assert "triangulated" in changes(r)  # on the way in, for the noise's surface


# -- 5: concave polygons ear-clipped ---------------------------------------------------------


@pytest.mark.parametrize("name", ["star.obj", "star.ply", "star_ascii.ply", "star.glb"])
def test_concave_star_keeps_its_area(name):
    """The triangulated star prism has Blender's own area, and each cap the analytic area
    of a star polygon, n R r sin(pi / n); a fan from the first corner is larger."""
    fmt = "glb" if name.endswith(".glb") else name.rsplit(".", 1)[1]
    scene = meshio.read_mesh(data(name), fmt)
    (obj,) = scene.objects
    p = obj.positions[obj.triangles]
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    blender = MANIFEST["scenes"]["star"]
    assert area.sum() == pytest.approx(blender["objects"][0]["area"], rel=1e-5)
    star = blender["star"]
    cap = star["points"] * star["outer"] * star["inner"] * np.sin(np.pi / star["points"])
    up = 1 if fmt == "ply" else 1  # the caps' normals lie along the file's up axis
    axis = {"ply": 2, "obj": 1, "glb": 1}[fmt] * up
    caps = np.abs(cross[:, axis]) > 0.999 * np.linalg.norm(cross, axis=1)
    assert area[caps].sum() == pytest.approx(2 * cap, rel=1e-5)
    # no triangle of a cap outside the star: every triangle's centroid is inside it
    centroid = p[caps].mean(axis=1)
    other = [k for k in range(3) if k != axis]
    radius = np.linalg.norm(centroid[:, other], axis=1)
    assert radius.max() < star["outer"]


# -- 9: up axes ------------------------------------------------------------------------------


def exr_channels(content: bytes) -> dict:
    px, names = decode_image(content, "exr")
    return {n: px[:, :, i] for i, n in enumerate(names)}


@pytest.mark.parametrize(
    ("name", "up", "axis"),
    [
        ("cylinder.ply", None, "N.z"),
        ("cylinder.stl", None, "N.z"),
        ("cylinder.obj", None, "N.y"),
        ("cylinder.glb", None, "N.y"),
        ("cylinder.ply", "-z", "N.z"),
    ],
)
def test_the_automatic_camera_looks_down_the_files_up_axis(client, name, up, axis):
    """Blender's cylinder stands along the file's up axis: the automatic camera sees its
    top cap (normals +up) above its side in the image and never its bottom cap."""
    params = {"format": "exr", "camera": {"width": 48, "height": 48}}
    if up:
        params["up"] = up
    r = post(client, "/v1/render", name, params)
    assert r.status_code == 200, r.text
    ch = exr_channels(r.content)
    hit = ch["A"] > 0
    sign = -1.0 if up == "-z" else 1.0
    n_up = sign * ch[axis]
    # shading normals blend towards the rims (the file's own, or smooth ones of a weld)
    top, side = hit & (n_up > 0.9), hit & (np.abs(n_up) < 0.5)
    assert top.sum() > 20 and side.sum() > 20
    rows = np.arange(48)[:, None] * np.ones((1, 48))
    assert rows[top].mean() < rows[side].mean()
    assert not (hit & (n_up < -0.9)).any()


def test_glb_answer_as_ply_is_z_up_like_blender(client):
    """A GLB (+y up) answered as PLY is written +z up: Blender's world coordinates."""
    name = "two_objects_shared.glb"
    r = post(client, "/v1/noise/mesh", name, {"noise": NOISE}, "application/x-ply")
    assert r.status_code == 200, r.text
    assert "up +y written as +z" in changes(r)
    v = plyfile.PlyData.read(io.BytesIO(r.content))["vertex"].data
    p = np.column_stack([v["x"], v["y"], v["z"]])
    crate = MANIFEST["scenes"]["two_objects_shared"]["objects"][0]
    n_crate = len(gltf_world_vertices(name)[0]) - 240  # the ball's 240 come second
    centre = p[:n_crate].mean(axis=0)
    np.testing.assert_allclose(centre, np.array(crate["matrix_world"])[:3, 3], atol=1e-5)


def test_instanced_mesh_in_a_hierarchy_counts_once_per_instance(client):
    """A mesh used by two nodes, one under a moved parent (trimesh writes the GLB): values
    per instance, at the vertices through each node's whole chain of transforms."""
    import trimesh

    box = trimesh.creation.box()
    scene = trimesh.Scene()
    parent = trimesh.transformations.translation_matrix([0.0, 2.0, 0.0])
    child = trimesh.transformations.rotation_matrix(0.5, [0, 0, 1], [1.0, 0.0, 0.0])
    scene.add_geometry(box, geom_name="box", node_name="a")
    scene.graph.update(frame_to="parent", frame_from=scene.graph.base_frame, matrix=parent)
    scene.graph.update(frame_to="b", frame_from="parent", matrix=child, geometry="box")
    body = scene.export(file_type="glb")
    doc = pygltflib.GLTF2.load_from_bytes(body)
    assert len(doc.meshes) == 1  # one mesh, two instances
    r = post(client, "/v1/noise/mesh", "s.glb", {"noise": NOISE, "mode": "solid"}, NPY, body)
    assert r.status_code == 200, r.text
    v = np.asarray(box.vertices)
    world_b = v @ (parent @ child)[:3, :3].T + (parent @ child)[:3, 3]
    got = from_npy(r.content)
    assert got.shape == (2 * len(v),)
    both = np.concatenate([GABOR.evaluate(v, device="cpu"), GABOR.evaluate(world_b, device="cpu")])
    np.testing.assert_allclose(np.sort(got), np.sort(both), atol=2e-5)


def test_bake_object_limits(client):
    """More objects than the atlas can give a texel each, or than the server bakes: 422."""
    tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
    three = "".join(
        f"o t{k}\n{tri}f {6 * k // 2 + 1}/{6 * k // 2 + 1} {6 * k // 2 + 2}/{6 * k // 2 + 2} "
        f"{6 * k // 2 + 3}/{6 * k // 2 + 3}\n"
        for k in range(3)
    )
    r = post(client, "/v1/bake", "t.obj", {"resolution": 1}, body=three.encode())
    assert_problem(r, 422, "resolution")
    many = "".join(
        f"o t{k}\n{tri}f {3 * k + 1}/{3 * k + 1} {3 * k + 2}/{3 * k + 2} {3 * k + 3}/{3 * k + 3}\n"
        for k in range(257)
    )
    r = post(client, "/v1/bake", "m.obj", {"resolution": 64}, body=many.encode())
    assert_problem(r, 422, "mesh")


def test_job_results_say_what_reading_changed(client):
    import time

    params = {"resolution": 32, "async": True}
    r = post(client, "/v1/bake", "two_objects_shared.obj", params)
    assert r.status_code == 202, r.text
    assert "triangulated" in changes(r) and "atlas" in changes(r)
    url = r.headers["location"]
    for _ in range(600):
        status = client.get(url).json()
        if status["state"] in ("done", "failed"):
            break
        time.sleep(0.05)
    assert status["state"] == "done", status
    result = client.get(url + "/result")
    assert result.status_code == 200
    assert changes(result) == changes(r)
    assert json.loads(result.headers["x-gabortex-atlas"])[1]["object"] == "Ball"


def test_obj_relative_indices_and_mixed_corner_styles_read_alike():
    """Blender's cylinder.obj rewritten with negative (relative) indices, and with its
    first face's corners as bare `v`: the same file vertices and polygons."""
    lines = data("cylinder.obj").decode().splitlines()
    counts = {"v": 0, "vt": 0, "vn": 0}
    relative, mixed, first_face = [], [], True
    for ln in lines:
        key = ln.split(" ", 1)[0]
        if key in counts:
            counts[key] += 1
        if key != "f":
            relative.append(ln)
            mixed.append(ln)
            continue
        corners = [c.split("/") for c in ln.split()[1:]]
        rel = [
            "/".join(
                str(int(x) - counts[k] - 1) if x else "" for x, k in zip(c, counts, strict=False)
            )
            for c in corners
        ]
        relative.append("f " + " ".join(rel))
        mixed.append("f " + " ".join(c[0] for c in corners) if first_face else ln)
        first_face = False
    a = meshio.read_mesh(data("cylinder.obj"), "obj")
    b = meshio.read_mesh("\n".join(relative).encode(), "obj")
    c = meshio.read_mesh("\n".join(mixed).encode(), "obj")
    for other in (b, c):
        np.testing.assert_array_equal(other.points, a.points)
        (oa,), (ob,) = a.objects, other.objects
        np.testing.assert_array_equal(ob.polygon_sizes, oa.polygon_sizes)
        np.testing.assert_array_equal(ob.vertex[ob.polygon_corners], oa.vertex[oa.polygon_corners])
    assert b.objects[0].uvs is not None and c.objects[0].uvs is None  # a face without vt


# -- files written by VTK (pyvista's bundled meshes, VTK's writers and glTF exporter) --------

VTK = json.load(open(os.path.join(HERE, "..", "vtk", "manifest.json")))


@pytest.mark.parametrize(
    ("name", "fmt"),
    [
        ("nut.ply", "ply"),
        ("ant.ply", "ply"),
        ("nut.obj", "obj"),
        ("two_actors.gltf", "gltf"),
        ("globe.gltf", "gltf"),
    ],
)
def test_vtk_files_one_value_per_point(client, device, name, fmt):
    path = "vtk/" + name
    r = post(client, "/v1/noise/mesh", path, {"noise": NOISE, "mode": "solid"}, NPY)
    assert r.status_code == 200, r.text
    verts = file_vertices(path, fmt)
    points = VTK["files"][name]["points"]
    assert len(verts) == (sum(points) if isinstance(points, list) else points)
    got = from_npy(r.content)
    # the core on the service's device: the globe's coordinates (6.4e9) are far past
    # float32's precision (ulp 512), where CPU and CUDA arithmetic need not agree
    np.testing.assert_allclose(got, GABOR.evaluate(verts, device=device), atol=2e-5)


def test_vtk_two_actors_keep_two_objects(client):
    scene = meshio.read_mesh(data("vtk/two_actors.gltf"), "gltf")
    faced = [o for o in scene.objects if len(o.triangles)]
    assert [len(o.positions) for o in faced] == VTK["files"]["two_actors.gltf"]["points"]
    r = post(client, "/v1/bake", "vtk/two_actors.gltf", {"resolution": 32, "format": "exr"})
    assert r.status_code == 200, r.text
    assert len(json.loads(r.headers["x-gabortex-atlas"])) == 2


def test_earth_sized_model_scaled_into_noise_space(client):
    """pyvista's globe is the Earth in metres (radius 6.4e9 here); noise.transform.scale
    3e-10 brings it to about two units, for values and for a render."""
    path = "vtk/globe.gltf"
    verts = file_vertices(path, "gltf")
    assert np.abs(verts).max() > 6e9
    noise = {**NOISE, "transform": {"scale": 3e-10}}
    r = post(client, "/v1/noise/mesh", path, {"noise": noise, "mode": "solid"}, NPY)
    assert r.status_code == 200, r.text
    want = GABOR.evaluate(verts * 3e-10, device="cpu")
    np.testing.assert_allclose(from_npy(r.content), want, atol=2e-5)
    assert want.std() > 0.05
    params = {"noise": noise, "format": "exr", "camera": {"width": 32, "height": 32}}
    r = post(client, "/v1/render", path, params)
    assert r.status_code == 200, r.text
    ch = exr_channels(r.content)
    hit = ch["A"] > 0
    assert hit.mean() > 0.3 and ch["noise"][hit].std() > 0.05

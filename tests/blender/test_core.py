"""The extension's Blender-free core: its mesh files as the service reads them, the
preset's request from the schema, designer links, the camera and the problem line.

Runs without Blender (the core imports numpy only); the mesh files go through the
service's own readers, so that "what Blender sent" and "what the service saw" are
compared rather than assumed.
"""

from __future__ import annotations

import importlib.util
import json
import math
import pathlib
import sys
import urllib.parse

import httpx
import numpy as np
import pytest

from service import meshio
from service.main import create_app

ROOT = pathlib.Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("gabortex_core", ROOT / "clients/blender/core.py")
core = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = core
spec.loader.exec_module(core)


def mesh(seed=0, uvs=True):
    rng = np.random.default_rng(seed)
    positions = rng.normal(size=(7, 3)).astype(np.float32)
    normals = rng.normal(size=(7, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    triangles = np.array([[0, 1, 2], [2, 3, 4], [4, 5, 6], [6, 0, 3]], np.uint32)
    uv = rng.uniform(size=(7, 2)).astype(np.float32) if uvs else None
    return core.MeshArrays(f"m{seed}", positions, normals, triangles, uv)


def read(data, file_type):
    return meshio.read_mesh(data, file_type)


def test_ply_vertices_are_blenders_in_order():
    m = mesh()
    scene = read(core.ply_bytes(m), "ply")
    (obj,) = scene.objects
    np.testing.assert_array_equal(obj.positions[np.argsort(obj.vertex)][: len(m.positions)],
                                  m.positions)  # fmt: skip
    np.testing.assert_array_equal(scene.points, m.positions)


def test_glb_objects_keep_names_positions_and_uvs_at_the_identity():
    parts = [mesh(1), mesh(2)]
    scene = read(core.glb_bytes(parts), "glb")
    assert [o.name for o in scene.objects] == ["m1", "m2"]
    for obj, m in zip(scene.objects, parts, strict=True):
        np.testing.assert_array_equal(obj.world_from_object, np.eye(4))
        order = np.argsort(obj.vertex, kind="stable")
        np.testing.assert_allclose(obj.positions[order], m.positions, rtol=0, atol=0)
        np.testing.assert_allclose(obj.uvs[order], m.uvs, atol=1e-7)  # v up again


def test_glb_images_reads_what_the_service_writes():
    scene = read(core.glb_bytes([mesh(3)]), "glb")
    a, b = b"\x89PNG first", b"\x89PNG second, longer"
    glb = meshio.textured_glb_bytes(scene, _parts(scene), a, b)
    assert core.glb_images(glb) == {"noise": a, "normal": b}
    with pytest.raises(ValueError):
        core.glb_images(b"nope" + glb[4:])


def test_glb_meshes_read_the_uvs_and_triangles_the_service_writes():
    m = mesh(4)
    scene = read(core.glb_bytes([m]), "glb")
    glb = meshio.textured_glb_bytes(scene, _parts(scene), b"\x89PNG", None)
    (got,) = core.glb_meshes(glb)
    assert got.name == "m4" and len(got.triangles) == len(m.triangles)
    # triangle t's corners are the upload's triangle t's, UVs back in Blender's v up
    np.testing.assert_array_equal(got.positions[got.triangles], m.positions[m.triangles])
    np.testing.assert_allclose(got.uvs[got.triangles], m.uvs[m.triangles], atol=1e-7)


def test_loop_uvs_keep_the_first_triangles_uv_of_a_shared_loop():
    # a quad's two loop triangles share loops 0 and 2; a seam between them gives those
    # loops two UVs, and the first triangle's win
    loops = np.array([[0, 1, 2], [0, 2, 3]])
    corner = np.array([[[0.1, 0.1], [0.9, 0.1], [0.9, 0.9]], [[0.5, 0.5], [0.6, 0.6], [0.1, 0.9]]])
    got = core.loop_uvs(loops, corner, 5)
    np.testing.assert_allclose(got, [[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9], [0, 0]])
    with pytest.raises(ValueError, match="2 corner UV triangles for 1"):
        core.loop_uvs(loops[:1], corner, 5)


def test_udim_tiles_follow_the_bake_json():
    manifest = {"tiles": [{"udim": 1002, "file": "bake.1002.png", "normal_file": "n.1002.png"},
                          {"udim": 1001, "file": "bake.1001.png"}]}  # fmt: skip
    files = {"bake.json": json.dumps(manifest).encode(), "bake.1001.png": b"a",
             "bake.1002.png": b"b", "n.1002.png": b"c"}  # fmt: skip
    assert core.udim_tiles(files) == {"noise": {1001: b"a", 1002: b"b"}, "normal": {1002: b"c"}}
    with pytest.raises(ValueError, match="names n.1002.png"):
        core.udim_tiles({k: v for k, v in files.items() if k != "n.1002.png"})
    with pytest.raises(ValueError, match="no bake.json"):
        core.udim_tiles({"bake.1001.png": b"a"})


def _parts(scene):
    return {i: (o.positions, o.triangles, o.uvs, o.normals) for i, o in enumerate(scene.objects)}


@pytest.fixture(scope="module")
def schema():
    app = create_app()
    return app.openapi()


INFO = {"limits": {"max_impulses": 32.0, "max_octaves": 4}, "noise_types": ["gabor", "perlin"]}


def test_preset_fields_follow_the_schema_and_the_limits(schema):
    specs = {s.name: s for s in core.preset_fields(schema, INFO)}
    props = schema["components"]["schemas"]["NoiseParams"]["properties"]
    assert set(specs) == (set(props) - {"transform"}) | {"scale"}
    assert specs["impulses"].options["max"] == 32.0 < props["impulses"]["maximum"]
    assert specs["octaves"].options["max"] == 4
    assert specs["frequency"].options["default"] == props["frequency"]["default"]
    assert specs["frequency"].options["min"] == props["frequency"]["exclusiveMinimum"]
    assert specs["type"].options["items"] == ["gabor", "perlin"]
    assert specs["seed"].options["max"] == 2**31 - 1
    assert specs["direction"].kind == "vector" and specs["direction"].options["size"] == 3
    assert specs["period"].kind == specs["tile_size"].kind == "text"


def test_noise_params_send_what_differs_and_the_transform(schema):
    specs = core.preset_fields(schema, INFO)
    defaults = {s.name: s.options.get("default") for s in specs}
    assert core.noise_params(defaults, specs) == {}
    values = {**defaults, "frequency": 7.0, "direction": (0.0, 1.0, 0.0), "period": "2,3,4"}
    assert core.noise_params(values, specs) == {
        "frequency": 7.0,
        "direction": [0.0, 1.0, 0.0],
        "period": [2, 3, 4],
    }
    m = np.array([[2, 0, 0, 1], [0, 3, 0, 2], [0, 0, 4, 3], [0, 0, 0, 1]], float)
    noise = core.noise_params({**defaults, "scale": "0.5"}, specs, m)
    np.testing.assert_array_equal(
        np.array(noise["transform"]["matrix"]), np.diag([0.5] * 3 + [1]) @ m
    )
    assert core.noise_params({**defaults, "scale": "2"}, specs)["transform"] == {"scale": 2}


def test_designer_links_and_their_errors():
    state = {"noise": {"frequency": 9, "transform": {"scale": [1, 2, 3]}}, "texture": {}}
    link = "http://h:1/designer/#" + urllib.parse.urlencode({"state": json.dumps(state)})
    assert core.designer_state(link) == {"frequency": 9, "scale": "1,2,3"}
    assert core.designer_state(json.dumps(state)) == {"frequency": 9, "scale": "1,2,3"}
    for bad, why in (("http://h/designer/", "no #state"), ("{oops", "not JSON"),
                     ('{"view": {}}', "no noise")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            core.designer_state(bad)


def test_camera_looks_down_its_minus_z():
    angle = 0.3
    r = np.array([[1, 0, 0], [0, math.cos(angle), -math.sin(angle)],
                  [0, math.sin(angle), math.cos(angle)]])  # fmt: skip
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, (1, 2, 3)
    cam = core.camera_params(m, math.radians(30), 64, 48)
    np.testing.assert_allclose(np.subtract(cam["look_at"], cam["position"]), -r[:, 2])
    np.testing.assert_allclose(cam["up"], r[:, 1])
    assert cam["fov_deg"] == pytest.approx(30) and (cam["width"], cam["height"]) == (64, 48)
    wide = core.vertical_fov(1.0, "AUTO", 200, 100)
    assert math.tan(wide / 2) == pytest.approx(math.tan(0.5) / 2)
    assert core.vertical_fov(1.0, "VERTICAL", 200, 100) == 1.0


def test_display_colors_and_the_problem_line():
    c = core.display_colors(np.array([-2.0, 0.0, 2.0]))
    np.testing.assert_allclose(c[:, 0], [0, 0.5, 1]) and np.testing.assert_allclose(c[:, 3], 1)
    g = core.display_colors(np.array([[1.0, -2.0, 0.0]]))
    np.testing.assert_allclose(g[0, :3], [0.75, 0.0, 0.5])
    from gabortex_client import InvalidInputError

    err = InvalidInputError("Input should be greater than 0", status=422, title="Invalid input",
                            field="noise.frequency")  # fmt: skip
    assert (
        core.problem_text(err)
        == "422 Invalid input: noise.frequency: Input should be greater than 0"
    )


# -- the stored preview mesh -------------------------------------------------------------------


def mesh_part(request):
    """The `mesh` file of a multipart request."""
    boundary = request.headers["content-type"].split("boundary=")[1].encode()
    for part in request.content.split(b"--" + boundary):
        head, _, body = part.partition(b"\r\n\r\n")
        if b'name="mesh"' in head:
            return body.removesuffix(b"\r\n")
    raise AssertionError("no mesh part")


class MeshService:
    """The mesh routes of a service, for a mock transport: `POST /v1/meshes` keeps the
    file (or answers `store_status`), `DELETE` drops it, and `POST /v1/render` answers
    "id <id>" for a JSON body naming a kept mesh (422 naming mesh_id for one it lacks) and
    "file <bytes>" for a multipart upload. `calls` lists (method, path, how the mesh came)."""

    def __init__(self, store_status=None):
        self.store_status = store_status
        self.forgetful = False  # each copy gone by the time a render names it
        self.kept: dict[str, bytes] = {}
        self.calls: list[tuple[str, str, str]] = []

    def problem(self, status, detail, field=None, kind="about:blank"):
        body = {"type": kind, "title": "error", "status": status, "detail": detail}
        if field:
            body["errors"] = [{"field": field, "message": detail}]
        headers = {"content-type": "application/problem+json"}
        return httpx.Response(status, json=body, headers=headers)

    def __call__(self, request):
        path, method = request.url.path, request.method
        ctype = request.headers.get("content-type", "")
        how = "json" if ctype.startswith("application/json") else "form"
        self.calls.append((method, path, how if method == "POST" else ""))
        if path == "/v1/meshes" and method == "POST":
            if self.store_status == 429:
                return self.problem(429, "this key holds 16", kind="https://x.invalid/meshes-full")
            if self.store_status:
                return self.problem(self.store_status, "no")
            mesh_id = f"m{len(self.calls)}"
            self.kept[mesh_id] = mesh_part(request)
            record = dict(id=mesh_id, format="ply", size=len(self.kept[mesh_id]), vertices=3,
                          faces=1, objects=1, has_uvs=False, up="+z", created=0.0,
                          expires=60.0, ttl_s=60.0)  # fmt: skip
            return httpx.Response(201, json=record)
        if path.startswith("/v1/meshes/") and method == "DELETE":
            if self.kept.pop(path.rsplit("/", 1)[1], None) is None:
                return self.problem(404, "no such mesh")
            return httpx.Response(204)
        if path == "/v1/render":
            if how == "json":
                mesh_id = json.loads(request.content)["mesh_id"]
                if self.forgetful or mesh_id not in self.kept:
                    return self.problem(422, f"mesh_id: no stored mesh {mesh_id!r}", "mesh_id")
                return httpx.Response(200, content=f"id {mesh_id}".encode())
            return httpx.Response(200, content=b"file " + mesh_part(request))
        return self.problem(404, "Not Found")

    def stores(self):
        return sum(call[:2] == ("POST", "/v1/meshes") for call in self.calls)

    def renders(self):
        return [how for method, path, how in self.calls if path == "/v1/render"]


def preview(held, gt, data, server=("http://gt.test", "k")):
    return bytes(held.send(gt, server, data, "ply", lambda mesh, fmt: gt.render(
        mesh, mode="solid", mesh_format=fmt)))  # fmt: skip


@pytest.fixture
def service():
    from gabortex_client import Client

    fake = MeshService()
    with Client("http://gt.test", transport=httpx.MockTransport(fake), retries=1) as gt:
        yield fake, gt


def test_a_mesh_rendered_again_goes_by_its_stored_id(service):
    fake, gt = service
    held = core.StoredMeshes()
    first = preview(held, gt, b"ply A")
    assert first.startswith(b"id m") and fake.stores() == 1
    assert preview(held, gt, b"ply A") == first  # the same bytes: no second upload
    assert fake.stores() == 1 and fake.renders() == ["json", "json"]
    assert fake.kept == {first[3:].decode(): b"ply A"}
    # other bytes: the new file stored, the old copy deleted first
    second = preview(held, gt, b"ply B")
    assert second != first and fake.stores() == 2
    assert fake.kept == {second[3:].decode(): b"ply B"}
    assert ("DELETE", f"/v1/meshes/{first[3:].decode()}", "") in fake.calls
    assert held.held(("http://gt.test", "k")).id == second[3:].decode()
    # another server (or another key) holds its own copy
    other = preview(held, gt, b"ply B", server=("http://gt.test", "other key"))
    assert other != second and set(fake.kept) == {second[3:].decode(), other[3:].decode()}


def test_a_copy_gone_behind_its_back_is_stored_again_once(service):
    fake, gt = service
    held = core.StoredMeshes()
    first = preview(held, gt, b"ply A")
    fake.kept.clear()  # expired, or the service restarted
    again = preview(held, gt, b"ply A")
    assert again.startswith(b"id m") and again != first
    assert fake.stores() == 2 and fake.renders() == ["json", "json", "json"]
    # a service that loses each copy as soon as it is stored: stored again once, then
    # the render uploads the file
    fake.forgetful = True
    assert preview(held, gt, b"ply C") == b"file ply C"
    assert fake.renders()[-3:] == ["json", "json", "form"] and fake.stores() == 4


@pytest.mark.parametrize("status", [404, 405])
def test_a_service_without_the_route_is_not_asked_again(service, status):
    fake, gt = service
    fake.store_status = status
    held = core.StoredMeshes()
    assert preview(held, gt, b"ply A") == b"file ply A"
    assert preview(held, gt, b"ply B") == b"file ply B"
    assert fake.stores() == 1 and fake.renders() == ["form", "form"]
    assert held.held(("http://gt.test", "k")) is None
    # another service is asked
    fake.store_status = None
    assert preview(held, gt, b"ply B", server=("http://other.test", "k")).startswith(b"id m")


@pytest.mark.parametrize("status", [429, 413, 422, 500, 401])
def test_any_other_failure_to_store_uploads_and_tries_again_next_time(service, status):
    fake, gt = service
    fake.store_status = status
    held = core.StoredMeshes()
    assert preview(held, gt, b"ply A") == b"file ply A"
    assert fake.stores() == 1  # a full share (429) is told at once, not retried
    fake.store_status = None
    assert preview(held, gt, b"ply A").startswith(b"id m")
    assert fake.stores() == 2 and fake.renders() == ["form", "json"]


def test_a_lost_connection_while_storing_uploads_and_tries_again(service):
    import gabortex_client

    fake, gt = service
    held = core.StoredMeshes()
    real = gt.store_mesh
    gt.store_mesh = lambda *a, **k: (_ for _ in ()).throw(
        gabortex_client.TransportError("cannot connect")
    )
    assert preview(held, gt, b"ply A") == b"file ply A"
    gt.store_mesh = real
    assert preview(held, gt, b"ply A").startswith(b"id m") and fake.stores() == 1


def test_other_render_errors_are_raised_not_retried(service):
    from gabortex_client import InvalidInputError

    fake, gt = service
    held = core.StoredMeshes()
    preview(held, gt, b"ply A")

    def refused(mesh, fmt):
        raise InvalidInputError("noise.frequency: > 0", status=422, field="noise.frequency")

    with pytest.raises(InvalidInputError, match="noise.frequency"):
        held.send(gt, ("http://gt.test", "k"), b"ply A", "ply", refused)
    assert fake.stores() == 1 and held.held(("http://gt.test", "k")) is not None


def test_what_names_a_gone_mesh_and_whose_share_it_is():
    from gabortex_client import InvalidInputError, JobError, NotFoundError

    gone = InvalidInputError("mesh_id: no stored mesh", status=422, field="mesh_id")
    assert core.names_mesh_id(gone)
    listed = JobError("job j failed", status=422, errors=[{"field": "mesh_id"}])
    assert core.names_mesh_id(listed)  # a job that failed on it
    assert not core.names_mesh_id(InvalidInputError("x", status=422, field="noise.seed"))
    assert not core.names_mesh_id(NotFoundError("no such mesh", status=404, field="mesh_id"))
    assert not core.names_mesh_id(ValueError("mesh_id"))
    url, key = core.server_key("http://h:1/", "secret")
    assert url == "http://h:1" and "secret" not in key
    assert core.server_key("http://h:1", "secret") == (url, key)
    assert core.server_key("http://h:1", "other")[1] != key
    assert core.server_key("http://h:1", None) == core.server_key("http://h:1", "")

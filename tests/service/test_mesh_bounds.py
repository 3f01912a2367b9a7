"""The readers' bounds and their numpy paths: OBJ objects, groups, mixed and relative
corners; OFF and ASCII PLY over their bytes; polygons fanned or ear-clipped; a polygon's
corners, a glTF's JSON and its node forest checked; decoding stopped by its clock."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest

from service import meshio
from service.meshio import clock
from service.meshio.polygons import triangulate
from service.problems import Problem
from service.work.decoding import Decoder


def read(data: bytes, fmt: str, **kw) -> meshio.Scene:
    return meshio.read_mesh(data, fmt, **kw)


def refused(data: bytes, fmt: str, status: int = 422, **kw) -> str:
    with pytest.raises(Problem) as exc:
        read(data, fmt, **kw)
    assert exc.value.status == status and exc.value.field == "mesh", exc.value.detail
    return exc.value.detail


def test_obj_objects_and_groups_are_named_as_the_file_says():
    """`g` starts an object only before the first `o`; an unnamed `o` is object_<k>, k
    counting every object started before it (empty ones too)."""
    data = (
        b"g a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\ng b\ng c\nf 3 2 1\no\nf 1 2 3\n"
        b"o named\n  f 1//1 2//1 3//1\nvn 0 0 1\no\no\nf 1 2 3\ng z\nf 1 2 3\n"
    )
    scene = read(data, "obj")
    assert [o.name for o in scene.objects] == ["a", "c", "object_2", "named", "object_5"]
    named = scene.objects[3]
    np.testing.assert_array_equal(named.normals, [[0, 0, 1]] * 3)
    assert len(scene.objects[4].triangles) == 2  # the g after an o adds to its object


def test_obj_corners_of_mixed_forms_and_relative_indices():
    data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 1\nf 1/1 2 3/2\nf -1 -2 -3 -4\n"
    (obj,) = read(data, "obj").objects
    assert obj.uvs is None  # some corners have no vt
    np.testing.assert_array_equal(obj.vertex, [0, 1, 2, 3, 2, 0])  # (v, vt) pairs split
    np.testing.assert_array_equal(obj.polygon_sizes, [3, 4])
    # -1 is the last v line read so far (4), -4 the first
    np.testing.assert_array_equal(obj.vertex[obj.polygon_corners[3:]], [3, 2, 1, 0])


def test_obj_vt_with_one_coordinate_and_v_with_w():
    data = b"v 0 0 0 1\nv 1 0 0 1\nv 0 1 0 1\nvt 0.5\nvt 0.1 0.2 0.3\nvt 1 1\nf 1/1 2/2 3/3\n"
    (obj,) = read(data, "obj").objects
    np.testing.assert_allclose(obj.uvs, [[0.5, 0.0], [0.1, 0.2], [1.0, 1.0]])


@pytest.mark.parametrize(
    "data,words",
    [
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "at least 3 corners"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1/1/1 2 3\n", "more than three indices"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", "not an index"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf /1 2 3\n", "no vertex index"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "out of range"),
        (b"v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n", "too few numbers"),
    ],
)
def test_malformed_obj_is_a_422(data, words):
    assert words in refused(data, "obj")


def test_off_with_comments_and_face_colours():
    data = b"OFF # a comment\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2 255 0 0\n3 0 2 3\n"
    scene = read(data, "off")
    np.testing.assert_array_equal(scene.objects[0].triangles, [[0, 1, 2], [0, 2, 3]])
    assert "fewer lines" in refused(b"OFF\n4 2 0\n0 0 0\n", "off")
    assert "fewer numbers" in refused(b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n4 0 1 2\n", "off")


def test_ascii_ply_steps_over_elements_it_does_not_read():
    header = (
        b"ply\nformat ascii 1.0\nelement junk 2\nproperty float a\nproperty float b\n"
        b"element vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        b"property uchar red\nelement face 1\nproperty list uchar int vertex_indices\n"
        b"element after 1000000\nproperty float c\nend_header\n"
    )
    body = b"1 2\n3\n0 0 0 9\n1 0 0 9\n0 1 0 9\n3 0 1 2\n"  # `after` is never read
    scene = read(header + body, "ply")
    np.testing.assert_array_equal(scene.points, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert "fewer given" in refused(header.replace(b"junk 2", b"junk 9") + body, "ply")


def test_binary_ply_element_counts_are_checked_against_the_bytes():
    header = (
        b"ply\nformat binary_little_endian 1.0\nelement junk 1000000000\n"
        b"property list uchar int v\nelement vertex 3\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n"
    )
    assert "more than its" in refused(header + bytes(100), "ply")


@pytest.mark.parametrize("fmt", ["obj", "off", "ply"])
def test_a_polygon_over_the_corner_limit_is_a_422(fmt):
    n = 9
    if fmt == "obj":
        data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf " + b" ".join(b"%d" % (k % 3 + 1) for k in range(n))
    elif fmt == "off":
        data = b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n9 " + b" ".join(b"%d" % (k % 3) for k in range(n))
    else:
        data = (
            b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
            b"end_header\n0 0 0\n1 0 0\n0 1 0\n9 " + b" ".join(b"%d" % (k % 3) for k in range(n))
        )
    assert read(data, fmt, max_corners=9).triangle_count == 7
    assert "9 corners, more than the limit of 8" in refused(data, fmt, max_corners=8)


def ring(points) -> np.ndarray:
    p = np.zeros((len(points), 3))
    p[:, :2] = points
    return p


def areas(p, tris) -> np.ndarray:
    a, b, c = p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]]
    return 0.5 * np.cross(b - a, c - a)[:, 2]


def test_convex_polygons_are_fanned_and_concave_ones_keep_their_shape():
    th = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    circle = ring(np.column_stack([np.cos(th), np.sin(th)]))
    rad = np.where(np.arange(12) % 2, 1.0, 0.4)
    star = ring(np.column_stack([rad * np.cos(th), rad * np.sin(th)]))
    for p, fan in ((circle, True), (star, False)):
        tris = triangulate(p, np.array([12]), np.arange(12))
        assert len(tris) == 10
        assert (tris[:, 0] == 0).all() == fan
        x, y = p[:, 0], p[:, 1]
        polygon = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
        assert np.all(areas(p, tris) > 0)  # the file's winding kept
        assert np.isclose(areas(p, tris).sum(), polygon)


def test_rings_that_do_not_turn_once_are_fanned():
    """A pentagram turns twice around; a ring over three points again and again turns
    hundreds of times (ear clipping it costs the cube of its corners)."""
    th = np.linspace(0, 4 * np.pi, 5, endpoint=False)
    pentagram = ring(np.column_stack([np.cos(th), np.sin(th)]))
    np.testing.assert_array_equal(
        triangulate(pentagram, np.array([5]), np.arange(5)), [[0, 1, 2], [0, 2, 3], [0, 3, 4]]
    )
    three = ring([[0, 0], [1, 0], [0, 1]])
    t0 = time.perf_counter()
    tris = triangulate(three, np.array([6000]), np.arange(6000) % 3)
    assert len(tris) == 5998 and (tris[:, 0] == 0).all()
    assert time.perf_counter() - t0 < 30  # ear clipping would take about a minute


def gltf(nodes, scenes=None) -> bytes:
    doc = {
        "asset": {"version": "2.0"},
        "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "accessors": [{"componentType": 5126, "count": 3, "type": "VEC3"}],
    }
    if scenes is not None:
        doc["scenes"] = scenes
    return json.dumps(doc).encode()


@pytest.mark.parametrize(
    "nodes,scenes,words",
    [
        ([{"children": [2]}, {"children": [2]}, {"mesh": 0}], None, "nodes[1].children"),
        ([{"children": [1]}, {"children": [0], "mesh": 0}], None, "its own ancestor"),
        ([{"children": [0]}], None, "nodes[0].children"),
        ([{"children": [1]}, {"mesh": 0}], [{"nodes": [0, 1]}], "scenes[0].nodes"),
        ([{"children": [5]}], None, "does not exist"),
    ],
)
def test_a_gltf_whose_nodes_are_no_forest_is_a_422(nodes, scenes, words):
    assert words in refused(gltf(nodes, scenes), "gltf")


def test_a_tree_of_nodes_places_each_mesh_once_per_path():
    data = gltf([{"children": [1, 2]}, {"mesh": 0}, {"mesh": 0, "translation": [1, 0, 0]}])
    scene = read(data, "gltf")
    assert len(scene.objects) == 2 and scene.roots == [0]
    assert scene.nodes[0].children == [1, 2]


def test_a_gltf_json_over_its_limits_is_a_422():
    data = gltf([{"mesh": 0}])
    assert "more than the limit of 100" in refused(data, "gltf", max_json_bytes=100)
    many = gltf([{"mesh": 0} for _ in range(40)])
    assert "objects, more than the limit" in refused(many, "gltf", max_objects=2)
    # a data-URI payload does not count against the JSON limit
    doc = json.loads(data)
    doc["buffers"] = [{"byteLength": 3000, "uri": "data:;base64," + "A" * 4000}]
    assert len(read(json.dumps(doc).encode(), "gltf", max_json_bytes=len(data) + 80).points) == 3


def test_decoding_past_its_time_limit_is_a_503_and_stops():
    """A reader that would go on for ever: 503 naming mesh at the limit, and the reader
    stopped at its next checkpoint (its thread free again)."""
    stopped = []

    def endless():
        try:
            while True:
                clock.checkpoint()
                time.sleep(0.01)
        except clock.Stopped:
            stopped.append(True)
            raise

    async def run():
        decoder = Decoder(1, 0.3)
        with pytest.raises(Problem) as exc:
            await decoder.run(endless)
        assert exc.value.status == 503 and exc.value.field == "mesh"
        assert await decoder.run(lambda: 42) == 42  # the one thread is free again
        decoder.shutdown()

    asyncio.run(run())
    assert stopped == [True]

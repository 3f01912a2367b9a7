"""Each mesh count is checked once: from the headers where the format states its counts
(PLY, OFF, binary STL, glTF / GLB), else by the reader as it goes (OBJ, ASCII STL); the
limits then hold at the edge of every file, and a header that lies is still refused."""

from __future__ import annotations

import json
import os

import pytest

from service import meshio
from service.meshio import counts, gltf, obj, ply, stl_off
from service.meshio import errors as mesh_errors
from service.problems import Problem

HERE = os.path.join(os.path.dirname(__file__), "..", "fixtures", "blender")
MANIFEST = json.load(open(os.path.join(HERE, "manifest.json")))
FORMAT = {"ply_ascii": "ply", "stl_ascii": "stl"}
FILES = sorted(
    {
        (name, FORMAT.get(kind, kind))
        for info in MANIFEST["scenes"].values()
        for name, kind in info["files"].items()
    }
)
DECLARED = {"ply", "off", "glb", "gltf"}


def data(name: str) -> bytes:
    with open(os.path.join(HERE, name), "rb") as f:
        return f.read()


@pytest.fixture
def calls(monkeypatch):
    """Every check of the limits, as (module, declared)."""
    seen = []
    real = mesh_errors.check_counts

    def counting(where):
        def check(limits, vertices, faces, declared=False):
            seen.append((where, declared))
            return real(limits, vertices, faces, declared)

        return check

    for module in (counts, obj, ply, stl_off, gltf, meshio):
        if hasattr(module, "check_counts"):
            monkeypatch.setattr(module, "check_counts", counting(module.__name__))
    return seen


@pytest.mark.parametrize("name,fmt", FILES)
def test_each_count_is_checked_once(calls, name, fmt):
    raw = data(name)
    scene = meshio.read_mesh(raw, fmt)
    binary_stl = fmt == "stl" and len(raw) == 84 + 50 * int.from_bytes(raw[80:84], "little")
    header = [c for c in calls if c[0] == "service.meshio.counts"]
    readers = [c for c in calls if c[0] not in ("service.meshio.counts", "service.meshio")]
    if fmt in DECLARED or binary_stl:
        assert header == [("service.meshio.counts", True)] and readers == []
    elif fmt == "stl":  # ASCII: once, after decoding
        assert header == [] and len(readers) == 1
    else:  # OBJ: as it goes, only once over the limits
        assert header == [] and readers == []
    after = [c for c in calls if c[0] == "service.meshio"]
    assert len(after) == ("triangulated" in scene.changes)


@pytest.mark.parametrize("name,fmt", FILES)
def test_the_limits_still_hold_for_every_file(name, fmt):
    scene = meshio.read_mesh(data(name), fmt)
    vertices = len(scene.points)
    with pytest.raises(Problem) as exc:
        # STL's limit counts corners before welding: 3 per triangle
        meshio.read_mesh(data(name), fmt, max_vertices=vertices - 1)
    assert exc.value.status == 413 and exc.value.field == "mesh"
    if scene.triangle_count == 0:  # a point cloud: no face limit can be exceeded
        return
    with pytest.raises(Problem) as exc:
        meshio.read_mesh(data(name), fmt, max_faces=scene.triangle_count - 1)
    assert exc.value.status == 413 and exc.value.field == "mesh"


def test_a_ply_header_that_understates_its_faces_is_refused_after_triangulation():
    """Two quads declared as two faces make four triangles: over a limit of three."""
    ply_text = (
        b"ply\nformat ascii 1.0\nelement vertex 6\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
        b"0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\n2 1 0\n4 0 1 2 3\n4 1 4 5 2\n"
    )
    assert meshio.read_mesh(ply_text, "ply", max_faces=4).triangle_count == 4
    with pytest.raises(Problem) as exc:
        meshio.read_mesh(ply_text, "ply", max_faces=3)
    assert exc.value.status == 413 and "4 faces" in exc.value.detail


def test_an_unreadable_header_leaves_the_count_to_the_reader():
    """A PLY header the sniffer cannot read (no end_header in its first 64 KiB, comments
    before it) is counted by the reader, once."""
    comments = b"comment " + b"x" * 70_000 + b"\n"
    ply_text = (
        b"ply\nformat ascii 1.0\n" + comments + b"element vertex 3\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 1\n"
        b"property list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    )
    assert counts.declared_counts(ply_text, "ply") is None
    with pytest.raises(Problem) as exc:
        meshio.read_mesh(ply_text, "ply", max_vertices=2)
    assert exc.value.status == 413 and "3 vertices" in exc.value.detail

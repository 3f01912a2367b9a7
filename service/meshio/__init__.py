"""Mesh input and output: files as artists' tools write them, in and back out whole.

One entry to read (`read_mesh(data, file_type) -> Scene`), one writer per output format
(`ply_bytes`, `glb_bytes`, `textured_glb_bytes`). Readers per format:

- OBJ (`obj.py`): file vertices = `v` lines; objects = `o`; polygons ear-clipped.
- PLY (`ply.py`): plyfile header, numpy-view binary decoding; vertices = `vertex` elements.
- STL (`stl_off.py`, trimesh): corners welded by equal position, first appearance first.
- OFF (`stl_off.py`): vertices in order; polygons ear-clipped.
- glTF / GLB (`gltf.py`): nodes (a forest), names, transforms; data-URI buffers only.

Up axes (what each format's convention is, and what Blender's exporters write): glTF and
GLB +y (the glTF spec), OBJ +y (Blender's OBJ exporter default), PLY and STL +z
(Blender's PLY and STL exporter defaults), OFF +y. A request's `up` overrides it.

Every reading that changed the input says so in `Scene.changes`; the routes send that list
in the `X-Gabortex-Mesh-Changes` header.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from service.meshio.clock import Stopped
from service.meshio.counts import check_declared
from service.meshio.errors import Limits, MeshError, check_counts
from service.meshio.scene import AXES, MeshObject, Node, Scene, rotation_between_up
from service.meshio.writers import glb_bytes, ply_bytes, textured_glb_bytes
from service.problems import Problem

log = logging.getLogger("service")

MESH_FORMATS = ("obj", "ply", "stl", "off", "glb", "gltf")
UP = {"obj": "+y", "ply": "+z", "stl": "+z", "off": "+y", "glb": "+y", "gltf": "+y"}
CHANGES_HEADER = "X-Gabortex-Mesh-Changes"
CHANGES_DOC = {
    "description": "Present when reading or answering changed the input: a comma-separated "
    "list (triangulated, welded, uvs generated (xatlas): <objects>, up +z written as +y, ...). "
    "Characters outside printable ASCII, and %, are percent-encoded UTF-8 (RFC 3986); a value "
    "longer than 1024 characters is cut and ends in ' ...[cut]' (a GLB answer holds the whole "
    "list in asset.extras.gabortex.mesh_changes).",
    "schema": {"type": "string"},
}


def read_mesh(
    data: bytes,
    file_type: str,
    max_vertices: int = 10**8,
    max_faces: int = 10**8,
    up: str | None = None,
    *,
    max_corners: int = 1024,
    max_json_bytes: int = 2 * 1024 * 1024,
    max_objects: int = 4096,
) -> Scene:
    """The upload as a `Scene`: file vertices in the file's order, objects, hierarchy.

    data : the file's bytes; file_type : one of MESH_FORMATS (allowlisted by the caller);
    up : one of AXES, default the format's convention (`UP`); max_corners : corners of
    one polygon; max_json_bytes : a glTF's JSON, data-URI payloads aside; max_objects :
    objects of one file (a glTF's JSON objects: `gltf.parse`).
    Counts over the limits are a 413 before per-element work (`meshio.errors` says where
    each is checked); anything unreadable, or past the other bounds, is a 422 naming
    `mesh` (never a 500). Each reader is linear in its input and checks counts before it
    allocates; `clock.checkpoint` stops it when its request stops.
    """
    from service.meshio import gltf, obj, ply, stl_off

    if file_type not in MESH_FORMATS:
        raise Problem(415, f"format: unsupported mesh format {file_type!r}", field="format")
    if up is not None and up not in AXES:
        raise Problem(422, f"up: must be one of {', '.join(AXES)}", field="up")
    if not data:
        raise Problem(422, "mesh: empty upload", field="mesh")
    limits = Limits(max_vertices, max_faces, max_corners, max_json_bytes, max_objects)
    axis = up or UP[file_type]
    readers = {
        "obj": obj.read_obj,
        "ply": ply.read_ply,
        "stl": stl_off.read_stl,
        "off": stl_off.read_off,
        "glb": gltf.read_gltf,
        "gltf": gltf.read_gltf,
    }
    try:
        source = data
        if file_type in ("glb", "gltf"):  # the JSON parsed once, within its limits
            source = gltf.parse(data, file_type == "glb", limits)
        # each count is checked once: here where the headers state it, else by the reader
        counted = check_declared(limits, source, file_type)
        reader_limits = dataclasses.replace(limits, counted=counted)
        scene = readers[file_type](source, reader_limits, axis)
    except (Problem, Stopped):
        raise
    except MeshError as exc:  # "mesh: ..."
        raise Problem(422, str(exc), field=exc.field) from exc
    except Exception as exc:  # a library's own error on a malformed file: still a 422,
        # in our words (a library's text can be anything: reprs of its internals)
        log.info("mesh: %s reader failed: %s: %s", file_type, type(exc).__name__, exc)
        what = f"mesh: not a readable {file_type} file (malformed or truncated)"
        raise Problem(422, what, field="mesh") from exc
    if len(scene.points) == 0:
        raise Problem(422, "mesh: the file holds no vertices", field="mesh")
    if "triangulated" in scene.changes:  # triangles made from polygons: a count no header states
        check_counts(limits, 0, scene.triangle_count)
    if not np.isfinite(scene.points).all():
        raise Problem(422, "mesh: vertices contain NaN or infinite values", field="mesh")
    return scene


def changes_header(scene: Scene, extra=()) -> dict:
    """{X-Gabortex-Mesh-Changes: "a, b"} when reading (or answering) changed the input;
    object names in it percent-encoded, the value bounded (`answers.headers.header_text`)."""
    from service.answers.headers import header_text

    items = list(scene.changes) + [c for c in extra if c not in scene.changes]
    return {CHANGES_HEADER: header_text(", ".join(items))} if items else {}


__all__ = [
    "AXES",
    "CHANGES_DOC",
    "CHANGES_HEADER",
    "MESH_FORMATS",
    "UP",
    "MeshObject",
    "Node",
    "Scene",
    "changes_header",
    "glb_bytes",
    "ply_bytes",
    "read_mesh",
    "rotation_between_up",
    "textured_glb_bytes",
]

"""What a reader raises: `MeshError` for a file that cannot be read as it says (an
argument error naming `mesh`), and the 413 of a file over the server's limits. Each count
is checked once: from the headers where the format states its counts (`meshio.counts`),
else by the reader as it goes; triangles made from polygons once more after triangulation
(a count no header states)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.problems import Problem
from warp_kernels.args import ArgumentError


class MeshError(ArgumentError):
    """A malformed or unsupported mesh file; the message says what and where (read as
    "mesh: <message>")."""

    def __init__(self, detail: str):
        super().__init__("mesh", detail)


@dataclass(frozen=True)
class Limits:
    """The server's bounds on one upload. `counted`: the headers' counts were checked
    already (`meshio.counts`), so the reader checks vertices and faces no more."""

    max_vertices: int
    max_faces: int
    max_corners: int = 1024  # corners of one polygon (422 beyond)
    max_json_bytes: int = 2 * 1024 * 1024  # a glTF's JSON, its data-URI payloads aside
    max_objects: int = 4096  # objects (and glTF JSON objects: 16x) of one file
    counted: bool = False


def check_corners(limits: Limits, sizes, what: str) -> None:
    """422 naming `mesh` for a polygon with more corners than `limits.max_corners`
    (triangulation costs grow with a polygon's corners; no exporter writes such faces)."""
    if len(sizes) and int(sizes.max()) > limits.max_corners:
        k = int(np.argmax(sizes))
        raise MeshError(
            f"{what} {k} has {int(sizes[k])} corners, more than the limit of "
            f"{limits.max_corners} per polygon"
        )


def check_counts(limits: Limits, vertices: int, faces: int, declared: bool = False) -> None:
    """413 naming `mesh` when the counts exceed the server's limits: the one function
    every check goes through, the headers' counts (`declared`) and the readers' alike."""
    for count, limit, what in (
        (vertices, limits.max_vertices, "vertices"),
        (faces, limits.max_faces, "faces"),
    ):
        if count > limit:
            said = f"{count} {what}"
            if declared:
                said = f"the file declares {said} (instances included)"
            raise Problem(413, f"mesh: {said}, more than the limit of {limit}", field="mesh")

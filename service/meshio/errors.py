"""What a reader raises: `MeshError` for a file that cannot be read as it says (an
argument error naming `mesh`), and the 413 of a file over the server's limits. Each count
is checked once: from the headers where the format states its counts (`meshio.counts`),
else by the reader as it goes; triangles made from polygons once more after triangulation
(a count no header states)."""

from __future__ import annotations

from dataclasses import dataclass

from service.problems import Problem
from warp_kernels.args import ArgumentError


class MeshError(ArgumentError):
    """A malformed or unsupported mesh file; the message says what and where (read as
    "mesh: <message>")."""

    def __init__(self, detail: str):
        super().__init__("mesh", detail)


@dataclass(frozen=True)
class Limits:
    max_vertices: int
    max_faces: int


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

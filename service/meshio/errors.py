"""What a reader raises: `MeshError` for a file that cannot be read as it says (a 422
naming `mesh`), and the 413 of a file over the server's limits, checked from the counts a
header declares before any per-element work."""

from __future__ import annotations

from dataclasses import dataclass

from ..problems import Problem


class MeshError(ValueError):
    """A malformed or unsupported mesh file; the message says what and where."""


@dataclass(frozen=True)
class Limits:
    max_vertices: int
    max_faces: int


def check_counts(limits: Limits, vertices: int, faces: int) -> None:
    """413 naming `mesh` when the declared counts exceed the server's limits."""
    if vertices > limits.max_vertices:
        raise Problem(
            413,
            f"mesh: {vertices} vertices, more than the limit of {limits.max_vertices}",
            field="mesh",
        )
    if faces > limits.max_faces:
        raise Problem(
            413, f"mesh: {faces} faces, more than the limit of {limits.max_faces}", field="mesh"
        )

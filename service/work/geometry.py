"""Per-vertex quantities derived from an uploaded mesh: footprint axes, edge lengths and
the surface footprints of `POST /v1/noise/mesh` (vertex normals come with the mesh, from
`service.meshio`'s `Scene`).

Plain numpy on the request's arrays (no kernels): what the mesh route
needs before the noise is evaluated. These run in worker threads; sums over faces use
`np.bincount` (in the order `np.add.at` would add, so the results are the same bits)
rather than `np.add.at`, which holds the GIL for seconds on a million faces and so would
stall the event loop all the same.
"""

from __future__ import annotations

import numpy as np

from warp_kernels.frame import tangent_frames as core_tangent_frames


def footprint_axes(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal tangents (t1, t2), each (V, 3), perpendicular to unit normals (V, 3),
    for the isotropic surface footprints: any such pair gives the same filter
    J J^T = r^2 (I - n n^T). These are crossed with a helper axis (x, or y near x); the
    frame outputs are given in is the core's (`core_tangent_frames`)."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(normals, t1)


def mean_edge_lengths(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) mean length of the distinct edges at each vertex (0 for a vertex on no face)."""
    a = faces.T.reshape(-1).astype(np.int64)  # corners 0, 1, 2 of every face
    b = faces[:, [1, 2, 0]].T.reshape(-1).astype(np.int64)  # the next corner
    # distinct edges (lo, hi) in lexicographic order, through one sorted int64 key (np.unique
    # takes 30 times as long here, holding the GIL)
    key = np.sort(np.minimum(a, b) * len(vertices) + np.maximum(a, b))
    key = key[np.concatenate(([True], key[1:] != key[:-1]))]
    edges = np.column_stack(np.divmod(key, len(vertices)))
    length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    ends = edges.T.reshape(-1)  # every edge's first end, then every edge's second
    total = np.bincount(ends, np.tile(length, 2), minlength=len(vertices))
    count = np.bincount(ends, minlength=len(vertices)).astype(np.float64)
    return total / np.maximum(count, 1.0)


def surface_footprints(normals: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(V, 3, 2) footprints: columns radius * t1, radius * t2 in each tangent plane."""
    t1, t2 = footprint_axes(normals)
    return np.stack([t1, t2], axis=2) * np.asarray(radius, dtype=np.float64).reshape(-1, 1, 1)


def tangent_vectors(normals: np.ndarray, components: np.ndarray) -> np.ndarray:
    """(V, 3) t1 g1 + t2 g2: 2-component tangent vectors (V, 2) in the core's frame of
    `normals` (V, 3) (`core_tangent_frames`) as world-space vectors."""
    t1, t2 = core_tangent_frames(normals)
    g = np.asarray(components, dtype=np.float64)
    return t1 * g[:, :1] + t2 * g[:, 1:2]

"""UDIM tiles: a scene's triangles grouped by the unit UV square they lie in.

The Mari convention every DCC writes: tile (i, j) of UV space, u in [i, i + 1) and v in
[j, j + 1), is UDIM 1001 + i + 10 j, i in 0..9. A triangle belongs to the tile of its UV
centroid (an island crossing a tile edge is cut there, as a texture of that tile shows it);
each tile's UVs are moved to [0, 1]^2 so that it bakes as one texture of its own. Objects
share the tiles (one set of images for the whole scene, as artists lay them out).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warp_kernels.args import ArgumentError

FIRST_UDIM = 1001
TILES_U = 10  # tiles a row: u in [0, 10)
TILES_V = 10  # rows accepted: v in [0, 10), UDIMs 1001..1100


def udim_of(i: int, j: int) -> int:
    """The UDIM number of tile (i, j)."""
    return FIRST_UDIM + i + TILES_U * j


@dataclass
class Tile:
    """One UDIM tile's triangles, over vertices of their own.

    udim : int
    positions : (V, 3) float64 world space; normals : (V, 3) unit world normals
    uvs : (V, 2) float64, the tile's UVs moved to [0, 1]^2 (v up)
    triangles : (T, 3) int32
    """

    udim: int
    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    triangles: np.ndarray


def split(scene, faced: list[int]) -> list[Tile]:
    """The tiles that hold triangles of the objects `faced` (indices into
    `scene.objects`), in UDIM order. An object without UVs is an ArgumentError naming
    `udim`; a triangle whose UV centroid is outside [0, 10)^2 (or not finite) one naming
    `uv`."""
    positions, normals, uvs, triangles = [], [], [], []
    base = 0
    for k in faced:
        obj = scene.objects[k]
        if obj.uvs is None:
            raise ArgumentError("udim", f"object {obj.name!r} has no UVs to place in tiles")
        positions.append(obj.world_positions())
        normals.append(scene.split_normals(obj))
        uvs.append(np.asarray(obj.uvs, dtype=np.float64))
        triangles.append(obj.triangles.astype(np.int64) + base)
        base += len(obj.positions)
    p, n, uv, tri = (np.concatenate(a) for a in (positions, normals, uvs, triangles))
    centroid = uv[tri].mean(axis=1)
    tile = np.floor(centroid)
    inside = np.isfinite(centroid).all(axis=1)
    inside &= (tile[:, 0] >= 0) & (tile[:, 0] < TILES_U) & (tile[:, 1] >= 0)
    inside &= tile[:, 1] < TILES_V
    if not inside.all():
        bad = centroid[np.flatnonzero(~inside)[0]]
        detail = (
            f"a triangle's UVs centre at ({bad[0]:.6g}, {bad[1]:.6g}), outside the UDIM "
            f"tiles 1001-{udim_of(TILES_U - 1, TILES_V - 1)} (u and v in [0, 10))"
        )
        raise ArgumentError("uv", detail)
    number = (FIRST_UDIM + tile[:, 0] + TILES_U * tile[:, 1]).astype(np.int64)
    tiles = []
    for udim in np.unique(number):
        mine = tri[number == udim]
        used, local = np.unique(mine, return_inverse=True)
        i, j = (udim - FIRST_UDIM) % TILES_U, (udim - FIRST_UDIM) // TILES_U
        tiles.append(
            Tile(
                int(udim),
                p[used],
                n[used],
                uv[used] - (i, j),
                local.reshape(-1, 3).astype(np.int32),
            )
        )
    return tiles

"""One texture for a scene of several objects: each object baked in its own UVs, in its
own cell of a square atlas.

A technical artist's UVs are per object: two objects of one file usually both span
[0, 1]^2 (Blender's smart project, a cube's default layout), whether or not they share a
material. Baking them into one texture space would make them overlap, and re-unwrapping
them together would throw the artist's layout away. So each object is baked alone, with
its own UVs (xatlas only for an object that has none), into a `cell` x `cell` texture,
and the cells are laid out row by row in a G x G grid (G = ceil(sqrt(objects)), cell =
resolution // G). The object's layout survives up to one scale and offset per object,

    u_atlas = offset_u + scale u,   v_atlas = offset_v + scale v,   scale = cell / R,

which the answer reports (`layout`), and which the GLB answer has already applied to each
object's TEXCOORD_0. A single object is one cell covering the whole texture: its UVs
unchanged. Padding grows inside each cell only, so no object bleeds into another's texels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from warp_kernels.args import ArgumentError


@dataclass
class ObjectBake:
    """One object's bake, as `warp_kernels.bake.bake` returned it, and its cell."""

    obj: int
    result: object
    row: int
    col: int


@dataclass
class Atlas:
    """texture (R, R) float32, padded_mask (R, R) bool, cells of each object, timings;
    normal_texture (R, R, 3) float32 tangent-space normals of a normal bake (flat
    (0, 0, 1) outside the cells), else None."""

    texture: np.ndarray
    mask: np.ndarray
    padded_mask: np.ndarray
    grid: int
    cell: int
    bakes: list[ObjectBake]
    timings: dict = field(default_factory=dict)
    normal_texture: np.ndarray | None = None

    def atlas_uvs(self, bake: ObjectBake) -> np.ndarray:
        """(S', 2) the object's baked UVs in the atlas."""
        k = bake.row * self.grid + bake.col
        (ou, ov), s = cell_transform(k, self.grid, self.cell, self.texture.shape[0])
        return np.asarray(bake.result.uvs, dtype=np.float64) * s + (ou, ov)


def cell_transform(k: int, grid: int, cell: int, resolution: int):
    """((offset_u, offset_v), scale) of the k-th cell (row by row, top row first)."""
    row, col = divmod(k, grid)
    s = cell / resolution
    return (col * s, 1.0 - (row + 1) * s), s


def layout(names: list[str], resolution: int) -> list[dict]:
    """[{object, offset [u, v], scale}] for objects `names` baked into one atlas."""
    g, cell = grid_for(len(names), resolution)
    out = []
    for k, name in enumerate(names):
        (ou, ov), s = cell_transform(k, g, cell, resolution)
        out.append({"object": name, "offset": [ou, ov], "scale": s})
    return out


MAX_OBJECTS = 256  # objects baked separately (each one a bake, maybe an xatlas run)


def grid_for(objects: int, resolution: int) -> tuple[int, int]:
    """(G, cell): the grid side and the cell size in texels; an ArgumentError (naming
    `resolution` or `mesh`) if a cell < 1 or there are more than MAX_OBJECTS objects."""
    if objects > MAX_OBJECTS:
        detail = f"{objects} objects, more than {MAX_OBJECTS} to bake; join them first"
        raise ArgumentError("mesh", detail)
    g = max(1, math.ceil(math.sqrt(objects)))
    cell = resolution // g
    if cell < 1:
        raise ArgumentError("resolution", f"{resolution} texels cannot hold {objects} objects")
    return g, cell


def bake_objects(objects: list[int], bake_one, resolution: int, should_stop=None) -> Atlas:
    """Bake each object index in `objects` with `bake_one(obj, cell) -> BakeResult` and lay
    the textures out in one atlas of `resolution` texels per side."""
    g, cell = grid_for(len(objects), resolution)
    texture = np.zeros((resolution, resolution), dtype=np.float32)
    mask = np.zeros((resolution, resolution), dtype=bool)
    padded = np.zeros((resolution, resolution), dtype=bool)
    normals = None
    bakes, timings = [], {}
    for k, obj in enumerate(objects):
        result = bake_one(obj, cell)
        row, col = divmod(k, g)
        ys, xs = slice(row * cell, (row + 1) * cell), slice(col * cell, (col + 1) * cell)
        texture[ys, xs] = result.texture
        mask[ys, xs] = result.mask
        padded[ys, xs] = result.padded_mask
        if getattr(result, "normal_texture", None) is not None:
            if normals is None:
                normals = np.zeros((resolution, resolution, 3), dtype=np.float32)
                normals[:, :, 2] = 1.0
            normals[ys, xs] = result.normal_texture
        for stage, seconds in result.timings.items():
            timings[stage] = timings.get(stage, 0.0) + seconds
        bakes.append(ObjectBake(obj, result, row, col))
        if should_stop is not None and should_stop():
            break
    return Atlas(texture, mask, padded, g, cell, bakes, timings, normals)


def averaged(level: Atlas, resolution: int) -> Atlas:
    """The level below `level` as 2 x 2 means of its texels (an odd last row or column
    dropped), for the coarse MIP levels of an atlas whose cells would be under a texel:
    there the bake has no texel of its own for an object. Normals are renormalised."""
    n = resolution

    def means(a: np.ndarray) -> np.ndarray:
        a = a[: 2 * n, : 2 * n]
        return a.reshape(n, 2, n, 2, *a.shape[2:]).mean(axis=(1, 3))

    normals = None
    if level.normal_texture is not None:
        normals = means(level.normal_texture)
        normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    return Atlas(
        means(level.texture).astype(np.float32),
        means(level.mask) > 0,
        means(level.padded_mask) > 0,
        level.grid,
        0,
        [],
        {},
        None if normals is None else normals.astype(np.float32),
    )

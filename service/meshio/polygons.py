"""Polygons to triangles, and STL corners welded into shared vertices.

Triangles pass through; quads are split along the diagonal that keeps both halves facing
the quad's way (a concave quad has one such diagonal). Larger polygons are projected onto
the plane of their Newell normal; convex ones (every turn the same way, once around: a
cylinder's cap), degenerate ones (no area) and rings that do not turn exactly once around
(never a simple polygon: no inside to keep) are fanned from their first corner, all at
once in numpy; the others are ear-clipped by mapbox-earcut, so that a concave n-gon (a
star's cap) keeps its shape. Ear clipping costs up to the cube of a polygon's corners on
rings that pass through the same point again and again (6000 such corners: a minute,
holding the GIL), so the readers bound the corners (`errors.check_corners`), and a ring
that repeats a corner is ear-clipped only when it is small (`EARCUT_REPEATS`). Polygons
go in steps of bounded size, `clock.checkpoint` between them.
"""

from __future__ import annotations

import mapbox_earcut
import numpy as np

from service.meshio.clock import checkpoint
from service.meshio.errors import check_counts

# the most corners of a ring that repeats a corner that is still ear-clipped (~0.2 ms at
# worst); larger such rings are fanned
EARCUT_REPEATS = 64


CHUNK_CORNERS = 1 << 14  # corners per step: what a step's temporaries are sized by


def triangulate(positions: np.ndarray, sizes: np.ndarray, corners: np.ndarray, limits=None):
    """(T, 3) int32 triangles of polygons over `positions`.

    positions : (S, 3) float64; sizes : (P,) int, corners per polygon (each >= 3);
    corners : (sum sizes,) int, vertex indices polygon after polygon; limits : the
    server's (`errors.Limits`): the triangles' count is checked before they are made.
    Triangles come polygon by polygon, in the file's order; the polygons are taken in
    steps of about CHUNK_CORNERS corners, so that the temporaries stay that size.
    """
    sizes = np.asarray(sizes, dtype=np.int64)
    if len(sizes) == 0:
        return np.zeros((0, 3), dtype=np.int32)
    if sizes.min() < 3:
        raise ValueError("a face has fewer than 3 corners")
    if limits is not None:
        check_counts(limits, 0, int((sizes - 2).sum()))
    if sizes.max() == 3:  # triangles only: nothing to do but reshape
        return np.asarray(corners).reshape(-1, 3).astype(np.int32, copy=False)
    starts = np.zeros(len(sizes), dtype=np.int64)
    np.cumsum(sizes[:-1], out=starts[1:])
    out_starts = starts - 2 * np.arange(len(sizes))
    out = np.empty((int((sizes - 2).sum()), 3), dtype=np.int32)
    # polygon steps: cut where the corners so far pass a multiple of CHUNK_CORNERS
    cuts = np.flatnonzero(np.diff(starts // CHUNK_CORNERS, prepend=-1)) if len(starts) else []
    cuts = list(cuts) + [len(sizes)]
    for a, b in zip(cuts[:-1], cuts[1:], strict=False):
        checkpoint()
        _step(out, positions, sizes, corners, starts, out_starts, np.arange(a, b))
    return out


def _step(out, positions, sizes, corners, starts, out_starts, polys) -> None:
    """The triangles of polygons `polys` (a step) into `out`."""
    size = sizes[polys]
    tri = polys[size == 3]
    if len(tri):
        out[out_starts[tri]] = corners[starts[tri, None] + np.arange(3)]

    quad = polys[size == 4]
    if len(quad):
        q = np.asarray(corners[starts[quad, None] + np.arange(4)], dtype=np.int64)
        p = positions[q]
        normal = _newell(p)
        # split a-c unless one of its halves turns against the quad (then b-d is the good one)
        ac_ok = (_tri_normal(p[:, 0], p[:, 1], p[:, 2]) * normal).sum(axis=1) > 0
        ac_ok &= (_tri_normal(p[:, 0], p[:, 2], p[:, 3]) * normal).sum(axis=1) > 0
        bd_ok = (_tri_normal(p[:, 0], p[:, 1], p[:, 3]) * normal).sum(axis=1) > 0
        bd_ok &= (_tri_normal(p[:, 1], p[:, 2], p[:, 3]) * normal).sum(axis=1) > 0
        use_bd = ~ac_ok & bd_ok
        first = np.where(use_bd[:, None], q[:, [0, 1, 3]], q[:, [0, 1, 2]])
        second = np.where(use_bd[:, None], q[:, [1, 2, 3]], q[:, [0, 2, 3]])
        out[out_starts[quad]] = first
        out[out_starts[quad] + 1] = second

    large = polys[size > 4]
    if len(large):
        fan, repeats = _fan_or_clip(positions, sizes, corners, starts, large)
        _fan(out, corners, sizes, starts, out_starts, large[fan])
        _clip(out, positions, sizes, corners, starts, out_starts, large[~fan], repeats)


def _fan_local(n: int) -> np.ndarray:
    return np.column_stack([np.zeros(n - 2, int), np.arange(1, n - 1), np.arange(2, n)])


def _fan(out, corners, sizes, starts, out_starts, polys) -> None:
    """Fan triangles (first corner, i, i + 1) of `polys` into `out`, all at once."""
    if not len(polys):
        return
    tris = sizes[polys] - 2
    poly = np.repeat(np.arange(len(polys)), tris)
    i = np.arange(int(tris.sum())) - np.repeat(np.cumsum(tris) - tris, tris)  # 0..n-3
    base = starts[polys][poly]
    rows = out_starts[polys][poly] + i
    out[rows, 0] = corners[base]
    out[rows, 1] = corners[base + 1 + i]
    out[rows, 2] = corners[base + 2 + i]


def _fan_or_clip(positions, sizes, corners, starts, polys):
    """(fan, repeats) for the polygons `polys` (each of 5 or more corners): `fan` where a
    fan from the first corner is the triangulation (convex or without area); `repeats`,
    for the others in order, where the ring passes through one position twice.

    Over all their corners at once: each corner's turn (the cross product of the edges
    into and out of it, along the polygon's Newell normal) and its exterior angle; a
    polygon is convex when no turn goes against the normal and the angles add up to one
    turn (a pentagram turns the same way at every corner, twice around).
    """
    n = sizes[polys]
    total = int(n.sum())
    poly = np.repeat(np.arange(len(polys)), n)
    first = np.cumsum(n) - n
    local = np.arange(total) - first[poly]
    idx = corners[starts[polys][poly] + local]
    nxt = idx[first[poly] + (local + 1) % n[poly]]
    prv = idx[first[poly] + (local - 1) % n[poly]]
    p, q, r = positions[prv], positions[idx], positions[nxt]
    normal = np.add.reduceat(np.cross(q, r), first, axis=0)
    length = np.linalg.norm(normal, axis=1)
    flat = ~(length > 0)
    unit = normal / np.where(flat, 1.0, length)[:, None]
    a, b = q - p, r - q
    turn = (np.cross(a, b) * unit[poly]).sum(axis=1)
    angle = np.arctan2(turn, (a * b).sum(axis=1))
    scale = np.maximum.reduceat(np.abs(turn), first) * 1e-12
    against = np.add.reduceat(turn < -scale[poly], first) > 0
    winding = np.add.reduceat(angle, first) / (2 * np.pi)
    once = np.abs(winding - 1.0) < 1e-3
    # fanned: convex (every turn one way, once around), without area, or turning other
    # than once around (a simple polygon turns exactly once: such a ring has no inside)
    fan = flat | ~once | ~against
    # repeats: sort the rest's (polygon, position key) pairs; equal neighbours repeat
    rest = ~fan[poly]
    rp, rh = poly[rest], _position_keys(q[rest])
    order = np.lexsort((rh, rp))
    rp, rh = rp[order], rh[order]
    dup = np.zeros(len(polys), dtype=bool)
    dup[rp[1:][(rp[1:] == rp[:-1]) & (rh[1:] == rh[:-1])]] = True
    return fan, dup[~fan]


def _position_keys(positions: np.ndarray) -> np.ndarray:
    """A 64-bit key per row, equal for equal positions (collisions only merge groups,
    which can only make a ring look repeating: then it is fanned, never wrong in size)."""
    b = np.ascontiguousarray(positions, dtype=np.float64) + 0.0
    b = b.view(np.uint64)
    with np.errstate(over="ignore"):
        h = b[:, 0] * np.uint64(0x9E3779B97F4A7C15)
        h ^= b[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F) + (h >> np.uint64(29))
        h ^= b[:, 2] * np.uint64(0x165667B19E3779F9) + (h >> np.uint64(31))
    return h


def _newell(p: np.ndarray) -> np.ndarray:
    """(P, 3) Newell normals of polygons p (P, n, 3): robust for non-planar, concave ones."""
    nxt = np.roll(p, -1, axis=1)
    return np.cross(p, nxt).sum(axis=1)


def _tri_normal(a, b, c):
    return np.cross(b - a, c - a)


def _clip(out, positions, sizes, corners, starts, out_starts, polys, repeats) -> None:
    """Ear-clipped triangles of `polys` into `out` (a ring that repeats a position and is
    larger than EARCUT_REPEATS: fanned). Each ring is projected onto the plane of its
    Newell normal, all at once; then one mapbox-earcut call per ring, `checkpoint`
    between every few; triangles earcut turned against the normal are turned back (the
    file's orientation kept), all at once again."""
    if not len(polys):
        return
    n = sizes[polys]
    total = int(n.sum())
    poly = np.repeat(np.arange(len(polys)), n)
    first = np.cumsum(n) - n
    local = np.arange(total) - first[poly]
    idx = np.asarray(corners[starts[polys][poly] + local], dtype=np.int64)
    p = positions[idx]
    normal = np.add.reduceat(np.cross(p, p[first[poly] + (local + 1) % n[poly]]), first)
    normal /= np.linalg.norm(normal, axis=1)[:, None]  # rings with area only (not fanned)
    helper = np.zeros_like(normal)
    x_ok = np.abs(normal[:, 0]) < 0.9
    helper[x_ok, 0] = 1.0
    helper[~x_ok, 1] = 1.0
    t1 = np.cross(normal, helper)
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t2 = np.cross(normal, t1)
    centred = p - (np.add.reduceat(p, first) / n[:, None])[poly]
    flat = np.column_stack([(centred * t1[poly]).sum(axis=1), (centred * t2[poly]).sum(axis=1)])
    del p, centred
    tri_first = np.cumsum(n - 2) - (n - 2)
    tris = np.empty((int((n - 2).sum()), 3), dtype=np.int64)  # rows of `flat`
    for j in range(len(polys)):
        if j % 64 == 0:
            checkpoint()
        a, m = int(first[j]), int(n[j])
        if repeats[j] and m > EARCUT_REPEATS:
            t = _fan_local(m)
        else:
            t = mapbox_earcut.triangulate_float64(flat[a : a + m], np.array([m], np.uint32))
            t = np.asarray(t, dtype=np.int64).reshape(-1, 3)
            if len(t) != m - 2:
                # earcut drops triangles of self-touching rings: fill up with a fan so that
                # every polygon keeps m - 2 triangles (one per polygon slot, order kept)
                t = np.concatenate([t, _fan_local(m)])[: m - 2]
        tris[tri_first[j] : tri_first[j] + m - 2] = t + a
    # earcut's winding follows the 2D frame (t1, t2), which matches the normal's: keep
    # the file's orientation by flipping where earcut turned a triangle around
    u, v, w = flat[tris[:, 0]], flat[tris[:, 1]], flat[tris[:, 2]]
    cross = (v[:, 0] - u[:, 0]) * (w[:, 1] - u[:, 1]) - (v[:, 1] - u[:, 1]) * (w[:, 0] - u[:, 0])
    flip = cross < 0
    tris[flip] = tris[flip][:, [0, 2, 1]]
    rows = np.repeat(out_starts[polys] - tri_first, n - 2) + np.arange(len(tris))
    out[rows] = idx[tris]


def weld(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Equal positions as one vertex: (vertices (V, 3) in order of first appearance,
    index (N,) of each corner's vertex). corners : (N, 3) float.

    Rows are grouped by a 64-bit hash of their bits (one integer sort, not numpy's row-wise
    unique); the groups are then checked row for row, and a hash collision falls back to
    sorting the rows' bytes. -0.0 is made +0.0 first, so equal numbers have equal bits.
    """
    corners = np.asarray(corners)
    if corners.dtype != np.float32:
        as32 = corners.astype(np.float32)
        if np.array_equal(as32, corners):  # float32 values (STL's): half the bits to hash
            corners = as32
    corners = np.ascontiguousarray(corners, dtype=corners.dtype) + corners.dtype.type(0)
    if corners.dtype == np.float32:
        b = corners.view(np.uint32)
        h = (b[:, 0].astype(np.uint64) << np.uint64(32)) | b[:, 1]
        with np.errstate(over="ignore"):
            h ^= b[:, 2].astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    else:
        corners = corners.astype(np.float64)
        b = corners.view(np.uint64)
        with np.errstate(over="ignore"):
            h = b[:, 0] * np.uint64(0x9E3779B97F4A7C15)
            h ^= b[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F) + (h >> np.uint64(29))
            h ^= b[:, 2] * np.uint64(0x165667B19E3779F9) + (h >> np.uint64(31))
    first, inverse = groups(h)
    if not np.array_equal(b, b[first[inverse]]):  # a collision: group by the bytes
        keys = corners.view(np.dtype((np.void, 3 * corners.itemsize))).reshape(-1)
        _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first)  # unique rows by first appearance (firsts are distinct)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return corners[first[order]].astype(np.float64), rank[inverse]


def groups(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first index of each distinct key, group of each key): np.unique's return_index and
    return_inverse from one unstable sort (np.unique sorts stably for return_index, which
    is several times slower on millions of keys)."""
    order = np.argsort(keys)
    ks = keys[order]
    new = np.empty(len(ks), dtype=bool)
    new[:1] = True
    np.not_equal(ks[1:], ks[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    first = np.minimum.reduceat(order, starts) if len(order) else order
    inverse = np.empty(len(keys), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    return first, inverse

"""The scene a mesh file describes, as the readers hand it to the service.

A file has *file vertices* (OBJ `v` lines, PLY `vertex` elements, the POSITION accessor of
each glTF primitive, STL corners welded by equal position): per-vertex answers come one per
file vertex, in the file's order. Rendering and baking need more than that (a corner's UV or
normal can differ between the faces that share a position, as at a UV seam or a hard edge),
so each object carries *split vertices*, each with the index of the file vertex it came
from (`vertex`): the map back that lets a per-corner result be reported per file vertex.

Objects keep their names and their world transforms (glTF node hierarchies as nodes);
polygons are kept as the file wrote them (for writing back) beside their triangulation.
Everything that changed the input on the way in is listed in `Scene.changes`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from warp_kernels.args import ArgumentError

AXES = ("+x", "-x", "+y", "-y", "+z", "-z")


@dataclass
class MeshObject:
    """One object of a scene: split vertices in object space, triangles over them.

    name : str
    world_from_object : (4, 4) float64
    vertex : (S,) int64, the file vertex of each split vertex
    positions : (S, 3) float64, object space
    normals : (S, 3) float64 or None, the file's own (object space)
    uvs : (S, 2) float64 or None, OpenGL-style (v up; glTF's v is flipped on reading)
    triangles : (T, 3) int32 over the split vertices
    polygon_sizes : (P,) int32 and polygon_corners : (sum sizes,) int32, the file's own
        polygons over the split vertices (what a writer puts back)
    node : index into `Scene.nodes` of the node that holds this object
    """

    name: str
    world_from_object: np.ndarray
    vertex: np.ndarray
    positions: np.ndarray
    normals: np.ndarray | None
    uvs: np.ndarray | None
    triangles: np.ndarray
    polygon_sizes: np.ndarray
    polygon_corners: np.ndarray
    node: int = 0

    @classmethod
    def whole(
        cls,
        name: str,
        positions: np.ndarray,
        triangles: np.ndarray,
        *,
        sizes: np.ndarray | None = None,
        corners: np.ndarray | None = None,
        normals: np.ndarray | None = None,
        uvs: np.ndarray | None = None,
        world: np.ndarray | None = None,
        node: int = 0,
    ) -> MeshObject:
        """An object whose split vertices are the file's vertices in order (every format
        but OBJ, which splits them per corner); its polygons are the file's `sizes` and
        `corners`, or the triangles themselves when the file has none of its own."""
        if sizes is None:
            sizes = np.full(len(triangles), 3, dtype=np.int32)
            corners = triangles.reshape(-1).copy()
        return cls(
            name=name,
            world_from_object=np.eye(4) if world is None else world,
            vertex=np.arange(len(positions), dtype=np.int64),
            positions=positions,
            normals=normals,
            uvs=uvs,
            triangles=triangles,
            polygon_sizes=sizes.astype(np.int32),
            polygon_corners=corners.astype(np.int32, copy=False),
            node=node,
        )

    def world_positions(self) -> np.ndarray:
        """(S, 3) float64 split vertices in world space."""
        m = self.world_from_object
        if np.array_equal(m, np.eye(4)):
            return self.positions
        return self.positions @ m[:3, :3].T + m[:3, 3]

    def normal_matrix(self) -> np.ndarray:
        """(3, 3) inverse transpose of the linear part: object-to-world for normals."""
        a = self.world_from_object[:3, :3]
        try:
            return np.linalg.inv(a).T
        except np.linalg.LinAlgError:
            return a


@dataclass
class Node:
    """A node of the scene's hierarchy: name, local (4, 4) transform, children, object."""

    name: str
    matrix: np.ndarray
    children: list[int] = field(default_factory=list)
    obj: int | None = None


@dataclass
class Scene:
    """A mesh file as read: file vertices, objects, hierarchy and what reading changed.

    points : (V, 3) float64, the file vertices in world space, in the file's order
    objects : list of MeshObject (their split vertices map to `points` through `vertex`)
    nodes : the hierarchy (one root per object for formats without one); `roots` its tops
    up : the file's up axis (one of AXES): the format's convention or the request's `up`
    fmt : the file's format
    changes : what reading did to the input ("triangulated", "welded", ...)
    """

    points: np.ndarray
    objects: list[MeshObject]
    nodes: list[Node]
    roots: list[int]
    up: str
    fmt: str
    changes: list[str] = field(default_factory=list)

    @property
    def has_faces(self) -> bool:
        return any(len(o.triangles) for o in self.objects)

    @property
    def triangle_count(self) -> int:
        return sum(len(o.triangles) for o in self.objects)

    def note(self, change: str) -> None:
        if change not in self.changes:
            self.changes.append(change)

    def up_vector(self) -> np.ndarray:
        return axis_vector(self.up)

    def point_normals(self) -> np.ndarray | None:
        """(V, 3) unit world normals at the file vertices, None for a point cloud.

        The file's own normals where an object has them (the split vertices' normals summed
        per file vertex), else area-weighted face normals; a file vertex on no face gets
        +z (any tangent plane is as good as another there).
        """
        if not self.has_faces:
            return None
        total = np.zeros_like(self.points)
        for obj in self.objects:
            if not len(obj.triangles):
                continue
            if obj.normals is not None:
                n = obj.normals @ obj.normal_matrix().T
                n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
                total += scatter_add(obj.vertex, n, len(total))
            else:
                total += _summed_face_normals(self.points, obj.triangles, obj.vertex)
        return _unit_or_z(total)

    def split_normals(self, obj: MeshObject) -> np.ndarray:
        """(S, 3) unit world normals at an object's split vertices: the file's own, else
        area-weighted over the faces that share the file vertex (smooth across seams)."""
        if obj.normals is not None:
            n = obj.normals @ obj.normal_matrix().T
            return _unit_or_z(n)
        p = obj.world_positions()
        total = np.zeros((len(self.points), 3))
        for start in range(0, len(obj.triangles), FACE_STEP):
            tri = obj.triangles[start : start + FACE_STEP]
            face_n = _face_normals(p, tri)
            for k in range(3):
                total += scatter_add(obj.vertex[tri[:, k]], face_n, len(self.points))
        return _unit_or_z(total[obj.vertex])

    def render_mesh(self, normals: bool = True):
        """The faced objects as one world-space triangle mesh for the ray caster.

        Returns (vertices (S, 3) float64, faces (T, 3) int32, normals (S, 3) float64,
        uvs (S, 2) float64 or None (None unless every faced object has UVs), vertex (S,)
        int64 file vertex of each row). normals False: None instead of smooth normals
        where `normal_groups` can make them on the device (no object has its own).
        """
        parts = [o for o in self.objects if len(o.triangles)]
        if not parts:
            raise ArgumentError(None, "a point cloud has no surface; upload faces")
        smooth = normals or self.normal_groups() is None
        if len(parts) == 1:  # no copies for the common case
            o = parts[0]
            n = self.split_normals(o) if smooth else None
            return o.world_positions(), o.triangles, n, o.uvs, o.vertex
        offsets = np.cumsum([0] + [len(o.positions) for o in parts])
        vertices = np.concatenate([o.world_positions() for o in parts])
        faces = np.concatenate([o.triangles + off for o, off in zip(parts, offsets, strict=False)])
        normals = np.concatenate([self.split_normals(o) for o in parts]) if smooth else None
        uvs = None
        if all(o.uvs is not None for o in parts):
            uvs = np.concatenate([o.uvs for o in parts])
        vertex = np.concatenate([o.vertex for o in parts])
        return vertices, faces.astype(np.int32), normals, uvs, vertex

    def normal_groups(self) -> np.ndarray | None:
        """(S,) int groups of `render_mesh`'s rows from which `warp_kernels.mesh`'s
        `smooth_normals` makes the same normals as `split_normals`: one group per file
        vertex and object (smooth across seams, not between objects); None when a faced
        object has the file's own normals."""
        parts = [o for o in self.objects if len(o.triangles)]
        if not parts or any(o.normals is not None for o in parts):
            return None
        if len(parts) == 1:
            return parts[0].vertex
        groups, offset = [], 0
        for o in parts:
            used, inverse = np.unique(o.vertex, return_inverse=True)
            groups.append(inverse.reshape(-1) + offset)
            offset += len(used)
        return np.concatenate(groups)


FACE_STEP = 1 << 16  # faces per step of the normal sums: their temporaries stay that size


def _summed_face_normals(points: np.ndarray, triangles: np.ndarray, vertex: np.ndarray):
    """(V, 3) area-weighted face normals summed at each of the V file vertices `points`,
    over `triangles` of split vertices (`vertex`: each one's file vertex), FACE_STEP
    faces at a time (a step's arrays, not the whole mesh's, at ~100 bytes a face)."""
    total = np.zeros_like(points)
    for start in range(0, len(triangles), FACE_STEP):
        tri = vertex[triangles[start : start + FACE_STEP]]
        face_n = _face_normals(points, tri)
        for k in range(3):
            total += scatter_add(tri[:, k], face_n, len(total))
    return total


def _face_normals(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(T, 3) face normals of length twice the area (area-weighted when summed).

    Coordinates and corners as separate contiguous columns: 1-D gathers and products are
    2-3x faster than gathering (T, 3, 3) rows on a million faces.
    """
    x, y, z = (np.ascontiguousarray(p[:, k]) for k in range(3))
    i, j, k = (np.ascontiguousarray(tri[:, c]) for c in range(3))
    ax, ay, az = x[i], y[i], z[i]
    bx, by, bz = x[j] - ax, y[j] - ay, z[j] - az
    cx, cy, cz = x[k] - ax, y[k] - ay, z[k] - az
    return np.column_stack([by * cz - bz * cy, bz * cx - bx * cz, bx * cy - by * cx])


def scatter_add(index: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) sums of `rows` (M, 3) by `index` (M,): np.add.at's result, by bincount (an
    order of magnitude faster on a million faces)."""
    return np.column_stack([np.bincount(index, weights=rows[:, k], minlength=n) for k in range(3)])


def _unit_or_z(n: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(n, axis=1)
    bad = ~(length > 1e-300)
    out = n / np.where(bad, 1.0, length)[:, None]
    out[bad] = (0.0, 0.0, 1.0)
    return out


def axis_vector(axis: str) -> np.ndarray:
    """'+z' -> (0, 0, 1) and so on."""
    v = np.zeros(3)
    v["xyz".index(axis[1])] = 1.0 if axis[0] == "+" else -1.0
    return v


def rotation_between_up(src: str, dst: str) -> np.ndarray:
    """(3, 3) proper rotation taking the `src` up axis to `dst` (90 or 180 degrees, or I).

    +z to +y is the -90 degree turn about x that Blender's glTF exporter applies
    (+y forward becomes -z): x stays, y -> -z, z -> y.
    """
    a, b = axis_vector(src), axis_vector(dst)
    if np.allclose(a, b):
        return np.eye(3)
    if np.allclose(a, -b):
        # half turn about an axis perpendicular to both (the first coordinate axis not on a)
        k = next(i for i in range(3) if a[i] == 0.0)
        axis = np.zeros(3)
        axis[k] = 1.0
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    c = np.cross(a, b)  # unit, since a and b are orthogonal unit axes
    kx = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
    return np.eye(3) + kx + kx @ kx  # Rodrigues with sin = 1, cos = 0

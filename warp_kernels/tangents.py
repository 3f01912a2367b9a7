"""Per-vertex tangent frames from a mesh's UVs, the frame a tangent-space normal map means.

A tangent-space normal map stores a normal in the frame (T, B, N) of the surface: T along
dP/du, B = w (N x T) along dP/dv (w = +-1, the handedness), N the vertex normal. glTF's
TANGENT attribute is (T, w) per vertex and viewers must use it when given; Blender
computes its own with MikkTSpace (Mikkelsen 2008, "Simulation of wrinkled surfaces
revisited"). This is the same construction, vertex by vertex:

    per face:   dP/du = (e1 dv2 - e2 dv1) / det,   det = du1 dv2 - du2 dv1
                (e1, e2 the face's edges from its first corner, (du, dv) their uv edges)
    per corner: t = normalize(P_N dP/du) (projected on the corner vertex's tangent plane),
                weighted by the corner's angle
    per vertex: T = normalize(sum of the weighted t) (orthogonal to N by construction),
                w = +1 where N x T points along dP/dv = (e2 du1 - e1 du2) / det on
                the (angle-weighted) faces, else -1.

For faces wound counter-clockwise about N, w is MikkTSpace's sign of det (the uv
orientation); taking it from the geometry keeps it right where the winding is not (the
world space of a mirrored object), so that B = w (N x T) is dP/dv's side in any space.

Where MikkTSpace differs: it splits a vertex shared by faces of both orientations (a UV
mirror seam that is not already a seam of the mesh) and gives each side its own tangent;
here such a vertex takes the handedness of the larger angle. UVs are OpenGL-style (v up),
so B points up the image, as glTF's (+Y up) and Blender's normal maps expect. Faces with
degenerate UVs add nothing; a vertex that no face gives a tangent gets the Duff et al.
(2017) tangent of its normal (`analytic.tangent_frame`).
"""

from __future__ import annotations

import numpy as np


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = length[..., 0] > 1e-30
    return v / np.where(length > 1e-30, length, 1.0), ok


def _duff_tangents(n: np.ndarray) -> np.ndarray:
    # the t1 of analytic.tangent_frame, for rows of unit normals
    sign = np.where(n[:, 2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    return np.stack([1.0 + sign * n[:, 0] * n[:, 0] * a, sign * b, -sign * n[:, 0]], axis=1)


def vertex_tangents(vertices, faces, uvs, normals) -> np.ndarray:
    """Tangents (T, w) per vertex, from the UVs (module docstring).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int, counter-clockwise seen from the side the normals point to
    uvs : (V, 2) float, OpenGL-style (v up)
    normals : (V, 3) float, the vertex normals the map is read with (unit or not)

    Returns
    -------
    tangents : (V, 4) float64: unit T orthogonal to the normal, and w = +-1, so that the
        bitangent is B = w (N x T)
    """
    p = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    uv = np.asarray(uvs, dtype=np.float64)
    n, _ = _unit(np.asarray(normals, dtype=np.float64))
    total = np.zeros((len(p), 3))
    orient = np.zeros(len(p))
    if len(f):
        e1 = p[f[:, 1]] - p[f[:, 0]]
        e2 = p[f[:, 2]] - p[f[:, 0]]
        d1 = uv[f[:, 1]] - uv[f[:, 0]]
        d2 = uv[f[:, 2]] - uv[f[:, 0]]
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        good = np.abs(det) > 1e-20
        safe = np.where(good, det, 1.0)[:, None]
        dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) / safe
        dpdv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) / safe
        for k in range(3):
            v = f[:, k]
            a = p[f[:, (k + 1) % 3]] - p[v]
            b = p[f[:, (k + 2) % 3]] - p[v]
            (ua, ok_a), (ub, ok_b) = _unit(a), _unit(b)
            angle = np.arccos(np.clip(np.sum(ua * ub, axis=1), -1.0, 1.0))
            nv = n[v]
            t, ok_t = _unit(dpdu - np.sum(dpdu * nv, axis=1, keepdims=True) * nv)
            weight = np.where(good & ok_a & ok_b & ok_t, angle, 0.0)
            np.add.at(total, v, weight[:, None] * t)
            side = np.sign(np.sum(np.cross(nv, dpdu) * dpdv, axis=1))
            np.add.at(orient, v, weight * side)
    # orthogonal again to N (a sum of projections is, up to rounding), then unit
    total -= np.sum(total * n, axis=1, keepdims=True) * n
    t, ok = _unit(total)
    if not ok.all():
        t[~ok] = _duff_tangents(n[~ok])
    w = np.where(orient >= 0.0, 1.0, -1.0)
    return np.column_stack([t, w])


def bitangents(tangents: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """B = w (N x T) of tangents (V, 4) and normals (V, 3): glTF's and MikkTSpace's rule."""
    t = np.asarray(tangents, dtype=np.float64)
    return t[:, 3:4] * np.cross(np.asarray(normals, dtype=np.float64), t[:, :3])


__all__ = ["bitangents", "vertex_tangents"]

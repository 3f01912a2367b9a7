"""The one tangent frame of a unit normal: a Warp function and its numpy twins.

(t1, t2, n) is orthonormal, built without a helper vector or a branch on the normal's
direction beyond the sign of n_z (Duff et al. 2017, "Building an orthonormal basis,
revisited"), so it is continuous except at n = -z. Surface noise is sliced in this
frame, its gradient is given in it (`noise.OUTPUTS`' `gradient`) and bakes, renders and
the service's vertex answers all read tangent components in it: every caller takes it
from here, so the 2D coordinates agree everywhere.
"""

from __future__ import annotations

import numpy as np
import warp as wp


@wp.func
def tangent_basis(n: wp.vec3):
    # (t1, t2) of the unit normal n: tangent_frame's twin
    sign = 1.0
    if n[2] < 0.0:
        sign = -1.0
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    t1 = wp.vec3(1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0])
    t2 = wp.vec3(b, sign + n[1] * n[1] * a, -n[1])
    return t1, t2


def tangent_frame(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An orthonormal tangent basis (t1, t2) for a unit normal, continuous except at -z.

    `tangent_basis` on the device; the normal is made unit first.
    """
    n = normal / np.linalg.norm(normal)
    sign = 1.0 if n[2] >= 0.0 else -1.0
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    t1 = np.array([1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]])
    t2 = np.array([b, sign + n[1] * n[1] * a, -n[1]])
    return t1, t2


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`tangent_frame` of every row of normals (N, 3): (t1 (N, 3), t2 (N, 3)), float64."""
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    sign = np.where(n[:, 2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t1 = np.stack([1.0 + sign * n[:, 0] * n[:, 0] * a, sign * b, -sign * n[:, 0]], axis=1)
    t2 = np.stack([b, sign + n[:, 1] * n[:, 1] * a, -n[:, 1]], axis=1)
    return t1, t2

"""Object-to-noise mappings (pbrt-v4's PointTransformMapping) and the device maps noises share.

pbrt-v4 puts a `TextureMapping` between the texture context and the texture, in the core,
so that every caller gets the same mapping. `MappedNoise` is that mapping in front of a
noise: a point x of object space reads the noise at A x + t. Normals are covectors and map
with the inverse transpose, footprints (Jacobians of the film-to-surface map) with A:

    p -> A p + t,    n -> A^-T n / |A^-T n|,    J -> A J    (so Sigma_f -> A Sigma_f A^T),

and the power spectrum of the mapped noise is S(A^-T xi) / |det A| (the autocorrelation
R(A d) has that transform). The pointwise variance does not change.

`evaluate` maps host arrays in float64 with numpy before the noise rounds them to float32
(so an offset does not cost the points' precision). `launch` maps device arrays with the
kernels below, which compute in float64 from the float32 inputs and round once: the same
expression as the host map, up to the order in which numpy's matmul adds three products
(within one float32 rounding; `reference_map` is the kernels' exact numpy twin).

The module also holds the two device maps the lattice noises need to share the renderer's
arrays: planar points lifted to 3D (z = 0) and normals normalised in float64.
"""

from __future__ import annotations

import sys

import numpy as np
import warp as wp

from . import _runtime
from .fractal import check_mode
from .noise import check_noise

# no adjoints: nothing here is differentiated (faster compiles, import order irrelevant)
wp.set_module_options({"enable_backward": False})

# |det A| / prod |rows of A| at or below this: the matrix is singular. Relative to the
# matrix's own size (Hadamard's bound |det A| <= prod |rows|), not absolute: a model in
# metres scaled by 3e-10 into noise space has det 2.7e-29 and is perfectly invertible.
SINGULAR = 1.0e-9


def is_singular(a: np.ndarray) -> bool:
    """Whether the square matrix `a` is singular relative to its size (see `SINGULAR`)."""
    rows = float(np.prod(np.linalg.norm(a, axis=1)))
    return not rows > 0 or not abs(float(np.linalg.det(a))) > SINGULAR * rows


# ---------------------------------------------------------------------------------------
# kernels


@wp.kernel
def mapping_affine3_kernel(
    x: wp.array(dtype=wp.vec3),
    a: wp.mat33d,
    t: wp.vec3d,
    # outputs
    y: wp.array(dtype=wp.vec3),
):
    # y = A x + t in float64, rounded once
    tid = wp.tid()
    y[tid] = wp.vec3(a * wp.vec3d(x[tid]) + t)


@wp.kernel
def mapping_affine2_kernel(
    x: wp.array(dtype=wp.vec2),
    a: wp.mat22d,
    t: wp.vec2d,
    # outputs
    y: wp.array(dtype=wp.vec2),
):
    tid = wp.tid()
    y[tid] = wp.vec2(a * wp.vec2d(x[tid]) + t)


@wp.kernel
def mapping_normal_kernel(
    n: wp.array(dtype=wp.vec3),
    a_inv_t: wp.mat33d,
    # outputs
    m: wp.array(dtype=wp.vec3),
):
    # m = A^-T n / |A^-T n| in float64 (zero stays zero)
    tid = wp.tid()
    v = a_inv_t * wp.vec3d(n[tid])
    length = wp.length(v)
    if length > wp.float64(0.0):
        v = v / length
    m[tid] = wp.vec3(v)


@wp.kernel
def mapping_lift_kernel(
    x: wp.array(dtype=wp.vec2),
    # outputs
    y: wp.array(dtype=wp.vec3),
):
    # a planar point (or footprint column) in 3D, z = 0
    tid = wp.tid()
    y[tid] = wp.vec3(x[tid][0], x[tid][1], 0.0)


# ---------------------------------------------------------------------------------------
# host side


def load(device=None) -> None:
    """Compile and load the mapping kernels once for `device`."""
    _runtime.load_modules([sys.modules[__name__]], _runtime.resolve_device(device))


def _run(kernel, x, shared, dtype, device: str):
    out = wp.empty(x.shape[0], dtype=dtype, device=device)
    load(device)
    _runtime.launch_points(kernel, x.shape[0], [x], shared, [out], device)
    return out


def lift3(x, device: str):
    """A vec2 Warp array as vec3 (z = 0); vec3 arrays and None pass through."""
    if x is None or x.dtype != wp.vec2:
        return x
    return _run(mapping_lift_kernel, x, [], wp.vec3, device)


def unit_normals(normals, device: str):
    """normals / |normals| computed in float64 and rounded once, as `prepare_inputs` does."""
    return _run(mapping_normal_kernel, normals, [wp.mat33d(np.eye(3))], wp.vec3, device)


def reference_map(a, t, x) -> np.ndarray:
    """numpy twin of the affine kernels: y_i = ((a_i0 x_0 + a_i1 x_1) [+ a_i2 x_2]) + t_i in
    float64, in the kernels' order, rounded to float32. x : (N, d) float32."""
    xd = np.asarray(x, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    cols = []
    for i in range(a.shape[0]):
        acc = xd[:, 0] * a[i, 0]
        for j in range(1, a.shape[1]):
            acc = acc + xd[:, j] * a[i, j]
        cols.append(acc + t[i])
    return np.stack(cols, axis=1).astype(np.float32)


class MappedNoise:
    """`noise` read through the object-to-noise map p -> A p + t (module docstring).

    Parameters
    ----------
    noise : a `warp_kernels.noise.Noise`
    matrix : (d, d) float, d = 3 for solid and surface mode, 2 for planar; invertible
    offset : (d,) float, optional (default 0)
    """

    def __init__(self, noise, matrix, offset=None):
        check_noise(noise)
        try:
            a = np.asarray(matrix, dtype=np.float64)
            t = np.zeros(len(a)) if offset is None else np.asarray(offset, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError("transform: matrix and offset must be numbers") from exc
        if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] not in (2, 3):
            raise ValueError(f"transform: matrix must be 2x2 or 3x3, got shape {a.shape}")
        if t.shape != (len(a),):
            raise ValueError(f"transform: offset must have {len(a)} numbers, got {t.shape}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(t))):
            raise ValueError("transform: contains NaN or infinite values")
        if is_singular(a):
            raise ValueError("transform: singular")
        det = float(np.linalg.det(a))
        self.noise = noise
        self.matrix, self.offset = a, t
        self.dim = len(a)
        self.det = det
        self.inverse = np.linalg.inv(a)

    def _check_mode(self, mode: str) -> None:
        check_mode(mode)
        dim = 2 if mode == "planar" else 3
        if dim != self.dim:
            raise ValueError(f"mode: {mode} noise is {dim}D, this mapping is {self.dim}D")

    def to_noise_space(self, points, normals=None, footprint=None):
        """Host arrays in noise space, float64: (A p + t, A^-T n normalised, A J)."""
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != self.dim:
            raise ValueError(f"points: expected shape (N, {self.dim}), got {points.shape}")
        points = points @ self.matrix.T + self.offset
        if normals is not None:
            normals = np.asarray(normals) @ self.inverse  # rows: (A^-T n)^T = n^T A^-1
            length = np.linalg.norm(normals, axis=1, keepdims=True)
            normals = normals / np.where(length > 0, length, 1.0)
        if footprint is not None:
            footprint = np.einsum("ij,njk->nik", self.matrix, np.asarray(footprint))
        return points, normals, footprint

    def evaluate(self, points, normals=None, footprint=None, mode: str = "solid", device=None):
        """The noise at A p + t (arguments and result as in `Noise.evaluate`)."""
        self._check_mode(mode)
        points, normals, footprint = self.to_noise_space(points, normals, footprint)
        return self.noise.evaluate(
            points, normals=normals, footprint=footprint, mode=mode, device=device
        )

    def launch(
        self,
        points,
        normals=None,
        footprint_u=None,
        footprint_v=None,
        mode: str = "solid",
        values=None,
        device=None,
    ):
        """The noise at A p + t on device arrays (as in `Noise.launch`): points, normals and
        footprint columns are mapped on the device, then handed to the noise's launch."""
        self._check_mode(mode)
        dev = _runtime.resolve_device(device)
        if points.shape[0] == 0:
            return self.noise.launch(points, None, None, None, mode, values, dev)
        if self.dim == 3:
            kernel, vec, a, t = mapping_affine3_kernel, wp.vec3, wp.mat33d, wp.vec3d
        else:
            kernel, vec, a, t = mapping_affine2_kernel, wp.vec2, wp.mat22d, wp.vec2d
        am, zero = a(self.matrix), t(*np.zeros(self.dim))
        p = _run(kernel, points, [am, t(*self.offset)], vec, dev)
        n = None
        if mode == "surface" and normals is not None:
            n = _run(mapping_normal_kernel, normals, [wp.mat33d(self.inverse.T)], wp.vec3, dev)
        ju = None if footprint_u is None else _run(kernel, footprint_u, [am, zero], vec, dev)
        jv = None if footprint_v is None else _run(kernel, footprint_v, [am, zero], vec, dev)
        return self.noise.launch(p, n, ju, jv, mode, values, dev)

    def variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """The noise's own: a change of coordinates keeps the pointwise variance."""
        self._check_mode(mode)
        return self.noise.variance(mode, truncated=truncated)

    def has_spectrum(self) -> bool:
        return self.noise.has_spectrum()

    def power_spectrum(self, xi) -> np.ndarray:
        """S(A^-T xi) / |det A| at frequencies xi (M, d)."""
        xi = np.atleast_2d(np.asarray(xi, dtype=np.float64))
        if xi.ndim != 2 or xi.shape[1] != self.dim:
            raise ValueError(f"xi: expected shape (M, {self.dim}), got {xi.shape}")
        # rows: (A^-T xi)^T = xi^T A^-1
        return self.noise.power_spectrum(xi @ self.inverse) / abs(self.det)


__all__ = ["MappedNoise", "lift3", "reference_map", "unit_normals"]

"""Object-to-noise mappings (pbrt-v4's PointTransformMapping) and the device maps noises share.

pbrt-v4 puts a `TextureMapping` between the texture context and the texture, in the core,
so that every caller gets the same mapping. `MappedNoise` is that mapping in front of a
noise: a point x of object space reads the noise at A x + t. Normals are covectors and map
with the inverse transpose, footprints (Jacobians of the film-to-surface map) with A:

    p -> A p + t,    n -> A^-T n / |A^-T n|,    J -> A J    (so Sigma_f -> A Sigma_f A^T),

and the power spectrum of the mapped noise is S(A^-T xi) / |det A| (the autocorrelation
R(A d) has that transform). The pointwise variance does not change.

Every output of the noise is one of the mapped noise (read at A p + t) except the
gradient, which is a covector and maps back with A^T (chain rule: d/dp n(A p + t) = A^T
(grad n)(A p + t)): solid A^T g; planar A2^T g; surface mode, where the noise gives the
tangential gradient g2 in the frame (t1, t2) of the mapped normal m, it is lifted to
g3 = g2_1 t1(m) + g2_2 t2(m), mapped to A^T g3, and its part in the object's tangent plane
P_n A^T g3 is written in the object's frame tangent_frame(n) (the derivative of the mapped
noise along an object tangent u is g3.(A u) = (A^T g3).u, and A u is tangent to the
mapped surface).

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

from . import _runtime, analytic
from .animation import clock_kwargs
from .args import ArgumentError
from .fractal import check_mode
from .frame import tangent_basis, tangent_frames
from .noise import EvalContext, NoiseBase, check_noise, no_gradient

# no adjoints: nothing here is differentiated (faster compiles, import order irrelevant)
wp.set_module_options({"enable_backward": False})

# |det A| / prod |rows of A| at or below this: the matrix is singular. Relative to the
# matrix's own size (Hadamard's bound |det A| <= prod |rows|), not absolute: a model in
# metres scaled by 3e-10 into noise space has det 2.7e-29 and is perfectly invertible.
SINGULAR = 1.0e-9
# normals over which the surface mode's gradient variance is averaged
SURFACE_NORMALS = 2000


def is_singular(a: np.ndarray) -> bool:
    """Whether the square matrix `a` is singular relative to its size (see `SINGULAR`)."""
    rows = float(np.prod(np.linalg.norm(a, axis=1)))
    return not rows > 0 or not abs(float(np.linalg.det(a))) > SINGULAR * rows


# ---------------------------------------------------------------------------------------
# kernels


def mapping_linear_kernels(dim: int) -> tuple:
    """The dim-D maps of points and gradients: y = A x + t (points; footprint columns with
    t = 0) and the covector A^T g, each in float64 and rounded once."""
    vec, vecd, mat = (wp.vec3, wp.vec3d, wp.mat33d) if dim == 3 else (wp.vec2, wp.vec2d, wp.mat22d)

    def affine(
        x: wp.array(dtype=vec),
        a: mat,
        t: vecd,
        # outputs
        y: wp.array(dtype=vec),
    ):
        tid = wp.tid()
        y[tid] = vec(mat(a) * vecd(x[tid]) + t)  # (every type named in the body: closures)

    def gradient(
        g: wp.array(dtype=vec),
        a_t: mat,
        # outputs
        out: wp.array(dtype=vec),
    ):
        tid = wp.tid()
        out[tid] = vec(mat(a_t) * vecd(g[tid]))

    return (
        wp.kernel(affine, name=f"mapping_affine{dim}_kernel"),
        wp.kernel(gradient, name=f"mapping_gradient{dim}_kernel"),
    )


mapping_affine3_kernel, mapping_gradient3_kernel = mapping_linear_kernels(3)
mapping_affine2_kernel, mapping_gradient2_kernel = mapping_linear_kernels(2)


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
def mapping_surface_gradient_kernel(
    g: wp.array(dtype=wp.vec2),  # in the frame of the mapped normal
    mapped_normals: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),  # object space
    a_t: wp.mat33d,
    # outputs
    out: wp.array(dtype=wp.vec2),
):
    # (t1(n), t2(n)) . A^T (g_1 t1(m) + g_2 t2(m)): the object's tangential gradient
    tid = wp.tid()
    s1, s2 = tangent_basis(wp.normalize(mapped_normals[tid]))
    g3 = wp.vec3d(s1 * g[tid][0] + s2 * g[tid][1])
    v = a_t * g3
    t1, t2 = tangent_basis(wp.normalize(normals[tid]))
    out[tid] = wp.vec2(wp.float32(wp.dot(wp.vec3d(t1), v)), wp.float32(wp.dot(wp.vec3d(t2), v)))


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


class MappedNoise(NoiseBase):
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
            raise ArgumentError("transform", "matrix and offset must be numbers") from exc
        if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] not in (2, 3):
            raise ArgumentError("transform", f"matrix must be 2x2 or 3x3, got shape {a.shape}")
        if t.shape != (len(a),):
            raise ArgumentError("transform", f"offset must have {len(a)} numbers, got {t.shape}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(t))):
            raise ArgumentError("transform", "contains NaN or infinite values")
        if is_singular(a):
            raise ArgumentError("transform", "singular")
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
            raise ArgumentError("mode", f"{mode} noise is {dim}D, this mapping is {self.dim}D")

    def to_noise_space(self, points, normals=None, footprint=None):
        """Host arrays in noise space, float64: (A p + t, A^-T n normalised, A J)."""
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != self.dim:
            raise ArgumentError("points", f"expected shape (N, {self.dim}), got {points.shape}")
        points = points @ self.matrix.T + self.offset
        if normals is not None:
            normals = np.asarray(normals) @ self.inverse  # rows: (A^-T n)^T = n^T A^-1
            length = np.linalg.norm(normals, axis=1, keepdims=True)
            normals = normals / np.where(length > 0, length, 1.0)
        if footprint is not None:
            footprint = np.einsum("ij,njk->nik", self.matrix, np.asarray(footprint))
        return points, normals, footprint

    def outputs(self, mode: str = "solid") -> tuple[str, ...]:
        """The noise's own outputs (the gradient mapped back: module docstring)."""
        self._check_mode(mode)
        return tuple(self.noise.outputs(mode))

    def gradient_to_object(self, g, mapped_normals=None, normals=None) -> np.ndarray:
        """The noise's gradient g (N, k) at A p + t as the mapped noise's, float64: A^T g
        (solid, planar), or in surface mode the object tangent frame's components of
        A^T (g_1 t1(m) + g_2 t2(m)), m the mapped normals, n the object's."""
        g = np.asarray(g, dtype=np.float64)
        if mapped_normals is None:
            return g @ self.matrix  # rows: (A^T g)^T = g^T A
        s1, s2 = tangent_frames(mapped_normals)
        v = (g[:, :1] * s1 + g[:, 1:2] * s2) @ self.matrix
        t1, t2 = tangent_frames(normals)
        return np.stack([np.sum(v * t1, axis=1), np.sum(v * t2, axis=1)], axis=1)

    def _evaluate(self, points, normals, footprint, mode: str, device, output: str, clock=None):
        """The noise at A p + t (arguments and result as in `Noise.evaluate`); a clock is
        the noise's own (a drift moves the pattern in noise space)."""
        mapped, mapped_normals, footprint = self.to_noise_space(points, normals, footprint)
        values = self.noise.evaluate(
            mapped,
            normals=mapped_normals,
            footprint=footprint,
            mode=mode,
            device=device,
            output=output,
            **clock_kwargs(clock),
        )
        if output != "gradient":
            return values
        if mode != "surface":
            return self.gradient_to_object(values).astype(np.float32)
        return self.gradient_to_object(values, mapped_normals, normals).astype(np.float32)

    def _launch(self, ctx: EvalContext, values):
        """The noise at A p + t on device arrays (as in `Noise.launch`): points, normals and
        footprint columns are mapped on the device, then handed to the noise's launch (the
        gradient is mapped back on the device)."""
        mode, output, points, normals = ctx.mode, ctx.output, ctx.points, ctx.normals
        dev = ctx.device
        ctx = ctx.replace(stream=None, scratch=None)
        if points.shape[0] == 0:
            return self.noise.launch(
                EvalContext(points, mode=mode, output=output, device=dev, clock=ctx.clock), values
            )
        if self.dim == 3:
            kernel, vec, a, t = mapping_affine3_kernel, wp.vec3, wp.mat33d, wp.vec3d
        else:
            kernel, vec, a, t = mapping_affine2_kernel, wp.vec2, wp.mat22d, wp.vec2d
        am, zero = a(self.matrix), t(*np.zeros(self.dim))
        p = _run(kernel, points, [am, t(*self.offset)], vec, dev)
        n = None
        if mode == "surface" and normals is not None:
            n = _run(mapping_normal_kernel, normals, [wp.mat33d(self.inverse.T)], wp.vec3, dev)
        fu, fv = ctx.footprint
        ju = None if fu is None else _run(kernel, fu, [am, zero], vec, dev)
        jv = None if fv is None else _run(kernel, fv, [am, zero], vec, dev)
        mapped = ctx.replace(points=p, normals=n, footprint_u=ju, footprint_v=jv)
        if output != "gradient":
            return self.noise.launch(mapped, values)
        g = self.noise.launch(mapped)
        m = points.shape[0]
        if values is None:
            values = wp.empty(m, dtype=wp.vec3 if mode == "solid" else wp.vec2, device=dev)
        if mode == "surface":
            per_point = [g, n, normals]
            shared = [wp.mat33d(self.matrix.T)]
            kernel = mapping_surface_gradient_kernel
        elif self.dim == 3:
            per_point, shared, kernel = [g], [wp.mat33d(self.matrix.T)], mapping_gradient3_kernel
        else:
            per_point, shared, kernel = [g], [wp.mat22d(self.matrix.T)], mapping_gradient2_kernel
        load(dev)
        _runtime.launch_points(kernel, m, per_point, shared, [values], dev)
        return values

    def gradient_covariance(self, mode: str = "solid", truncated: bool = False) -> np.ndarray:
        """E[grad grad^T] of the mapped noise (solid, planar): A^T Sigma_g A."""
        self._check_mode(mode)
        cov = getattr(self.noise, "gradient_covariance", None)
        if cov is None or "gradient" not in self.noise.outputs(mode):
            raise no_gradient(self)
        return self.matrix.T @ cov(mode, truncated) @ self.matrix

    def gradient_variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """E|grad|^2 of the mapped noise: tr(A^T Sigma_g A) in solid and planar mode; in
        surface mode E|P_n A^T P_m g|^2 averaged over object normals n uniform on the
        sphere (m the mapped normal, g the noise's solid gradient). Needs the noise's
        `gradient_covariance` (Gabor noise and octave sums of it have one)."""
        self._check_mode(mode)
        cov = getattr(self.noise, "gradient_covariance", None)
        if cov is None or "gradient" not in self.noise.outputs(mode):
            raise no_gradient(self)
        if mode != "surface":
            return float(np.trace(self.gradient_covariance(mode, truncated)))
        sigma = cov("solid", truncated)
        normals = analytic.sphere_points(SURFACE_NORMALS)
        m = normals @ self.inverse  # rows: (A^-T n)^T
        m /= np.linalg.norm(m, axis=1, keepdims=True)
        eye = np.eye(3)
        total = 0.0
        for nv, mv in zip(normals, m, strict=True):
            op = (eye - np.outer(nv, nv)) @ self.matrix.T @ (eye - np.outer(mv, mv))
            total += float(np.trace(op @ sigma @ op.T))
        return total / len(normals)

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
            raise ArgumentError("xi", f"expected shape (M, {self.dim}), got {xi.shape}")
        # rows: (A^-T xi)^T = xi^T A^-1
        return self.noise.power_spectrum(xi @ self.inverse) / abs(self.det)


__all__ = ["MappedNoise", "lift3", "reference_map", "unit_normals"]

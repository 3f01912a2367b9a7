"""A slow float64 numpy twin of the Gabor kernels' complex noise and its gradient, summed
over every impulse of a block of cells (`GaborNoise.impulses_in_cells`), for the output
tests: the closed-form filtered kernel of `analytic.filtered_kernel` written out term by
term, with the kernels' truncation (q <= -2 ln t) or without it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from warp_kernels import analytic

EPS32 = float(np.finfo(np.float32).eps)


@dataclass
class Reference:
    """One point's complex noise z, gradient (k,) and the sizes tolerances derive from."""

    z: complex
    gradient: np.ndarray
    abs_sum: float  # sum of |term|: the scale of float32 rounding in the sum
    grad_abs_sum: float  # sum of the terms' gradient bounds amp (|C^-1 d| + 2 pi |omega'|)
    third: float  # sum of amp k^3, k = 2 pi |omega'| + |C^-1 d| + sqrt(|C^-1|): 3rd derivative
    max_freq: float  # largest |omega'| of a kept term


def impulses_near(noise, point, dim: int, reach: int = 2):
    """Every impulse of the (2 reach + 1)^dim cells around the point's cell, float64."""
    cell = noise.radius
    centre = np.floor(np.asarray(point, dtype=np.float64)[:dim] / cell).astype(int)
    axes = [np.arange(c - reach, c + reach + 1) for c in centre]
    if dim == 2:
        axes.append(np.array([0]))
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    pos, om, ph = noise.impulses_in_cells(cells, dim=dim, capacity=256)
    return pos[:, :dim].astype(np.float64), om[:, :dim].astype(np.float64), ph.astype(np.float64)


def reference(noise, point, mode: str, normal=None, J=None, truncate=True, reach=2) -> Reference:
    """z and grad value at `point` (float64) as the kernels define them.

    Solid, planar: the filtered kernel c exp(-d^T C^-1 d / 2) exp(i (2 pi omega'.d + phi))
    of every impulse, d = x - x_i. Surface: the slice (Sec. 2): the same in the tangent
    coordinates xs = (t1.d, t2.d) with omega^s, phi^s = phi + 2 pi (d.n) (omega.n) and the
    slice weight exp(-(d.n)^2 / 2p); the gradient is taken in xs, (t1, t2) =
    `analytic.tangent_frame(n)`.
    """
    dim = 2 if mode == "planar" else 3
    x = np.asarray(point, dtype=np.float64)
    pos, om, ph = impulses_near(noise, x, dim, reach)
    p = analytic.envelope_variance(noise.a)
    d = x[None, :] - pos
    extra_q = np.zeros(len(d))
    if mode == "surface":
        n = np.asarray(normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        t1, t2 = analytic.tangent_frame(n)
        frame = np.stack([t1, t2])  # (2, 3)
        dn = d @ n
        ph = ph + 2.0 * math.pi * dn * (om @ n)
        extra_q = dn * dn / p
        d = d @ frame.T
        om = om @ frame.T
        J = np.zeros((2, 2)) if J is None else frame @ np.asarray(J, dtype=np.float64)
    k = d.shape[1]
    J = np.zeros((k, 2)) if J is None else np.asarray(J, dtype=np.float64)
    g_inv = np.linalg.inv(p * np.eye(2) + J.T @ J)
    c_inv = (np.eye(k) - J @ g_inv @ J.T) / p
    kappa = p * math.sqrt(np.linalg.det(g_inv))
    v = om @ J  # (K, 2)
    w = v @ g_inv  # g_inv symmetric
    om_f = om - w @ J.T
    amp = kappa * np.exp(-2.0 * math.pi**2 * p * np.sum(v * w, axis=1))
    cd = d @ c_inv  # C^-1 d (symmetric)
    q = np.sum(d * cd, axis=1) + extra_q
    keep = q <= -2.0 * math.log(noise.truncation) if truncate else np.ones(len(q), bool)
    amp = amp * np.exp(-0.5 * q) * keep
    theta = 2.0 * math.pi * np.sum(om_f * d, axis=1) + ph
    z = np.sum(amp * np.exp(1j * theta))
    grad = np.sum(
        amp[:, None]
        * (-cd * np.cos(theta)[:, None] - 2.0 * math.pi * om_f * np.sin(theta)[:, None]),
        axis=0,
    )
    wf = 2.0 * math.pi * np.linalg.norm(om_f, axis=1)
    kk = wf + np.linalg.norm(cd, axis=1) + math.sqrt(np.abs(c_inv).max())
    return Reference(
        z=complex(z),
        gradient=grad,
        abs_sum=float(np.sum(amp)),
        grad_abs_sum=float(np.sum(amp * (np.linalg.norm(cd, axis=1) + wf))),
        third=float(np.sum(amp * kk**3)),
        max_freq=float(np.max(np.where(keep, np.linalg.norm(om_f, axis=1), 0.0), initial=0.0)),
    )


def ulp32(x: float) -> float:
    """The spacing of float32 numbers at |x|."""
    return float(np.spacing(np.float32(abs(x))))

"""Fractal sums of noise: sum_k gain^k noise_k(x), octave k at frequency * lacunarity^k.

Perlin and wavelet noise sum their octaves inside their kernels (`PerlinNoise`,
`WaveletNoise` take `octaves`, `lacunarity`, `gain`), each octave frequency-clamped with
its own weight (supplement Sec. 1, `clamping.octave_weights`). `Fractal` builds the same
sum out of separate noise objects, which is how Gabor noise gets octaves: every octave is
a `GaborNoise` of its own frequency and seed, and every octave is filtered analytically
with the same pixel footprint (the footprint lives in noise space, so it does not change
with the octave; the octave's kernel width does).

Octaves get independent seeds, so the variance of the sum is sum_k gain^(2k) var_k: that
is what `Fractal.variance` returns, and what tests hold the evaluated sums to.

`Fractal.launch` sums the octaves on the device: each octave's launch writes float32
values, which are accumulated in float64 with weight gain^k and rounded once, the same
arithmetic as `evaluate`'s numpy sum.

The other outputs (`noise.OUTPUTS`) are those every octave defines. The complex noise of
the sum is the sum of the octaves' complex noises, z = sum_k gain^k z_k (Re z is the
value), and the phase, intensity and profiles are read off that sum (not summed: the
phase of a sum is not the sum of the phases); the gradient is sum_k gain^k grad_k. Both
accumulate in float64 and round once, as the value does.
"""

from __future__ import annotations

import sys

import numpy as np
import warp as wp

from . import _runtime, coherence
from .animation import clock_kwargs
from .args import (
    FREQUENCY_RANGE,
    SEED_MAX,
    ArgumentError,
    check_float,
    check_inputs,
    check_mode,
    check_octaves,
    check_seed,
)
from .gabor import GaborNoise
from .noise import (
    OUTPUTS,
    PHASOR_OUTPUTS,
    SCALAR_OUTPUTS,
    EvalContext,
    NoiseBase,
    check_noise,
    no_spectrum,
    phasor_output,
)
from .phasor import phasor_scalar

# no adjoints: nothing here is differentiated (faster compiles, import order irrelevant)
wp.set_module_options({"enable_backward": False})


# ---------------------------------------------------------------------------------------
# what PerlinNoise and WaveletNoise share


def octave_variance_factor(octaves: int, gain: float) -> float:
    """sum_k gain^(2k): the variance of an octave sum over one octave's."""
    return float(sum(gain ** (2 * k) for k in range(octaves)))


def prepare_inputs(points, normals, footprint, mode: str, dtype=np.float64):
    """Validate evaluate()'s inputs and lift them to 3D.

    dtype : of the points and footprint. float32 is what the kernels read: no float64 copy
        of float32 input, and float64 input is rounded once either way, so the values the
        kernels see are the same. Normals are normalised in float64 whatever `dtype` is.

    Returns
    -------
    points : (N, 3) `dtype` (planar points get z = 0)
    normals : (N, 3) float64 unit vectors in surface mode, else None
    footprint : (N, 3, 2) `dtype` (planar footprints get a zero z row), or None
    """
    pts, nrm, length, fp = check_inputs(
        points, normals, footprint, mode, dtype, normals_dtype=np.float64
    )
    n, dim = pts.shape
    if nrm is not None:
        nrm = nrm / length[:, None]
    if dim == 2:
        pts = np.concatenate([pts, np.zeros((n, 1), dtype=pts.dtype)], axis=1)
        if fp is not None:
            fp = np.concatenate([fp, np.zeros((n, 1, 2), dtype=fp.dtype)], axis=1)
    return pts, nrm, fp


# ---------------------------------------------------------------------------------------
# kernels


def fractal_accumulate_vec_kernel(vec, vecd, name: str):
    """total += gain^k v_k in float64, as evaluate's numpy sum: the values' octaves (vec
    float32) or the gradient's (vec2, vec3)."""

    def kernel(
        octave_value: wp.array(dtype=vec),
        weight: wp.float64,
        # outputs
        total: wp.array(dtype=vecd),
    ):
        tid = wp.tid()
        g = vec(octave_value[tid])  # (both types named in the body: closure variables)
        total[tid] = total[tid] + vecd(g) * weight

    return wp.kernel(kernel, name=name)


def fractal_round_vec_kernel(vec, vecd, name: str):
    """The float64 sum rounded once to float32 (scalars or vectors)."""

    def kernel(
        total: wp.array(dtype=vecd),
        # outputs
        values: wp.array(dtype=vec),
    ):
        tid = wp.tid()
        t = vecd(total[tid])
        values[tid] = vec(t)

    return wp.kernel(kernel, name=name)


fractal_accumulate_kernel = fractal_accumulate_vec_kernel(
    wp.float32, wp.float64, "fractal_accumulate_kernel"
)
fractal_accumulate2_kernel = fractal_accumulate_vec_kernel(
    wp.vec2, wp.vec2d, "fractal_accumulate_2d_kernel"
)
fractal_accumulate3_kernel = fractal_accumulate_vec_kernel(
    wp.vec3, wp.vec3d, "fractal_accumulate_3d_kernel"
)
fractal_round_kernel = fractal_round_vec_kernel(wp.float32, wp.float64, "fractal_round_kernel")
fractal_round2_kernel = fractal_round_vec_kernel(wp.vec2, wp.vec2d, "fractal_round_2d_kernel")
fractal_round3_kernel = fractal_round_vec_kernel(wp.vec3, wp.vec3d, "fractal_round_3d_kernel")


@wp.kernel
def fractal_accumulate_complex_kernel(
    z: wp.array(dtype=wp.vec2),
    weight: wp.float64,
    # outputs
    total_re: wp.array(dtype=wp.float64),
    total_im: wp.array(dtype=wp.float64),
):
    # the complex sum of octaves, in float64
    tid = wp.tid()
    total_re[tid] = total_re[tid] + wp.float64(z[tid][0]) * weight
    total_im[tid] = total_im[tid] + wp.float64(z[tid][1]) * weight


@wp.kernel
def fractal_phasor_kernel(
    total_re: wp.array(dtype=wp.float64),
    total_im: wp.array(dtype=wp.float64),
    output: int,
    # outputs
    values: wp.array(dtype=wp.float32),
):
    # z rounded once to float32, then the output read off it (phasor_scalar)
    tid = wp.tid()
    z = wp.vec2(wp.float32(total_re[tid]), wp.float32(total_im[tid]))
    values[tid] = phasor_scalar(z, output)


def load(device=None) -> None:
    """Compile and load the octave-sum kernels once for `device`."""
    _runtime.load_modules([sys.modules[__name__]], _runtime.resolve_device(device))


# ---------------------------------------------------------------------------------------
# the wrapper


def device_inputs(pts, nrm, fp, device: str) -> list:
    """[points, normals, footprint_u, footprint_v] as vec3 Warp arrays on `device`.

    An absent input (None) becomes a length-1 placeholder, which `_runtime.launch_points`
    passes to every CPU chunk unsliced.
    """

    def put(arr):
        return wp.array(np.ascontiguousarray(arr, dtype=np.float32), dtype=wp.vec3, device=device)

    placeholder = wp.zeros(1, dtype=wp.vec3, device=device)
    return [
        put(pts),
        put(nrm) if nrm is not None else placeholder,
        put(fp[:, :, 0]) if fp is not None else placeholder,
        put(fp[:, :, 1]) if fp is not None else placeholder,
    ]


def _gabor_octave(base: GaborNoise, frequency: float, seed: int) -> GaborNoise:
    period = base.period
    if period is not None:
        period = [p for p in period if p > 0] if np.all(period[2:] == 0) else list(period)
    return GaborNoise(
        frequency=frequency,
        bandwidth=base.bandwidth,
        impulses=base.impulses,
        spectrum=base.spectrum,
        direction=tuple(base.direction),
        angle=base.angle,
        truncation=base.truncation,
        seed=seed,
        period=period,
        band=base.band,
        speed=base.speed,  # every octave boils at the same cycles per loop ...
        drift=tuple(base.drift),  # ... and moves with the same velocity
    )


def _copy_octave(base, frequency: float, seed: int):
    """A single-octave copy of a baseline noise at another frequency and seed."""
    kwargs = base.constructor_args()
    kwargs.update(frequency=frequency, seed=seed, octaves=1)
    return type(base)(**kwargs)


class Fractal(NoiseBase):
    """sum_{k < octaves} gain^k noise_k, noise_k at frequency * lacunarity^k.

    Parameters
    ----------
    base : GaborNoise, PerlinNoise, WaveletNoise, or callable
        A noise object, copied per octave at the scaled frequency with seed + k; or a
        factory ``base(frequency, seed) -> noise`` (then `frequency` is required).
    octaves : int in [1, 16]
    lacunarity : float in (1, 16]
        Frequency ratio of successive octaves.
    gain : float in (0, 1]
        Amplitude ratio of successive octaves.
    frequency, seed : optional
        The first octave's frequency and seed; default to the base object's.

    `evaluate` hands the same footprint to every octave, which filters (Gabor) or clamps
    (Perlin, wavelet) for its own frequency.
    """

    def __init__(self, base, octaves=4, lacunarity=2.0, gain=0.5, frequency=None, seed=None):
        self.octaves, self.lacunarity, self.gain = check_octaves(octaves, lacunarity, gain)
        if callable(base) and not hasattr(base, "evaluate"):
            if frequency is None:
                raise ArgumentError("frequency", "required when base is a factory")
            make = base
        elif isinstance(base, GaborNoise):

            def make(f, s):
                return _gabor_octave(base, f, s)

        elif hasattr(base, "constructor_args"):
            if getattr(base, "octaves", 1) != 1:
                raise ArgumentError("base", "give a single-octave noise; Fractal adds the octaves")

            def make(f, s):
                return _copy_octave(base, f, s)

        else:
            raise ArgumentError("base", f"not a noise object or factory: {type(base).__name__}")
        f0 = base.frequency if frequency is None else frequency
        self.frequency = check_float("frequency", f0, *FREQUENCY_RANGE)
        s0 = getattr(base, "seed", 0) if seed is None else seed
        self.seed = check_seed(s0)
        # octave seeds wrap within the 64 bits a seed has
        self.layers = [
            make(self.frequency * self.lacunarity**k, (self.seed + k) & SEED_MAX)
            for k in range(self.octaves)
        ]
        for layer in self.layers:
            check_noise(layer)

    def outputs(self, mode: str = "solid") -> tuple[str, ...]:
        """The outputs every octave defines (all of them for Gabor octaves)."""
        check_mode(mode)
        each = [set(layer.outputs(mode)) for layer in self.layers]
        return tuple(o for o in OUTPUTS if all(o in s for s in each))

    def _sum(self, points, normals, footprint, mode, device, output, clock) -> np.ndarray:
        total = 0.0
        at = clock_kwargs(clock)
        for k, layer in enumerate(self.layers):
            kw = dict(mode=mode, device=device, output=output, **at)
            v = layer.evaluate(points, normals, footprint, **kw)
            total = total + v.astype(np.float64) * self.gain**k
        return np.asarray(total, dtype=np.float32)

    def _evaluate(self, points, normals, footprint, mode: str, device, output: str, clock=None):
        """Octave sum at points: same arguments and result as `GaborNoise.evaluate`; every
        octave at the same clock (each turns its own impulses)."""
        args = (points, normals, footprint, mode, device)
        if output in ("value", "quadrature", "gradient"):
            return self._sum(*args, output, clock)
        # the phase, intensity and profiles of the complex sum
        re = im = 0.0
        for k, layer in enumerate(self.layers):
            if isinstance(layer, GaborNoise):
                z = layer.evaluate_complex(*args, clock=clock).astype(np.float64)
                zr, zi = z[:, 0], z[:, 1]
            else:
                kw = dict(mode=mode, device=device, **clock_kwargs(clock))
                zr = layer.evaluate(*args[:3], **kw, output="value").astype(np.float64)
                zi = layer.evaluate(*args[:3], **kw, output="quadrature").astype(np.float64)
            re = re + zr * self.gain**k
            im = im + zi * self.gain**k
        return phasor_output(np.asarray(re, np.float32), np.asarray(im, np.float32), output)

    def _launch(self, ctx: EvalContext, values):
        """Octave sum on device arrays (as `GaborNoise.launch`), summed on the device."""
        mode, output, dev = ctx.mode, ctx.output, ctx.device
        ctx = ctx.replace(stream=None, scratch=None)
        n = ctx.points.shape[0]
        vec = wp.vec3 if mode == "solid" else wp.vec2
        if values is None:
            values = wp.empty(n, dtype=vec if output == "gradient" else wp.float32, device=dev)
        if n == 0:
            return values
        load(dev)
        cell = None
        if coherence.wants_order(n, dev, None):
            cell = self._finest_inv_cell(3 if mode != "planar" else 2)
        if cell is not None:
            # one spatial sort for every octave (each would sort alone): by the finest
            # octave's cells, whose Morton order groups every coarser octave's cells too
            return coherence.in_spatial_order(ctx, values, cell, self.launch)
        if output == "gradient":
            return self._launch_gradient(ctx, values, vec, n, dev)
        if output in PHASOR_OUTPUTS:
            return self._launch_phasor(ctx, values, output, n, dev)
        total = wp.zeros(n, dtype=wp.float64, device=dev)
        octave = wp.empty(n, dtype=wp.float32, device=dev)
        for k, layer in enumerate(self.layers):
            layer.launch(ctx.replace(output="value"), octave)
            weight = wp.float64(self.gain**k)
            _runtime.launch_points(fractal_accumulate_kernel, n, [octave], [weight], [total], dev)
        _runtime.launch_points(fractal_round_kernel, n, [total], [], [values], dev)
        return values

    def _finest_inv_cell(self, dim: int):
        """The Gabor cells' inverse size of the finest octave, or None when an octave is
        not Gabor noise (Perlin and wavelet launches do not sort their points)."""
        if not all(isinstance(layer, GaborNoise) for layer in self.layers):
            return None
        cells = [layer.params(dim).inv_cell for layer in self.layers]
        return max(cells, key=lambda c: c[0])

    def _launch_gradient(self, ctx: EvalContext, values, vec, n: int, dev: str):
        accumulate, round_ = (
            (fractal_accumulate3_kernel, fractal_round3_kernel)
            if vec == wp.vec3
            else (fractal_accumulate2_kernel, fractal_round2_kernel)
        )
        total = wp.zeros(n, dtype=wp.vec3d if vec == wp.vec3 else wp.vec2d, device=dev)
        octave = wp.empty(n, dtype=vec, device=dev)
        for k, layer in enumerate(self.layers):
            layer.launch(ctx.replace(output="gradient"), octave)
            weight = wp.float64(self.gain**k)
            _runtime.launch_points(accumulate, n, [octave], [weight], [total], dev)
        _runtime.launch_points(round_, n, [total], [], [values], dev)
        return values

    def _launch_phasor(self, ctx: EvalContext, values, output: str, n: int, dev: str):
        re = wp.zeros(n, dtype=wp.float64, device=dev)
        im = wp.zeros(n, dtype=wp.float64, device=dev)
        z = wp.empty(n, dtype=wp.vec2, device=dev)
        octave = wp.empty(n, dtype=wp.float32, device=dev)
        for k, layer in enumerate(self.layers):
            weight = wp.float64(self.gain**k)
            if isinstance(layer, GaborNoise):
                # one complex launch: `scratch` holds the octave's z afterwards
                layer.launch(ctx.replace(output="quadrature", scratch=z), octave)
                _runtime.launch_points(
                    fractal_accumulate_complex_kernel, n, [z], [weight], [re, im], dev
                )
            else:
                for part, total in (("value", re), ("quadrature", im)):
                    layer.launch(ctx.replace(output=part), octave)
                    _runtime.launch_points(
                        fractal_accumulate_kernel, n, [octave], [weight], [total], dev
                    )
        code = SCALAR_OUTPUTS.index(output)
        _runtime.launch_points(fractal_phasor_kernel, n, [re, im], [code], [values], dev)
        return values

    def gradient_covariance(self, mode: str = "solid", truncated: bool = False) -> np.ndarray:
        """sum_k gain^(2k) E[grad_k grad_k^T] (solid, planar; octaves with one)."""
        check_mode(mode)
        return sum(
            self.gain ** (2 * k) * layer.gradient_covariance(mode, truncated)
            for k, layer in enumerate(self.layers)
        )

    def gradient_variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """sum_k gain^(2k) E|grad_k|^2: independent zero-mean octaves."""
        check_mode(mode)
        return float(
            sum(
                self.gain ** (2 * k) * layer.gradient_variance(mode=mode, truncated=truncated)
                for k, layer in enumerate(self.layers)
            )
        )

    def variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """sum_k gain^(2k) var_k: the octaves are independent (their seeds differ)."""
        check_mode(mode)
        return float(
            sum(
                self.gain ** (2 * k) * layer.variance(mode=mode, truncated=truncated)
                for k, layer in enumerate(self.layers)
            )
        )

    def has_spectrum(self) -> bool:
        return all(layer.has_spectrum() for layer in self.layers)

    def power_spectrum(self, xi) -> np.ndarray:
        """sum_k gain^(2k) S_k(xi): independent octaves add their spectra."""
        if not self.has_spectrum():
            raise no_spectrum(self)
        xi = np.atleast_2d(np.asarray(xi, dtype=np.float64))
        total = np.zeros(len(xi))
        for k, layer in enumerate(self.layers):
            w = self.gain**k
            total += w * w * layer.power_spectrum(xi)
        return total

"""The noise interface: what renders, bakes and the service may ask of a noise object.

pbrt-v4's textures see only a texture context; here a noise sees points, normals and
Gaussian footprints J (columns = the filter's 1-sigma axes in noise space, Sigma_f = J J^T),
in one of three modes: "planar" (2D points), "solid" (3D points) and "surface" (3D points
on a surface with its normals; Eqn 14's projected noise for Gabor noise). Every noise of
the core implements `Noise`: `GaborNoise`, `PerlinNoise`, `WaveletNoise`, the octave sum
`Fractal`, and `MappedNoise` (an object-to-noise map in front of any of them).

Two entry points evaluate the same kernels:

- `evaluate` takes host arrays of any float type, checks them and returns numpy values;
- `launch` takes an `EvalContext` of Warp arrays already on the device (the renderer's
  hits), checks only their dtypes and returns a Warp array, with no copy to the host.
  A wrapper (an octave sum, a mapping, the service's proxies) hands the context on,
  changed where it changes something (`EvalContext.replace`), never restated.

`variance(mode, truncated)` is the variance of the unfiltered noise, which colour maps
and grey images normalise by; `truncated=True` applies the energy Gabor kernels lose by
being cut at t (noises without truncation return the same number either way).
`power_spectrum(xi)` is the analytic spectrum S(xi) (Eqns 9, 12); only noises whose
`has_spectrum()` is true define it (Perlin and wavelet noise have none in closed form,
so an octave sum or a mapping of them has none either).

`output` picks what is evaluated (`OUTPUTS`): the value, or one of the complex noise's
outputs, or the gradient. Random-phase Gabor noise is the real part of a sum of complex
kernels z = sum_i w_i exp(-pi a^2 |x - x_i|^2) exp(i (2 pi omega_i.(x - x_i) + phi_i));
`quadrature` is Im z, `intensity` |z|, `phase` arg z in (-pi, pi] (0 where z = 0), and
`sine`, `square`, `sawtooth` are the phasor profiles of the phase (Tricard et al. 2019):
sin(phase), the sign of sin(phase) (+1 at 0), phase / pi. `gradient` is d value / d x:
(N, 3) in solid mode, (N, 2) in planar mode and, in surface mode, (N, 2) in the tangent
frame (t1, t2) = `analytic.tangent_frame(n / |n|)`. `outputs(mode)` says which of them a
noise defines; `check_output` raises ArgumentError("output", ...) for any other.
`gradient_variance(mode, truncated)` is E|grad n|^2 of the unfiltered noise.

Time (`animation`): `evaluate(..., time=t, loop=T, shutter=s)` and an `EvalContext`'s
`clock` ask for the frame at t of a noise that animates (Gabor noise: its impulses'
phases turn k_i cycles per loop, `GaborNoise(speed=..., drift=...)`), averaged over the
shutter. time None (the default) is the still noise; a noise that does not animate
(Perlin, wavelet) refuses a time with an ArgumentError naming `time`. `AtTime` fixes a
clock for every call of a noise (what the service hands renders and bakes).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import numpy as np

from . import _runtime
from .animation import Clock, check_clock, clock_kwargs
from .args import ArgumentError, check_mode

SCALAR_OUTPUTS = ("value", "quadrature", "phase", "intensity", "sine", "square", "sawtooth")
VECTOR_OUTPUTS = ("gradient",)
OUTPUTS = SCALAR_OUTPUTS + VECTOR_OUTPUTS
# the outputs computed from the complex noise z (the value is Re z, but has its own kernel)
PHASOR_OUTPUTS = SCALAR_OUTPUTS[1:]
# what one kernel pass sums for an output (`output_kind`): the value Re z, the complex
# noise z = (Re z, Im z) that every phasor output is read off, or the gradient
KIND_VALUE = 0
KIND_COMPLEX = 1
KIND_GRADIENT = 2
KINDS = ("value", "complex", "gradient")


@dataclasses.dataclass(frozen=True)
class EvalContext:
    """What a noise sees of its points on the device (pbrt-v4's TextureEvalContext).

    points : wp.array of vec3 (vec2 in planar mode), length N
    normals : wp.array of vec3 (surface mode), or None
    footprint_u, footprint_v : wp.array of vec3 (vec2 planar): J's columns, or None for
        the unfiltered noise
    mode : "planar", "solid" or "surface"
    output : one of the noise's `outputs(mode)`
    device : Warp device name; None means CUDA when present, else the CPU
    stream : CUDA stream to launch on without waiting (the caller synchronises), or None
    scratch : wp.array of vec2, length >= N, on `device`: where a complex output keeps z
        between its kernels (None allocates it; give one with `stream`)
    clock : `animation.Clock` (time, loop, shutter), or None for the still noise
    """

    points: Any
    normals: Any = None
    footprint_u: Any = None
    footprint_v: Any = None
    mode: str = "solid"
    output: str = "value"
    device: Any = None
    stream: Any = None
    scratch: Any = None
    clock: Clock | None = None

    @property
    def footprint(self) -> tuple:
        """(footprint_u, footprint_v)."""
        return self.footprint_u, self.footprint_v

    def replace(self, **changes) -> EvalContext:
        """This context with some fields changed (a wrapper's mapped points, another
        output, the device resolved)."""
        return dataclasses.replace(self, **changes)


@runtime_checkable
class Noise(Protocol):
    """A noise field of the core (see the module docstring for the conventions)."""

    def evaluate(
        self,
        points,
        normals=None,
        footprint=None,
        mode: str = "solid",
        device=None,
        *,
        output: str = "value",
        time=None,
        loop: float = 1.0,
        shutter: float = 0.0,
    ) -> np.ndarray:
        """Values at host points.

        points : (N, 3) float, or (N, 2) in planar mode
        normals : (N, 3) float, required in surface mode
        footprint : (N, 3, 2) float, or (N, 2, 2) in planar mode, optional (None: unfiltered)
        output : one of `outputs(mode)`
        time, loop, shutter : the frame (`animation.check_clock`); time None: still
        Returns (N,) float32, or (N, output_width(output, mode)) float32 for `gradient`.
        """
        ...

    def launch(self, ctx: EvalContext, values=None):
        """Values at device points (`ctx`), on the device.

        values : wp.array of float32 (N,) to write into, or None to allocate one; for
            `gradient` a wp.array of vec3 (solid) or vec2 (planar, surface)
        Returns values : wp.array of float32 (N,) (vec3 / vec2 for `gradient`).
        """
        ...

    def outputs(self, mode: str = "solid") -> tuple[str, ...]:
        """The outputs (of `OUTPUTS`) this noise defines in `mode`."""
        ...

    def gradient_variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """E|grad n|^2 of the unfiltered noise in `mode` (the tangential gradient in surface
        mode); raises NotImplementedError where `gradient` is not among `outputs(mode)`."""
        ...

    def variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """Variance of the unfiltered noise in `mode`."""
        ...

    def has_spectrum(self) -> bool:
        """Whether `power_spectrum` is defined for this noise."""
        ...

    def power_spectrum(self, xi) -> np.ndarray:
        """S(xi) at frequencies xi (M, n), n = 2 planar, 3 solid; raises NotImplementedError
        where `has_spectrum()` is false."""
        ...


class NoiseBase:
    """The entry points of a core noise, written once: `evaluate` and `launch` check the
    mode (through `outputs`, so that a noise's own mode checks come first) and the output,
    `launch` resolves the device, and each hands on to the noise's own `_evaluate` /
    `_launch`, which may take them as checked."""

    def evaluate(
        self,
        points,
        normals=None,
        footprint=None,
        mode="solid",
        device=None,
        *,
        output="value",
        time=None,
        loop=1.0,
        shutter=0.0,
    ):
        """Values at host points (`Noise.evaluate`)."""
        self.outputs(mode)
        check_output(self, output, mode)
        clock = check_clock(time, loop, shutter)
        return self._evaluate(points, normals, footprint, mode, device, output, clock)

    def launch(self, ctx: EvalContext, values=None):
        """Values at device points (`Noise.launch`)."""
        self.outputs(ctx.mode)
        check_output(self, ctx.output, ctx.mode)
        if ctx.clock is not None and not isinstance(ctx.clock, Clock):
            raise ArgumentError("time", "the context's clock must be an animation.Clock")
        return self._launch(ctx.replace(device=_runtime.resolve_device(ctx.device)), values)

    def _evaluate(self, points, normals, footprint, mode: str, device, output: str, clock):
        raise NotImplementedError

    def _launch(self, ctx: EvalContext, values):
        raise NotImplementedError


class ForwardingNoise:
    """A noise that is another one (`self.noise`) but for what a subclass overrides: every
    method of `Noise` forwards to the wrapped noise, so that a proxy (a request's filter
    switch, a cancellable evaluation, a cost probe) writes only what it changes."""

    def __init__(self, noise):
        self.noise = noise

    def evaluate(self, points, *args, **kwargs):
        return self.noise.evaluate(points, *args, **kwargs)

    def launch(self, ctx: EvalContext, values=None):
        return self.noise.launch(ctx, values)

    def outputs(self, mode: str = "solid") -> tuple[str, ...]:
        return self.noise.outputs(mode)

    def variance(self, mode: str = "solid", truncated: bool = False) -> float:
        return float(self.noise.variance(mode, truncated=truncated))

    def gradient_variance(self, mode: str = "solid", truncated: bool = False) -> float:
        return float(self.noise.gradient_variance(mode, truncated=truncated))

    def has_spectrum(self) -> bool:
        return self.noise.has_spectrum()

    def power_spectrum(self, xi) -> np.ndarray:
        return self.noise.power_spectrum(xi)


class AtTime(ForwardingNoise):
    """`noise` at one frame: every evaluation and launch reads it at `clock` (a call's
    own time, if it gives one, is refused: the frame is this object's)."""

    def __init__(self, noise, clock: Clock | None):
        super().__init__(noise)
        self.clock = clock

    def evaluate(self, points, *args, time=None, loop=None, shutter=None, **kwargs):
        if (time, loop, shutter) != (None, None, None):
            raise ArgumentError("time", "this noise is fixed at one frame")
        return self.noise.evaluate(points, *args, **kwargs, **clock_kwargs(self.clock))

    def launch(self, ctx: EvalContext, values=None):
        return self.noise.launch(ctx.replace(clock=self.clock), values)


def check_noise(noise) -> None:
    """Raise ArgumentError("noise", ...) unless `noise` implements `Noise`."""
    if not isinstance(noise, Noise):
        raise ArgumentError(
            "noise",
            "expected a noise object (evaluate, launch, outputs, variance, "
            "gradient_variance, has_spectrum, power_spectrum: warp_kernels.noise.Noise), "
            f"got {type(noise).__name__}",
        )


def no_spectrum(noise) -> NotImplementedError:
    """The error `power_spectrum` raises for a noise with no analytic spectrum."""
    return NotImplementedError(f"{type(noise).__name__} has no analytic power spectrum")


def no_gradient(noise) -> NotImplementedError:
    """The error `gradient_variance` raises for a noise with no gradient output."""
    return NotImplementedError(f"{type(noise).__name__} has no gradient output")


def output_width(output: str, mode: str) -> int:
    """Components of `output` per point: 1 for a scalar output; `gradient`: 3 in solid
    mode, 2 in planar and surface mode (the tangent plane)."""
    check_mode(mode)
    if output in VECTOR_OUTPUTS:
        return 3 if mode == "solid" else 2
    if output in SCALAR_OUTPUTS:
        return 1
    raise ArgumentError("output", f"must be one of {', '.join(OUTPUTS)}, got {output!r}")


def check_output(noise, output: str, mode: str) -> None:
    """Raise ArgumentError("output", ...) unless `noise` defines `output` in `mode`."""
    if not isinstance(output, str) or output not in OUTPUTS:
        raise ArgumentError("output", f"must be one of {', '.join(OUTPUTS)}, got {output!r}")
    defined = noise.outputs(mode)
    if output not in defined:
        raise ArgumentError(
            "output",
            f"{type(noise).__name__} does not define {output!r} in {mode} mode "
            f"(it defines {', '.join(defined)})",
        )


def output_kind(output: str) -> int:
    """The pass (KIND_*) that computes `output`."""
    if output == "value":
        return KIND_VALUE
    if output in PHASOR_OUTPUTS:
        return KIND_COMPLEX
    return KIND_GRADIENT


def phasor_output(re, im, output: str) -> np.ndarray:
    """One of PHASOR_OUTPUTS (or `value`) from the complex noise re + i im, in float32:
    the numpy twin of `phasor.phasor_scalar` (octave sums finish with it)."""
    re = np.asarray(re, dtype=np.float32)
    im = np.asarray(im, dtype=np.float32)
    if output == "value":
        return re.copy()
    if output == "quadrature":
        return im.copy()
    r = np.sqrt(re * re + im * im).astype(np.float32)
    if output == "intensity":
        return r
    zero = r == 0
    if output in ("phase", "sawtooth"):
        ph = np.where(zero, np.float32(0), np.arctan2(im, re)).astype(np.float32)
        ph = np.where(ph <= -np.float32(np.pi), np.float32(np.pi), ph).astype(np.float32)
        return ph if output == "phase" else (ph / np.float32(np.pi)).astype(np.float32)
    if output == "sine":
        return np.where(zero, np.float32(0), im / np.where(zero, 1, r)).astype(np.float32)
    if output == "square":
        return np.where(im >= 0, np.float32(1), np.float32(-1)).astype(np.float32)
    raise ArgumentError("output", f"not a phasor output: {output!r}")


__all__ = [
    "OUTPUTS",
    "AtTime",
    "EvalContext",
    "ForwardingNoise",
    "NoiseBase",
    "SCALAR_OUTPUTS",
    "VECTOR_OUTPUTS",
    "Noise",
    "check_noise",
    "check_output",
    "no_gradient",
    "no_spectrum",
    "output_width",
    "phasor_output",
]

"""From a request's noise parameters to a core noise object.

Request parsing only: the type picks the core class, the parameters it does not take are
422s naming the field, octaves of Gabor noise become the core's `Fractal`, and a
`transform` becomes the core's `MappedNoise` (the object-to-noise map lives in
`warp_kernels.mapping`, where renders and bakes read it too). The noise math is the core's.
"""

from __future__ import annotations

import functools
import inspect
from dataclasses import dataclass

import numpy as np

import warp_kernels
from service.problems import Problem
from service.schemas import MODES, NoiseParams
from warp_kernels import animation, mapping
from warp_kernels.args import ArgumentError
from warp_kernels.noise import AtTime, ForwardingNoise
from warp_kernels.noise import check_output as core_check_output

_NOISE_ARGS = (
    "frequency",
    "bandwidth",
    "impulses",
    "spectrum",
    "direction",
    "angle",
    "truncation",
    "seed",
    "period",
    "band",
    "speed",
    "drift",
)
_CLASSES = {"gabor": "GaborNoise", "perlin": "PerlinNoise", "wavelet": "WaveletNoise"}


def available_types() -> list[str]:
    """Noise types whose class `warp_kernels` exports right now."""
    return [t for t, cls in _CLASSES.items() if hasattr(warp_kernels, cls)]


def noise_class(kind: str):
    cls = getattr(warp_kernels, _CLASSES[kind], None)
    if cls is None:
        raise Problem(
            422,
            f"type: {kind} noise is not available yet (available: {', '.join(available_types())})",
            field="noise.type",
            kind="not-available",
        )
    return cls


def check_gradient(noise, mode: str, field: str) -> None:
    """A 422 naming `field` (a bake's normal_map, a render's bump) unless the noise defines
    the core's "gradient" output in `mode` (`warp_kernels.noise.check_output`)."""
    try:
        core_check_output(noise.noise if isinstance(noise, BuiltNoise) else noise, "gradient", mode)
    except ArgumentError as exc:
        # the field is the request's, not `output`
        raise Problem(422, f"{field}: {exc.detail}", field=field) from exc


def affine(transform, dim: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The transform as (A (dim, dim), t (dim,)); planar mode keeps the (x, y) block."""
    if transform is None:
        return None
    if transform.matrix is not None:
        m = np.asarray(transform.matrix, dtype=np.float64)
        a, t = m[:3, :3], m[:3, 3]
    else:
        s = 1.0 if transform.scale is None else transform.scale
        a = np.diag(np.broadcast_to(np.asarray(s, dtype=np.float64), (3,)))
        t = np.zeros(3) if transform.offset is None else np.asarray(transform.offset, float)
    a, t = a[:dim, :dim], t[:dim]
    if mapping.is_singular(a):  # relative to its own size, as the core's MappedNoise checks
        raise Problem(422, "transform: singular in this mode", field="noise.transform")
    return a, t


@dataclass
class BuiltNoise(ForwardingNoise):
    """The noise of a request: the core object (a `MappedNoise` when the request has a
    transform) and the request's filter switch.

    It is a `warp_kernels.noise.Noise` itself (each method is the core object's), so that
    routes hand it to renders, bakes and `evaluate` as they would the core object.
    """

    noise: warp_kernels.Noise
    filter: bool

    @property
    def transform(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(A, t) of the object-to-noise map, or None."""
        if isinstance(self.noise, warp_kernels.MappedNoise):
            return self.noise.matrix, self.noise.offset
        return None


def clock_of(params: NoiseParams, time=None) -> animation.Clock | None:
    """The request's frame (`time` overrides params.time: a texture's frames), or None
    for the still noise; a 422 naming the field it cannot be."""
    t = params.time if time is None else time
    try:
        clock = animation.check_clock(t, params.loop, params.shutter)
    except ArgumentError as exc:
        raise Problem(422, f"noise.{exc}", field=f"noise.{exc.field}") from exc
    if clock is not None and params.type != "gabor":
        raise Problem(
            422,
            f"noise.time: {params.type} noise does not animate (gabor noise does)",
            field="noise.time",
        )
    return clock


def build(
    params: NoiseParams,
    dim: int,
    period=None,
    max_octaves: int = 16,
    max_impulses: float = float("inf"),
    time=None,
) -> BuiltNoise:
    """The core noise object for `params`; `period` (noise space) overrides params.period,
    `time` params.time. A frame's noise is the core's at its clock (`AtTime`), inside the
    transform (the drift moves the pattern in noise space).

    Gabor octaves are the core's `Fractal` (octave k: frequency F0 lacunarity^k, seed + k,
    each filtered analytically with the same footprint); Perlin and wavelet noise sum
    their octaves in their own kernels. A parameter the chosen type does not take is a
    422 rather than silently ignored.
    """
    if params.octaves > max_octaves:
        raise Problem(422, f"octaves: at most {max_octaves} on this server", field="noise.octaves")
    if params.impulses > max_impulses:
        raise Problem(
            422, f"impulses: at most {max_impulses:g} on this server", field="noise.impulses"
        )
    cls = noise_class(params.type)
    accepted = set(inspect.signature(cls).parameters)
    for name in sorted(params.model_fields_set & (set(_NOISE_ARGS) | {"tile_size"})):
        if name not in accepted and getattr(params, name) is not None:
            raise Problem(
                422, f"{name}: not a parameter of {params.type} noise", field=f"noise.{name}"
            )
    args = {k: getattr(params, k) for k in (*_NOISE_ARGS, "tile_size") if k in accepted}
    args = {k: v for k, v in args.items() if v is not None or k == "period"}
    if period is not None:
        args["period"] = period
    try:
        if params.type == "gabor":
            noise = warp_kernels.GaborNoise(**args)
            if params.octaves > 1:
                noise = warp_kernels.Fractal(
                    noise, octaves=params.octaves, lacunarity=params.lacunarity, gain=params.gain
                )
        else:
            noise = cls(
                **args, octaves=params.octaves, lacunarity=params.lacunarity, gain=params.gain
            )
    except ArgumentError as exc:  # the core's own checks
        field = f"noise.{exc.field}" if exc.field and exc.field.isidentifier() else "noise"
        raise Problem(422, str(exc), field=field) from exc
    clock = clock_of(params, time)
    if clock is not None:
        noise = AtTime(noise, clock)
    transform = affine(params.transform, dim)
    if transform is not None:
        noise = warp_kernels.MappedNoise(noise, *transform)
    return BuiltNoise(noise, params.filter)


def check_output(noise: BuiltNoise, output: str, mode: str, kind: str, asked=None) -> None:
    """A 422 naming `output` unless the noise defines `output` in `mode` (the core's
    `outputs(mode)`, asked before any work); `asked` is the output as the request named it
    when it differs (a texture's `normal` needs the planar `gradient`)."""
    defined = noise.outputs(mode)
    if output not in defined:
        name = asked or output
        needs = f" (it needs the {output})" if asked else ""
        raise Problem(
            422,
            f"output: {kind} noise has no {name!r} in {mode} mode{needs}; it has "
            f"{', '.join(defined)}",
            field="output",
        )


@functools.cache
def outputs_by_type() -> dict[str, dict[str, list[str]]]:
    """{noise type: {mode: outputs}} of the default noise of each available type (octave
    sums and transforms keep their noise's outputs): what /v1/info lists."""
    out = {}
    for kind in available_types():
        noise = build(NoiseParams(type=kind), 3)
        out[kind] = {mode: list(noise.outputs(mode)) for mode in MODES}
    return out


def build_for_mesh(
    params: NoiseParams, mode: str, *, max_octaves: int, max_impulses: float
) -> BuiltNoise:
    """The noise of a render or bake: any type, octave sum and transform (object to noise
    space, applied to each hit point, normal and footprint). In `uv` mode the noise is
    planar over texture coordinates, where a 3D transform has no meaning: a 422."""
    if mode == "uv" and params.transform is not None:
        raise Problem(
            422,
            "transform: not available in uv mode (scale the uvs instead)",
            field="noise.transform",
        )
    return build(params, 3, max_octaves=max_octaves, max_impulses=max_impulses)

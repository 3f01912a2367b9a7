"""The noise every endpoint takes (`NoiseParams`) and its transform; defaults and ranges
are the core's own (`warp_kernels.args.GABOR_RANGES`, the constructors' signatures)."""

from __future__ import annotations

import inspect
import math
from typing import Annotated, Literal

from pydantic import BaseModel, Field, model_validator

from service.schemas.common import (
    MAX_COORDINATE,
    MAX_PERIOD_CELLS,
    MAX_SCALE,
    Coordinate,
    Finite,
    Period,
    Point3,
    Scale,
    Vec3,
)
from warp_kernels import Fractal, GaborNoise, analytic, animation
from warp_kernels.args import (
    GABOR_RANGES,
    GAIN_RANGE,
    LACUNARITY_RANGE,
    MAX_OCTAVES,
    ArgumentError,
    check_direction,
)
from warp_kernels.mapping import SINGULAR
from warp_kernels.wavelet import MAX_TILE, MIN_TILE


class Transform(BaseModel):
    """Object-to-noise space: `matrix` (4x4, affine, row-major, acting on column vectors),
    or `scale` (one number or three) and `offset` (three numbers): p_noise = s * p + offset.

    Points move with the whole map, normals with the inverse transpose of its linear part,
    footprints with the linear part.
    """

    model_config = Finite

    matrix: (
        Annotated[
            list[Annotated[list[Coordinate], Field(min_length=4, max_length=4)]],
            Field(min_length=4, max_length=4),
        ]
        | None
    ) = None
    scale: Scale = None
    offset: Point3 | None = None

    @model_validator(mode="after")
    def _one_form(self):
        if self.matrix is not None and (self.scale is not None or self.offset is not None):
            raise ValueError("give either matrix, or scale and offset, not both")
        if self.matrix is not None:
            if self.matrix[3] != [0.0, 0.0, 0.0, 1.0]:
                raise ArgumentError("matrix", "the last row must be [0, 0, 0, 1] (affine)")
            linear = [row[:3] for row in self.matrix[:3]]
            if max(abs(v) for row in linear for v in row) > MAX_SCALE:
                raise ArgumentError("matrix", f"linear entries must be within +-{MAX_SCALE:g}")
            # relative to the matrix's size (Hadamard's bound), so that tiny scales pass
            rows = math.prod(math.sqrt(sum(x * x for x in row)) for row in linear)
            if not rows > 0 or not abs(_det3(linear)) > SINGULAR * rows:
                raise ArgumentError("matrix", "the linear part is singular")
        scale = self.scale if isinstance(self.scale, list) else [self.scale or 1.0]
        if max(abs(v) for v in scale) > MAX_SCALE:
            raise ArgumentError("scale", f"must be within +-{MAX_SCALE:g}")
        return self


def _det3(m) -> float:
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


Spectrum = Literal[analytic.SPECTRA]  # the Gabor noise's frequency distributions
# the core's defaults, read from its constructors' signatures
_GABOR = inspect.signature(GaborNoise).parameters
_FRACTAL = inspect.signature(Fractal).parameters


def _gabor(name: str, description: str):
    """A Gabor argument's field: the constructor's default and its (low, high] range."""
    low, high = GABOR_RANGES[name]
    return Field(_GABOR[name].default, gt=low, le=high, description=description)


class NoiseParams(BaseModel):
    """The noise: its type, the core constructor's arguments, octaves and a transform.

    `type` gabor takes the `GaborNoise` arguments; perlin and wavelet take `frequency`
    (lattice cells per unit) and `seed` (wavelet also `tile_size`); an argument the type
    does not take is refused. Octaves: sum_k gain^k noise_k, octave k at frequency
    F0 lacunarity^k (Gabor: the core's `Fractal`, seed + k; Perlin and wavelet: their own
    in-kernel sums). Fields left out keep the core's defaults.

    Time (Gabor noise; `warp_kernels.animation`): `time` t asks for the frame at t of a
    noise whose impulses' phases turn `speed` cycles per `loop` T on average (an integer
    k_i each, so the noise at t + T is the noise at t) and whose pattern moves with
    `drift` (loops exactly where drift x loop is a multiple of the period); `shutter` s
    averages the frame over [t - s/2, t + s/2] (motion blur, exact: each impulse's term
    times sinc(pi k_i s / T)). Left out, the noise is today's still noise (t = 0 is it,
    bit for bit).
    """

    model_config = Finite

    type: Literal["gabor", "perlin", "wavelet"] = Field(
        "gabor", description="Noise family (those this build has: see /v1/info)."
    )
    frequency: float = _gabor("frequency", "F0, cycles per unit.")
    bandwidth: float = _gabor("bandwidth", "Kernel bandwidth B, octaves.")
    impulses: float = _gabor("impulses", "Expected impulses per kernel support.")
    spectrum: Spectrum = _GABOR["spectrum"].default
    direction: Vec3 = Field(
        list(_GABOR["direction"].default), description="Axis of the anisotropic spectra."
    )
    angle: float = Field(  # 0 allowed: only the spread spectrum needs a cone
        _GABOR["angle"].default,
        ge=GABOR_RANGES["angle"][0],
        le=GABOR_RANGES["angle"][1],
        description="Cone half-angle of 'spread', radians.",
    )
    truncation: float = _gabor("truncation", "Kernel cut-off t.")
    seed: int = Field(_GABOR["seed"].default, ge=0, le=2**63 - 1)
    period: Period = Field(
        None,
        description="Repeat the noise with this period along each axis (every type; Perlin "
        "and wavelet noise fit whole lattice cells in it and need a whole-number lacunarity).",
    )
    band: float = _gabor("band", "Octaves spanned by 'band'.")
    tile_size: int | None = Field(
        None,
        ge=MIN_TILE,
        le=MAX_TILE,
        multiple_of=2,
        description="Wavelet noise: cells per tile axis.",
    )
    octaves: int = Field(1, ge=1, le=MAX_OCTAVES, description="Layers of the fractal sum.")
    lacunarity: float = Field(
        _FRACTAL["lacunarity"].default,
        gt=LACUNARITY_RANGE[0],
        le=LACUNARITY_RANGE[1],
        description="Frequency ratio of layers.",
    )
    gain: float = Field(
        _FRACTAL["gain"].default,
        gt=GAIN_RANGE[0],
        le=GAIN_RANGE[1],
        description="Amplitude ratio of layers.",
    )
    speed: float = Field(
        _GABOR["speed"].default,
        ge=0.0,
        le=animation.MAX_SPEED,
        description="Gabor noise: mean |k_i|, the cycles per loop an impulse's phase turns.",
    )
    drift: Vec3 | None = Field(
        None, description="Gabor noise: the pattern's velocity, noise units per unit of time."
    )
    time: float | None = Field(
        None,
        ge=-animation.MAX_TIME,
        le=animation.MAX_TIME,
        description="The frame's time t (Gabor noise); left out: the still noise.",
    )
    loop: float = Field(
        1.0, gt=0.0, le=animation.MAX_TIME, description="The loop T: the noise at t + T is at t."
    )
    shutter: float = Field(
        0.0,
        ge=0.0,
        le=animation.MAX_TIME,
        description="Motion blur: the frame averaged over [t - s/2, t + s/2], s <= loop.",
    )
    filter: bool = Field(True, description="Filter with the footprint (false: point samples).")
    transform: Transform | None = None

    @model_validator(mode="after")
    def _direction_nonzero(self):
        check_direction("direction", self.direction)
        if self.spectrum == "spread" and self.angle <= 0.0:
            raise ArgumentError("angle", "the spread spectrum needs an angle > 0")
        if self.type == "gabor":
            check_gabor_range(self, self.period)
        if self.shutter > self.loop:
            raise ArgumentError("shutter", f"must be at most the loop ({self.loop:g})")
        if self.drift is not None and max(abs(v) for v in self.drift) > animation.MAX_DRIFT:
            raise ArgumentError("drift", f"must be within +-{animation.MAX_DRIFT:g}")
        return self


def _radius(frequency: float, bandwidth: float, truncation: float) -> float:
    a = analytic.gaussian_width(frequency, bandwidth)
    return analytic.kernel_radius(a, truncation) if a > 0 else math.inf


def check_gabor_range(noise: NoiseParams, period) -> None:
    """Gabor parameters whose arithmetic the core can carry out, else an ArgumentError
    naming the field: a kernel radius r (Eqn 5's support) within the coordinate range, and at most
    2^31 - 1 cells of the finest octave (radius r / lacunarity^(octaves - 1)) per period.

    period : the noise-space period (params.period, or the one `tileable` sets).
    """
    r = _radius(noise.frequency, noise.bandwidth, noise.truncation)
    if not r <= MAX_COORDINATE:
        alone = _radius(noise.frequency, 1.0, noise.truncation) > MAX_COORDINATE
        field = "frequency" if alone else "bandwidth"
        raise ArgumentError(
            field,
            f"the kernel's radius ({r:.3g}) would exceed the coordinate range "
            f"(+-{MAX_COORDINATE:g}); raise frequency or bandwidth",
        )
    if period is None:
        return
    finest = r / noise.lacunarity ** (noise.octaves - 1)
    longest = max(period) if isinstance(period, list) else period
    if longest / finest > MAX_PERIOD_CELLS:
        raise ArgumentError(
            "period",
            f"{longest:g} holds {longest / finest:.3g} kernel cells, more than "
            f"{MAX_PERIOD_CELLS}; use a shorter period or a lower frequency",
        )

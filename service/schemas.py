"""Request and response schemas: one `NoiseParams` family shared by every endpoint.

Ranges mirror the core's own checks (`warp_kernels.gabor.GaborNoise`), so that a bad value
is refused by the schema with a field path before any kernel runs. Unknown keys are refused
(`extra="forbid"`), NaN and infinities too (`allow_inf_nan=False`).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

Finite = ConfigDict(extra="forbid", allow_inf_nan=False)
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Mode = Literal["solid", "surface", "planar"]


def _positive_numbers(lengths: tuple[int, ...], zero_ok: bool = False):
    """A before-validator for 'one number or a list of `lengths` numbers', all finite and
    positive (non-zero when zero_ok): it reports errors at the field itself rather than
    at pydantic's union branches."""

    def check(value):
        if value is None:
            return value
        items = value if isinstance(value, list) else [value]
        if isinstance(value, list) and len(value) not in lengths:
            raise ValueError(f"expected one number or {' or '.join(map(str, lengths))} numbers")
        for v in items:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError("expected finite numbers")
            if (v == 0) if zero_ok else (v <= 0):
                raise ValueError("must be non-zero" if zero_ok else "must be positive")
        return value

    return BeforeValidator(check)


Scale = Annotated[float | Vec3 | None, _positive_numbers((3,), zero_ok=True)]
Period = Annotated[float | list[float] | None, _positive_numbers((2, 3))]


class Transform(BaseModel):
    """Object-to-noise space: `matrix` (4x4, affine, row-major, acting on column vectors),
    or `scale` (one number or three) and `offset` (three numbers): p_noise = s * p + offset.

    Points move with the whole map, normals with the inverse transpose of its linear part,
    footprints with the linear part.
    """

    model_config = Finite

    matrix: (
        Annotated[
            list[Annotated[list[float], Field(min_length=4, max_length=4)]],
            Field(min_length=4, max_length=4),
        ]
        | None
    ) = None
    scale: Scale = None
    offset: Vec3 | None = None

    @model_validator(mode="after")
    def _one_form(self):
        if self.matrix is not None and (self.scale is not None or self.offset is not None):
            raise ValueError("give either matrix, or scale and offset, not both")
        if self.matrix is not None:
            if self.matrix[3] != [0.0, 0.0, 0.0, 1.0]:
                raise ValueError("matrix: the last row must be [0, 0, 0, 1] (affine)")
            det = _det3([row[:3] for row in self.matrix[:3]])
            if abs(det) < 1e-12:
                raise ValueError("matrix: the linear part is singular")
        return self


def _det3(m) -> float:
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


class NoiseParams(BaseModel):
    """The noise: `GaborNoise`'s arguments, its type, a fractal sum and a transform.

    A fractal sum adds `octaves` layers: layer k is the noise with seed + k evaluated at
    lacunarity^k times the point (its footprint scaled alike), weighted by gain^k.
    """

    model_config = Finite

    type: Literal["gabor", "perlin", "wavelet"] = Field(
        "gabor", description="Noise family; perlin and wavelet answer 422 until built."
    )
    frequency: float = Field(4.0, gt=0.0, le=1.0e6, description="F0, cycles per unit.")
    bandwidth: float = Field(1.0, gt=0.0, le=8.0, description="Kernel bandwidth B, octaves.")
    impulses: float = Field(
        16.0, gt=0.0, le=1024.0, description="Expected impulses per kernel support."
    )
    spectrum: Literal["isotropic", "anisotropic", "hybrid", "band", "spread"] = "isotropic"
    direction: Vec3 = Field([1.0, 0.0, 0.0], description="Axis of the anisotropic spectra.")
    angle: float = Field(
        0.5, ge=0.0, le=math.pi, description="Cone half-angle of 'spread', radians."
    )
    truncation: float = Field(0.05, gt=0.0, le=0.999, description="Kernel cut-off t.")
    seed: int = Field(0, ge=0, le=2**63 - 1)
    period: Period = Field(None, description="Repeat the noise with this period along each axis.")
    band: float = Field(1.0, gt=0.0, le=8.0, description="Octaves spanned by 'band'.")
    octaves: int = Field(1, ge=1, le=16, description="Layers of the fractal sum.")
    lacunarity: float = Field(2.0, gt=1.0, le=16.0, description="Frequency ratio of layers.")
    gain: float = Field(0.5, gt=0.0, le=1.0, description="Amplitude ratio of layers.")
    filter: bool = Field(True, description="Filter with the footprint (false: point samples).")
    transform: Transform | None = None

    @model_validator(mode="after")
    def _direction_nonzero(self):
        if sum(d * d for d in self.direction) < 1e-24:
            raise ValueError("direction: must be a non-zero vector")
        if self.spectrum == "spread" and self.angle <= 0.0:
            raise ValueError("angle: the spread spectrum needs an angle > 0")
        return self


class PointsParams(BaseModel):
    """The JSON part of a points request (the `params` field of the multipart form)."""

    model_config = Finite

    noise: NoiseParams = Field(default_factory=NoiseParams)
    mode: Mode = "solid"


class PointsRequest(PointsParams):
    """Points (N, 3) [(N, 2) planar], optional normals (N, 3), footprint (N, 3|2, 2)."""

    points: list[list[float]]
    normals: list[list[float]] | None = None
    footprint: list[list[list[float]]] | None = None


class ValuesResponse(BaseModel):
    values: list[float]


class MeshParams(BaseModel):
    """The JSON part of a mesh request.

    `footprint` filters each vertex's value over a disc of the surface around it (a
    Gaussian of that 1-sigma radius in the tangent plane, object space): a number, or
    "edges" for half the mean length of the vertex's edges, so that detail finer than the
    mesh can show is averaged away instead of aliasing. Default: no filter (point values).
    """

    model_config = Finite

    noise: NoiseParams = Field(default_factory=NoiseParams)
    mode: Literal["solid", "surface"] = "surface"
    footprint: Annotated[float, Field(gt=0.0, le=1.0e6)] | Literal["edges"] | None = None


class TextureRequest(BaseModel):
    """A planar noise image over `extent` = [u0, v0, u1, v1] in object space.

    Pixel (column i, row j from the top) samples the noise at the texel centre
    (u0 + (i + 1/2) du, v0 + (j + 1/2) dv), du = (u1 - u0) / width, dv = (v1 - v0) / height,
    filtered with a Gaussian of 1-sigma half a texel along u and v (unless noise.filter is
    false). PNG maps a value x to clamp(1/2 + x / (6 sigma), 0, 1), sigma the analytic
    standard deviation of the unfiltered noise (all octaves); EXR and TIFF hold raw values.
    """

    model_config = Finite

    noise: NoiseParams = Field(default_factory=NoiseParams)
    width: int = Field(256, ge=1, le=65536)
    height: int = Field(256, ge=1, le=65536)
    extent: Annotated[list[float], Field(min_length=4, max_length=4)] = [0.0, 0.0, 1.0, 1.0]
    tileable: bool = Field(False, description="Repeat seamlessly across the image edges.")
    format: Literal["png", "exr", "tiff"] = "png"
    bit_depth: Literal[8, 16] = Field(8, description="PNG only: 8 or 16 bits.")

    @model_validator(mode="after")
    def _extent_order(self):
        u0, v0, u1, v1 = self.extent
        if not (u1 > u0 and v1 > v0):
            raise ValueError("extent: needs u1 > u0 and v1 > v0")
        return self


class SpectrumRequest(BaseModel):
    """The analytic power spectrum S(xi) on a size x size grid of frequencies.

    The grid spans [-max_frequency, max_frequency] along xi_x and xi_y (xi_z = 0 in
    solid mode); max_frequency defaults to twice the highest octave's F0. A transform
    maps the spectrum into object space: S_obj(xi) = S(A^-T xi) / |det A|.
    """

    model_config = Finite

    noise: NoiseParams = Field(default_factory=NoiseParams)
    mode: Literal["planar", "solid"] = "planar"
    size: int = Field(65, ge=3, le=4096)
    max_frequency: float | None = Field(None, gt=0.0, le=1.0e7)
    format: Literal["json", "png"] = Field(
        "json",
        description="png: log10(S / max S) mapped from [-dynamic_range, 0] to [0, 1], 16-bit.",
    )
    dynamic_range: float = Field(6.0, gt=0.0, le=30.0, description="PNG decades shown.")


class SpectrumResponse(BaseModel):
    frequencies: list[float] = Field(description="Grid coordinates along xi_x and xi_y.")
    power: list[list[float]] = Field(description="S[row=xi_y][col=xi_x].")
    variance: float = Field(description="Analytic variance of the unfiltered noise.")
    variance_truncated: float = Field(description="Variance with the truncation loss applied.")

"""Planar textures and analytic spectra."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, Field, model_validator

from service.schemas.common import (
    IMAGE_FORMATS,
    MAX_STRENGTH,
    TEXTURE_OUTPUTS,
    Coordinate,
    Finite,
)
from service.schemas.noise import (
    NoiseParams,
)
from warp_kernels.args import (
    ArgumentError,
)

# frames of one animated texture (each counts in the pixel limit and the work budget)
MAX_FRAMES = 1024
ANIMATIONS = ("zip", "flipbook", "webp", "apng")


class TextureRequest(BaseModel):
    """A planar noise image over `extent` = [u0, v0, u1, v1] in object space.

    Pixel (column i, row j from the top) samples the noise at the texel centre
    (u0 + (i + 1/2) du, v0 + (j + 1/2) dv), du = (u1 - u0) / width, dv = (v1 - v0) / height,
    filtered with a Gaussian of 1-sigma half a texel along u and v (unless noise.filter is
    false). PNG maps a value x to clamp(1/2 + x / (6 sigma), 0, 1), sigma the analytic
    standard deviation of the unfiltered noise (all octaves); EXR and TIFF hold raw values.
    Other outputs: see /v1/texture's description (grey maps per output, a two-channel
    gradient, tangent-space normal maps).
    """

    model_config = Finite

    noise: NoiseParams = Field(default_factory=NoiseParams)
    output: Literal[TEXTURE_OUTPUTS] = Field(
        "value",
        description="What the image holds: an output of the noise (see `PointsParams`), or "
        "`normal`, a tangent-space normal map of the planar gradient (OpenGL convention, "
        "+Y towards the image's top).",
    )
    strength: float = Field(
        1.0,
        ge=-MAX_STRENGTH,
        le=MAX_STRENGTH,
        description="output normal only: the height scale s, n = normalize(-s dn/dx, "
        "-s dn/dy, 1), x to the image's right and y to its top, in object units of the "
        "extent (as a bake's normal_map.strength and a render's bump: 0 is flat, a negative "
        "strength turns the relief inside out). About 1 / sqrt(E|grad n|^2) gives slopes "
        "of order one.",
    )
    width: int = Field(256, ge=1, le=65536)
    height: int = Field(256, ge=1, le=65536)
    extent: Annotated[list[Coordinate], Field(min_length=4, max_length=4)] = [0.0, 0.0, 1.0, 1.0]
    tileable: bool = Field(False, description="Repeat seamlessly across the image edges.")
    mipmaps: bool = Field(
        False,
        description="Answer the whole MIP chain, each level (width and height halved, "
        "rounded down, at least 1, down to 1 x 1) evaluated by the noise with its own "
        "texel footprint: one tiled, MIP-mapped EXR or TIFF (the `.tx` layout), or for PNG "
        "a zip of one image a level (`texture.mip<L>.png`) and `texture.json`.",
    )
    format: Literal[IMAGE_FORMATS] = "png"
    bit_depth: Literal[8, 16] = Field(8, description="PNG only: 8 or 16 bits.")
    frames: int = Field(
        1,
        ge=1,
        le=MAX_FRAMES,
        description="An animation of this many frames over one loop (Gabor noise with a "
        "speed or a drift): frame f is the noise at time t0 + f loop / frames, t0 = "
        "noise.time or 0, so the last frame runs into the first.",
    )
    animation: Literal[ANIMATIONS] = Field(
        "zip",
        description="How frames > 1 answer: `zip` of texture.f<NNNN>.<format> and "
        "texture.json (times, loop, size); `flipbook`, one atlas image of rows x columns "
        "frames, left to right and top to bottom (the layout in the Flipbook-Rows, "
        "Flipbook-Columns and Flipbook-Frames headers); `webp` or `apng`, an animated "
        "8-bit preview (format png) that plays the loop in `noise.loop` seconds.",
    )

    @model_validator(mode="after")
    def _extent_order(self):
        if self.frames > 1 and self.mipmaps:
            raise ArgumentError("mipmaps", "not with frames > 1 (answer one chain a frame)")
        if "animation" in self.model_fields_set and self.frames == 1:
            raise ArgumentError("animation", "only with frames > 1")
        if self.animation in ("webp", "apng") and (self.format != "png" or self.bit_depth != 8):
            raise ArgumentError("animation", f"{self.animation} previews are 8-bit: format png")
        u0, v0, u1, v1 = self.extent
        if not (u1 > u0 and v1 > v0):
            raise ArgumentError("extent", "needs u1 > u0 and v1 > v0")
        if "strength" in self.model_fields_set and self.output != "normal":
            raise ArgumentError("strength", "only for output normal")
        if self.output == "gradient" and self.format == "png":
            raise ArgumentError(
                "format",
                "the gradient has two channels; use exr or tiff (or output normal "
                "for a PNG normal map)",
            )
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
    gradient_variance: float = Field(
        description=(
            "E|grad n|^2 of the unfiltered noise, 4 pi^2 int |xi|^2 S(xi) dxi (what bump and "
            "normal maps scale by)."
        ),
    )

"""A bake's glTF material: what each channel of the GLB's PBR material holds, as ramps
of the noise, and the texture transform that repeats it over a mesh."""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator

from service.schemas.noise import NoiseParams
from warp_kernels.args import ArgumentError

Strict = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
MAX_STOPS = 64
POSITION = (
    "Where on the noise: the bake's grey value g = clamp(1/2 + v / (6 sigma), 0, 1) of "
    "the noise value v (sigma its analytic standard deviation), in [0, 1]; stops strictly "
    "increasing, the ramp linear between them and clamped past the first and last."
)


def _check_stops(stops: list, width: int) -> None:
    """Positions in [0, 1], strictly increasing; each value `width` numbers in [0, 1]."""
    for k, stop in enumerate(stops):
        if not 0.0 <= stop.x <= 1.0:
            raise ArgumentError(f"stops[{k}].x", f"must lie in [0, 1], got {stop.x}")
        if k and stop.x <= stops[k - 1].x:
            raise ArgumentError(
                f"stops[{k}].x",
                f"positions must be strictly increasing ({stop.x} after {stops[k - 1].x})",
            )
        values = [stop.value] if width == 1 else stop.color
        if len(values) != width:
            raise ArgumentError(f"stops[{k}].color", f"needs {width} numbers, got {len(values)}")
        for c in values:
            if not 0.0 <= c <= 1.0:
                name = "value" if width == 1 else "color"
                raise ArgumentError(f"stops[{k}].{name}", f"must lie in [0, 1], got {c}")


class ColorStop(BaseModel):
    """A colour at one position of the noise."""

    model_config = Strict

    x: float = Field(description=POSITION)
    color: list[float] = Field(description="Display sRGB (r, g, b), each in [0, 1].")


class ScalarStop(BaseModel):
    """A value at one position of the noise."""

    model_config = Strict

    x: float = Field(description=POSITION)
    value: float = Field(description="The channel's value there, in [0, 1].")


class ColorRamp(BaseModel):
    """Base colour as a ramp of the bake's noise: sRGB stops, interpolated in linear RGB
    (as Blender's colour ramp and glTF's shading mix colours), written to the GLB's sRGB
    baseColorTexture. One stop is a constant colour: no texture, the GLB's (linear)
    baseColorFactor."""

    model_config = Strict

    stops: list[ColorStop] = Field(min_length=1, max_length=MAX_STOPS)

    @model_validator(mode="after")
    def _ordered(self):
        _check_stops(self.stops, 3)
        return self


class ScalarRamp(BaseModel):
    """A scalar channel as a ramp of a noise: of the bake's `noise` by default, or of
    this channel's own `noise` (baked over the same UVs). One stop is a constant: the
    GLB's factor, no texture."""

    model_config = Strict

    stops: list[ScalarStop] = Field(min_length=1, max_length=MAX_STOPS)
    noise: NoiseParams | None = Field(
        None, description="The noise this channel follows; left out: the bake's noise."
    )

    @model_validator(mode="after")
    def _ordered(self):
        _check_stops(self.stops, 1)
        return self


class MaterialParams(BaseModel):
    """What each channel of the GLB's PBR material holds. Left out, a channel is what a
    plain GLB bake has: base colour the grey noise, roughness 0.8, metallic 0, no
    occlusion. roughness and metallic share glTF's metallicRoughnessTexture (G roughness,
    B metallic, linear) and occlusion its R (the same image as the material's
    occlusionTexture); every texture shares the bake's UVs (TEXCOORD_0); the normal map
    is the bake's `normal_map`."""

    model_config = Strict

    base_color: ColorRamp | None = None
    roughness: ScalarRamp | None = None
    metallic: ScalarRamp | None = None
    occlusion: ScalarRamp | None = None

    @model_validator(mode="after")
    def _a_channel(self):
        if not any((self.base_color, self.roughness, self.metallic, self.occlusion)):
            raise ArgumentError(
                "base_color", "a material needs a channel: base_color, roughness, metallic "
                "or occlusion"
            )  # fmt: skip
        return self

    def channels(self) -> dict[str, ScalarRamp]:
        """The scalar channels given, by name."""
        out = {"roughness": self.roughness, "metallic": self.metallic, "occlusion": self.occlusion}
        return {k: v for k, v in out.items() if v is not None}


class TextureTransformParams(BaseModel):
    """glTF's KHR_texture_transform on every texture of the GLB: uv' = T(offset) R(rotation)
    S(scale) uv in glTF's UV space (origin at the image's top left, v down; rotation in
    radians, counter-clockwise in UV space), e.g. scale [20, 20] repeats a tileable bake
    20 times across UVs spanning [0, 1] (the sampler repeats)."""

    model_config = Strict

    offset: list[float] = Field([0.0, 0.0], min_length=2, max_length=2)
    rotation: float = Field(0.0, ge=-2 * math.pi, le=2 * math.pi)
    scale: list[float] = Field([1.0, 1.0], min_length=2, max_length=2)

    @model_validator(mode="after")
    def _scale(self):
        for k, s in enumerate(self.scale):
            if s == 0.0 or abs(s) > 1.0e6:
                raise ArgumentError(f"scale[{k}]", f"must be non-zero and within 1e6, got {s}")
        for k, o in enumerate(self.offset):
            if abs(o) > 1.0e6:
                raise ArgumentError(f"offset[{k}]", f"must lie within 1e6, got {o}")
        return self

    def gltf(self) -> dict:
        return {"offset": list(self.offset), "rotation": self.rotation, "scale": list(self.scale)}

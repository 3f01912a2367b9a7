"""Bakes: the texture's parameters and the normal map beside it."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from service.schemas.common import (
    BAKE_FORMATS,
    MAX_STRENGTH,
    MESH_ID_FIELD,
    UP_FIELD,
    Finite,
    MeshId,
    Up,
)
from service.schemas.material import MaterialParams, TextureTransformParams
from service.schemas.noise import (
    NoiseParams,
)
from warp_kernels import bake as baking
from warp_kernels.args import (
    ArgumentError,
)


class NormalMapParams(BaseModel):
    """A tangent-space normal map of the noise read as a height field: the surface moved
    along its normal by h = strength x the noise value (object units per noise unit), so
    that each texel holds the normal normalize(n - strength grad_s v) (grad_s v the
    noise's gradient along the surface, filtered with the texel's footprint like the
    value) in the frame (T, B, N) of the mesh's UVs: T along dP/du, B = w (N x T) along
    dP/dv (+Y up, OpenGL/glTF/Blender convention), N the vertex normal, with the
    per-vertex tangents (T, w) the GLB answer carries as its TANGENT attribute. Encoded
    as colour (x, y, z) / 2 + 1/2 in every format (flat: 0.5, 0.5, 1); a negative strength
    turns the relief inside out."""

    model_config = Finite

    strength: float = Field(
        1.0, ge=-MAX_STRENGTH, le=MAX_STRENGTH, description="Height per noise unit."
    )


class BakeParams(BaseModel):
    """The JSON part (`params`) of a bake request.

    A `resolution` x `resolution` texture in the mesh's UV space (xatlas unwraps meshes
    without UVs): each texel the noise at its surface point, filtered with the texel's
    footprint, then `padding` texels of dilation across chart borders; texels neither
    reaches hold 0 (grey 1/2 in PNG). Row j holds v = 1 - (j + 1/2) / resolution (image
    top = v 1). `format`: png (grey, the mapping of
    /v1/texture: clamp(1/2 + x / (6 sigma), 0, 1)), exr or tiff (raw float32), or glb
    (the mesh with the PNG as its base colour; also chosen by Accept: model/gltf-binary).
    `normal_map` bakes a tangent-space normal map beside it: the GLB's material gets it as
    its `normalTexture` (8-bit PNG) and its meshes TANGENT attributes, and `map: normal`
    makes a png, exr or tiff answer the normal map (RGB; 8 or 16-bit PNG, float32 EXR
    and TIFF) instead of the noise.
    `mipmaps` bakes the whole MIP chain, each level (the resolution halved, down to 1) a
    bake of its own with its own texel footprints over the same UVs (see /v1/texture for
    the files).
    GLB answers: `material` makes the material PBR, each channel a ramp of the noise
    (positions the grey value g in [0, 1]): `base_color` sRGB colour stops (an sRGB
    baseColorTexture), `roughness`, `metallic` and `occlusion` scalar stops of the bake's
    noise or of their own `noise` (baked over the same UVs), packed in one linear texture
    (R occlusion, G roughness, B metallic); a one-stop ramp is a constant factor.
    `texture_transform` writes KHR_texture_transform on every texture; `compress: draco`
    Draco-compresses every primitive (KHR_draco_mesh_compression, required). Every GLB
    has 16-bit indices where a primitive has at most 65,535 vertices.
    """

    model_config = ConfigDict(
        extra="forbid", allow_inf_nan=False, populate_by_name=True, strict=True
    )

    noise: NoiseParams = Field(default_factory=NoiseParams)
    mode: Literal["solid", "surface"] = "solid"
    resolution: int = Field(1024, ge=1, le=baking.MAX_RESOLUTION)
    padding: int = Field(
        4, ge=0, le=baking.MAX_PADDING, description="Texels of dilation past the charts."
    )
    format: Literal[BAKE_FORMATS] = "png"
    bit_depth: Literal[8, 16] = Field(8, description="PNG only: 8 or 16 bits.")
    normal_map: NormalMapParams | None = Field(
        None, description="Also bake a tangent-space normal map (GLB: its normalTexture)."
    )
    map: Literal["noise", "normal"] = Field(
        "noise",
        description="png, exr, tiff: the map the answer holds; normal needs normal_map. "
        "GLB answers hold both.",
    )
    mipmaps: bool = Field(
        False,
        description="png, exr, tiff: the MIP chain down to 1 x 1, each level baked with "
        "its own texel footprints over the level-0 UVs (while the atlas holds one texel an "
        "object; past that a level averages the one above): one tiled, MIP-mapped EXR or "
        "TIFF, or a zip of `bake.mip<L>.png` and `bake.json`. Not with glb (a glTF image "
        "holds one level; viewers make their own).",
    )
    udim: bool = Field(
        False,
        description="Bake every UDIM tile the UVs use (tile 1001 + u + 10 v, u and v in "
        "[0, 10); each triangle in the tile of its UV centroid), each tile `resolution` "
        "texels a side with its seams padded within it: a zip of `bake.<UDIM>.<ext>` (and "
        "`bake_normal.<UDIM>.<ext>` with normal_map) and `bake.json` (tiles, sizes, the "
        "noise, the mesh's changes). Every object needs UVs. Not with glb (glTF has no "
        "UDIM); with mipmaps each EXR or TIFF tile is MIP-mapped (not PNG).",
    )
    material: MaterialParams | None = Field(
        None,
        description="GLB only: the PBR material's channels as ramps of the noise (base "
        "colour, roughness, metallic, occlusion).",
    )
    texture_transform: TextureTransformParams | None = Field(
        None, description="GLB only: KHR_texture_transform (offset, rotation, scale) on "
        "every texture, to repeat a tileable bake over a large mesh.",
    )  # fmt: skip
    compress: Literal["draco"] | None = Field(
        None,
        description="GLB only: every primitive Draco-compressed (KHR_draco_mesh_compression, "
        "in extensionsRequired: readers without Draco cannot open the file).",
    )
    up: Up = Field(None, description=UP_FIELD)
    mesh_id: MeshId = Field(None, description=MESH_ID_FIELD)
    run_async: bool = Field(False, alias="async", description="Always answer with a job.")

    @model_validator(mode="after")
    def _normal_needs_a_map(self):
        if self.udim and self.format == "glb":
            raise ArgumentError("udim", "glTF has no UDIM tiles; use png, exr or tiff")
        if self.udim and self.mipmaps and self.format == "png":
            raise ArgumentError("mipmaps", "UDIM PNG tiles hold one level; use exr or tiff")
        if self.mipmaps and self.format == "glb":
            raise ArgumentError("mipmaps", "a GLB's texture holds one level; use png, exr or tiff")
        if self.map == "normal" and self.normal_map is None:
            raise ArgumentError("map", '"normal" needs normal_map (e.g. {"strength": 0.05})')
        return self

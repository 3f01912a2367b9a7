"""Renders: the camera, the colormap, the light and the render's parameters."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from service.schemas.common import (
    MAX_STRENGTH,
    MESH_ID_FIELD,
    RENDER_FORMATS,
    RENDER_MODES,
    UP_FIELD,
    Finite,
    MeshId,
    Point3,
    Up,
    Vec3,
)
from service.schemas.noise import (
    NoiseParams,
)
from warp_kernels import render
from warp_kernels.args import (
    ArgumentError,
)
from warp_kernels.camera import MAX_FOV_DEG, MAX_SIZE

RGB = Annotated[list[Annotated[float, Field(ge=0.0, le=1.0e3)]], Field(min_length=3, max_length=3)]


class CameraParams(BaseModel):
    """A pinhole camera. Leave `position` out to frame the mesh automatically from a
    three-quarter view (30 degrees above, 45 degrees around the mesh's up axis) at this
    size and field of view; give `position` alone to look at the mesh's bounding-box
    centre. `up` left out is the mesh's up axis (the `up` parameter or the format's)."""

    model_config = Finite

    position: Point3 | None = Field(None, description="Eye, world space.")
    look_at: Point3 | None = Field(None, description="Target; needs position.")
    up: Vec3 = Field(
        [0.0, 1.0, 0.0],
        description="Up hint, not parallel to the view axis; left out: the mesh's up axis.",
    )
    fov_deg: float = Field(40.0, gt=0.0, le=MAX_FOV_DEG, description="Vertical field of view.")
    width: int = Field(512, ge=1, le=MAX_SIZE)
    height: int = Field(512, ge=1, le=MAX_SIZE)

    @model_validator(mode="after")
    def _position_with_look_at(self):
        if self.look_at is not None and self.position is None:
            raise ArgumentError("position", "required when look_at is given")
        return self


class ColormapStop(BaseModel):
    """One colour stop at the normalised noise value x = v / (scale sigma)."""

    model_config = Finite

    x: float = Field(ge=-1.0e3, le=1.0e3)
    color: RGB


class ColormapParams(BaseModel):
    """Colours over the normalised noise value x = v / (scale sigma), sigma the analytic
    standard deviation of the noise: linear between stops, clamped outside them."""

    model_config = Finite

    stops: list[ColormapStop] = Field(
        default_factory=lambda: [
            ColormapStop(x=-1.0, color=[0.05, 0.06, 0.09]),
            ColormapStop(x=1.0, color=[0.96, 0.92, 0.84]),
        ],
        min_length=2,
        max_length=64,
    )
    scale: float = Field(2.0, gt=0.0, le=1.0e3)

    @model_validator(mode="after")
    def _increasing(self):
        xs = [s.x for s in self.stops]
        if any(b <= a for a, b in zip(xs, xs[1:], strict=False)):
            raise ArgumentError("stops", "positions x must be strictly increasing")
        return self


class LightParams(BaseModel):
    """A directional light (towards the light) plus ambient: c = albedo (ambient +
    intensity max(0, n . l))."""

    model_config = Finite

    direction: Vec3 = [0.45, 0.8, 0.4]
    intensity: float = Field(0.85, ge=0.0, le=1.0e3)
    ambient: float = Field(0.2, ge=0.0, le=1.0e3)

    @model_validator(mode="after")
    def _direction_nonzero(self):
        if sum(d * d for d in self.direction) < 1e-24:
            raise ArgumentError("direction", "must be a non-zero vector")
        return self


class RenderParams(BaseModel):
    """The JSON part (`params`) of a render request.

    `mode`: surface (the solid noise in each tangent plane), solid, or uv (planar noise
    over the mesh's texture coordinates). Each pixel's noise is filtered with its ray
    differential footprint (a Gaussian pixel filter of sigma 0.5 pixel) unless
    `noise.filter` is false; `spp` > 1 draws sample positions from that same filter.
    Output `format`: png (8-bit RGB, default), jpeg, tiff (16-bit RGB), exr (float32
    channels R, G, B, A = coverage, `noise` = raw value, Z = camera depth, inf on the
    background, N.x N.y N.z = world normal). Requests above the server's size thresholds
    (pixels x spp, or faces on the CPU), whose estimated noise work is long, or with
    `async: true`, answer 202 with a job; the others are answered at once.
    """

    model_config = ConfigDict(
        extra="forbid", allow_inf_nan=False, populate_by_name=True, strict=True
    )

    noise: NoiseParams = Field(default_factory=NoiseParams)
    mode: Literal[RENDER_MODES] = "surface"
    camera: CameraParams = Field(default_factory=CameraParams)
    spp: int = Field(1, ge=1, le=render.MAX_SPP, description="Samples per pixel.")
    colormap: ColormapParams = Field(default_factory=ColormapParams)
    light: LightParams = Field(default_factory=LightParams)
    background: RGB = [1.0, 1.0, 1.0]
    format: Literal[RENDER_FORMATS] = "png"
    quality: int = Field(90, ge=1, le=100, description="JPEG quality.")
    up: Up = Field(None, description=UP_FIELD)
    mesh_id: MeshId = Field(None, description=MESH_ID_FIELD)
    bump: float | None = Field(
        None,
        ge=-MAX_STRENGTH,
        le=MAX_STRENGTH,
        description="Bump mapping: shade as if the surface were displaced along its normal "
        "by bump x the noise value (object units per noise unit), with the normal "
        "normalize(n - bump grad_s v), grad_s v the noise's gradient along the surface. "
        "Left out (or 0): the mesh's own normals.",
    )
    run_async: bool = Field(False, alias="async", description="Always answer with a job.")

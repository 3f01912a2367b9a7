"""Request and response schemas: one `NoiseParams` family shared by every endpoint, in
one module per family (`noise`, `points`, `texture`, `render`, `bake`, `answers`; their
shared parts in `common`), all of them importable from here.

Defaults and ranges are the core's own (`warp_kernels.args`, the constructors'
signatures), so that a bad value is refused by the schema with a field path before any
kernel runs. Unknown keys are refused (`extra="forbid"`), NaN and infinities too
(`allow_inf_nan=False`).
"""

from __future__ import annotations

from service.schemas.answers import JobStatus, Problem, ProblemError
from service.schemas.bake import BakeParams, NormalMapParams
from service.schemas.common import (
    BAKE_FORMATS,
    IMAGE_FORMATS,
    MAX_COORDINATE,
    MAX_PERIOD_CELLS,
    MAX_SCALE,
    MAX_STRENGTH,
    MODES,
    OUTPUT_FIELD,
    RENDER_FORMATS,
    RENDER_MODES,
    TEXTURE_OUTPUTS,
    UP_FIELD,
    Coordinate,
    Finite,
    Mode,
    Output,
    Period,
    Point3,
    Scale,
    Up,
    Vec3,
)
from service.schemas.meshes import MeshInfo, MeshList, MeshRecord, MeshUploadParams
from service.schemas.noise import NoiseParams, Spectrum, Transform, check_gabor_range
from service.schemas.points import MeshParams, PointsParams, PointsRequest, ValuesResponse
from service.schemas.render import (
    RGB,
    CameraParams,
    ColormapParams,
    ColormapStop,
    LightParams,
    RenderParams,
)
from service.schemas.texture import SpectrumRequest, SpectrumResponse, TextureRequest

__all__ = [
    "MeshInfo",
    "MeshList",
    "MeshRecord",
    "MeshUploadParams",
    "BAKE_FORMATS",
    "BakeParams",
    "CameraParams",
    "ColormapParams",
    "ColormapStop",
    "Coordinate",
    "Finite",
    "IMAGE_FORMATS",
    "JobStatus",
    "LightParams",
    "MAX_COORDINATE",
    "MAX_PERIOD_CELLS",
    "MAX_SCALE",
    "MAX_STRENGTH",
    "MODES",
    "MeshParams",
    "Mode",
    "NoiseParams",
    "NormalMapParams",
    "OUTPUT_FIELD",
    "Output",
    "Period",
    "Point3",
    "PointsParams",
    "PointsRequest",
    "Problem",
    "ProblemError",
    "RENDER_FORMATS",
    "RENDER_MODES",
    "RGB",
    "RenderParams",
    "Scale",
    "Spectrum",
    "SpectrumRequest",
    "SpectrumResponse",
    "TEXTURE_OUTPUTS",
    "TextureRequest",
    "Transform",
    "UP_FIELD",
    "Up",
    "ValuesResponse",
    "Vec3",
    "check_gabor_range",
]

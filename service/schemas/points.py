"""Noise at points and at mesh vertices: parameters, the JSON body, the JSON answer."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, Field

from service.schemas.common import (
    MESH_ID_FIELD,
    OUTPUT_FIELD,
    UP_FIELD,
    Coordinate,
    Finite,
    MeshId,
    Mode,
    Output,
    Up,
)
from service.schemas.noise import (
    NoiseParams,
)


class PointsParams(BaseModel):
    """The JSON part of a points request (the `params` field of the multipart form)."""

    model_config = Finite

    noise: NoiseParams = Field(default_factory=NoiseParams)
    mode: Mode = "solid"
    output: Output = Field("value", description=OUTPUT_FIELD)


class PointsRequest(PointsParams):
    """Points (N, 3) [(N, 2) planar], optional normals (N, 3), footprint (N, 3|2, 2)."""

    points: list[list[Coordinate]]
    normals: list[list[float]] | None = None
    footprint: list[list[list[Coordinate]]] | None = None


class ValuesResponse(BaseModel):
    values: list[float] | list[list[float]] = Field(
        description="One value per point (scalar outputs), or one list of k components "
        "per point (gradient: k = 3 solid, 2 planar and surface)."
    )


class MeshParams(BaseModel):
    """The JSON part of a mesh request.

    `footprint` filters each vertex's value over a disc of the surface around it (a
    Gaussian of that 1-sigma radius in the tangent plane, object space): a number, or
    "edges" for half the mean length of the vertex's edges, so that detail finer than the
    mesh can show is averaged away instead of aliasing. Default: no filter (point values).

    `output`: what each vertex gets (the values of /v1/noise/points). Values answers (JSON,
    .npy) hold the core's arrays: (V,) or, for the gradient, (V, 3) solid and (V, 2)
    surface (along the normal's t1, t2). Mesh answers carry a vertex attribute named after
    the output: PLY property `noise` for the value, else the output's name (`phase`, ...);
    GLB attribute `_NOISE` for the value, else `_` and the name in capitals (`_PHASE`, ...).
    The gradient in a mesh file is a world-space 3-vector in the file's own frame (PLY
    properties `gradient_x`, `gradient_y`, `gradient_z`; GLB VEC3 `_GRADIENT` in the glTF
    scene's +y-up world, after node transforms): the solid noise's gradient in solid mode;
    in surface mode the tangent vector t1 g1 + t2 g2, with (t1, t2) the frame of the vertex
    normal (`warp_kernels.analytic.tangent_frame`). Vertex colours (grey) show the output:
    the maps of /v1/texture for scalars; for the gradient its slope, clamp(|g| / (3 g_rms),
    0, 1), g_rms^2 = E|grad n|^2 of the unfiltered noise in the mode.
    """

    model_config = Finite

    noise: NoiseParams = Field(default_factory=NoiseParams)
    mode: Literal["solid", "surface"] = "surface"
    output: Output = Field("value", description=OUTPUT_FIELD)
    footprint: Annotated[float, Field(gt=0.0, le=1.0e6)] | Literal["edges"] | None = None
    up: Up = Field(None, description=UP_FIELD)
    mesh_id: MeshId = Field(None, description=MESH_ID_FIELD)

"""The schemas' shared parts: limits, the values they accept (modes, formats, outputs),
and field types."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BeforeValidator, ConfigDict, Field

from warp_kernels import mesh, render
from warp_kernels.noise import OUTPUTS

Finite = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
# the coordinate range of renders (float32 kernels square lengths), applied to every input
MAX_COORDINATE = mesh.MAX_COORDINATE
# a transform's linear part: noise-space points stay within MAX_COORDINATE * MAX_SCALE * 3
MAX_SCALE = 1.0e6
# cells per period are int32 in the kernels
MAX_PERIOD_CELLS = 2**31 - 1
# bump and normal-map strengths (height per noise unit); far past any useful relief
MAX_STRENGTH = 1.0e6
Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Point3 = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
# the values the schemas accept, named once: the Literals below and /v1/info use them
MODES = ("solid", "surface", "planar")
IMAGE_FORMATS = ("png", "exr", "tiff")
RENDER_FORMATS = ("png", "jpeg", "exr", "tiff")
RENDER_MODES = render.MODES
BAKE_FORMATS = ("png", "exr", "tiff", "glb")
Mode = Literal[MODES]
# what an answer holds: the core's outputs (warp_kernels.noise.OUTPUTS); /v1/texture also
# makes tangent-space normal maps from the planar gradient
TEXTURE_OUTPUTS = (*OUTPUTS, "normal")
Output = Literal[OUTPUTS]
OUTPUT_FIELD = (
    "What to evaluate (each noise type's own list: /v1/info `outputs`). The noise is the "
    "real part of a complex noise z (a sum of complex Gabor kernels, filtered like the "
    "value): value = Re z; quadrature = Im z; intensity = |z|; phase = arg z, radians in "
    "(-pi, pi]; the phasor profiles sine = sin(phase), square = +1 where sin(phase) >= 0 "
    "else -1, sawtooth = phase / pi; gradient = d value / d x, a vector: 3 components in "
    "solid mode, 2 in planar mode (d/du, d/dv) and in surface mode (along the tangents "
    "t1, t2 of the normal: warp_kernels.analytic.tangent_frame). Filtered outputs are "
    "those of the filtered complex noise (the phase of the filtered sum, not a filtered "
    "phase). An output the noise does not define is a 422 naming `output`."
)
# the mesh file's up axis; None: the format's convention (glTF/GLB, OBJ, OFF +y; PLY, STL +z)
Up = Literal["+x", "-x", "+y", "-y", "+z", "-z"] | None
MeshId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")] | None
MESH_ID_FIELD = (
    "A stored mesh's id (POST /v1/meshes) instead of a `mesh` file: the request is then "
    "its JSON alone (application/json), or multipart with `params` and no `mesh` part. "
    "Each use renews the stored mesh's life."
)
UP_FIELD = (
    "The mesh file's up axis; default the format's convention: +y for glTF, GLB, OBJ and "
    "OFF, +z for PLY and STL (what Blender's exporters write). It orients the automatic "
    "camera and the default light, and mesh answers are written in their format's own "
    "convention (GLB +y, PLY +z)."
)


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

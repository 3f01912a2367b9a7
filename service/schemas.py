"""Request and response schemas: one `NoiseParams` family shared by every endpoint.

Ranges mirror the core's own checks (`warp_kernels.gabor.GaborNoise`), so that a bad value
is refused by the schema with a field path before any kernel runs. Unknown keys are refused
(`extra="forbid"`), NaN and infinities too (`allow_inf_nan=False`).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from warp_kernels import analytic, raycast
from warp_kernels.mapping import SINGULAR
from warp_kernels.noise import OUTPUTS

Finite = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
# the coordinate range of renders (float32 kernels square lengths), applied to every input
MAX_COORDINATE = raycast.MAX_COORDINATE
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
RENDER_MODES = ("surface", "solid", "uv")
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
                raise ValueError("matrix: the last row must be [0, 0, 0, 1] (affine)")
            linear = [row[:3] for row in self.matrix[:3]]
            if max(abs(v) for row in linear for v in row) > MAX_SCALE:
                raise ValueError(f"matrix: linear entries must be within +-{MAX_SCALE:g}")
            # relative to the matrix's size (Hadamard's bound), so that tiny scales pass
            rows = math.prod(math.sqrt(sum(x * x for x in row)) for row in linear)
            if not rows > 0 or not abs(_det3(linear)) > SINGULAR * rows:
                raise ValueError("matrix: the linear part is singular")
        scale = self.scale if isinstance(self.scale, list) else [self.scale or 1.0]
        if max(abs(v) for v in scale) > MAX_SCALE:
            raise ValueError(f"scale: must be within +-{MAX_SCALE:g}")
        return self


def _det3(m) -> float:
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


class NoiseParams(BaseModel):
    """The noise: its type, the core constructor's arguments, octaves and a transform.

    `type` gabor takes the `GaborNoise` arguments; perlin and wavelet take `frequency`
    (lattice cells per unit) and `seed` (wavelet also `tile_size`); an argument the type
    does not take is refused. Octaves: sum_k gain^k noise_k, octave k at frequency
    F0 lacunarity^k (Gabor: the core's `Fractal`, seed + k; Perlin and wavelet: their own
    in-kernel sums). Fields left out keep the core's defaults.
    """

    model_config = Finite

    type: Literal["gabor", "perlin", "wavelet"] = Field(
        "gabor", description="Noise family (those this build has: see /v1/info)."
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
    tile_size: int | None = Field(
        None, ge=8, le=128, multiple_of=2, description="Wavelet noise: cells per tile axis."
    )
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
        if self.type == "gabor":
            check_gabor_range(self, self.period)
        return self


def _radius(frequency: float, bandwidth: float, truncation: float) -> float:
    a = analytic.gaussian_width(frequency, bandwidth)
    return analytic.kernel_radius(a, truncation) if a > 0 else math.inf


def check_gabor_range(noise: NoiseParams, period) -> None:
    """Gabor parameters whose arithmetic the core can carry out, else ValueError naming the
    field: a kernel radius r (Eqn 5's support) within the coordinate range, and at most
    2^31 - 1 cells of the finest octave (radius r / lacunarity^(octaves - 1)) per period.

    period : the noise-space period (params.period, or the one `tileable` sets).
    """
    r = _radius(noise.frequency, noise.bandwidth, noise.truncation)
    if not r <= MAX_COORDINATE:
        alone = _radius(noise.frequency, 1.0, noise.truncation) > MAX_COORDINATE
        field = "frequency" if alone else "bandwidth"
        raise ValueError(
            f"{field}: the kernel's radius ({r:.3g}) would exceed the coordinate range "
            f"(+-{MAX_COORDINATE:g}); raise frequency or bandwidth"
        )
    if period is None:
        return
    finest = r / noise.lacunarity ** (noise.octaves - 1)
    longest = max(period) if isinstance(period, list) else period
    if longest / finest > MAX_PERIOD_CELLS:
        raise ValueError(
            f"period: {longest:g} holds {longest / finest:.3g} kernel cells, more than "
            f"{MAX_PERIOD_CELLS}; use a shorter period or a lower frequency"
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
    format: Literal[IMAGE_FORMATS] = "png"
    bit_depth: Literal[8, 16] = Field(8, description="PNG only: 8 or 16 bits.")

    @model_validator(mode="after")
    def _extent_order(self):
        u0, v0, u1, v1 = self.extent
        if not (u1 > u0 and v1 > v0):
            raise ValueError("extent: needs u1 > u0 and v1 > v0")
        if "strength" in self.model_fields_set and self.output != "normal":
            raise ValueError("strength: only for output normal")
        if self.output == "gradient" and self.format == "png":
            raise ValueError(
                "format: the gradient has two channels; use exr or tiff (or output normal "
                "for a PNG normal map)"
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


# -- renders, bakes and jobs -----------------------------------------------------------------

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
    fov_deg: float = Field(40.0, gt=0.0, le=179.0, description="Vertical field of view.")
    width: int = Field(512, ge=1, le=16384)
    height: int = Field(512, ge=1, le=16384)

    @model_validator(mode="after")
    def _position_with_look_at(self):
        if self.look_at is not None and self.position is None:
            raise ValueError("position: required when look_at is given")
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
            raise ValueError("stops: positions x must be strictly increasing")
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
            raise ValueError("direction: must be a non-zero vector")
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
    spp: int = Field(1, ge=1, le=4096, description="Samples per pixel.")
    colormap: ColormapParams = Field(default_factory=ColormapParams)
    light: LightParams = Field(default_factory=LightParams)
    background: RGB = [1.0, 1.0, 1.0]
    format: Literal[RENDER_FORMATS] = "png"
    quality: int = Field(90, ge=1, le=100, description="JPEG quality.")
    up: Up = Field(None, description=UP_FIELD)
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
    """

    model_config = ConfigDict(
        extra="forbid", allow_inf_nan=False, populate_by_name=True, strict=True
    )

    noise: NoiseParams = Field(default_factory=NoiseParams)
    mode: Literal["solid", "surface"] = "solid"
    resolution: int = Field(1024, ge=1, le=8192)
    padding: int = Field(4, ge=0, le=64, description="Texels of dilation past the charts.")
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
    up: Up = Field(None, description=UP_FIELD)
    run_async: bool = Field(False, alias="async", description="Always answer with a job.")

    @model_validator(mode="after")
    def _normal_needs_a_map(self):
        if self.map == "normal" and self.normal_map is None:
            raise ValueError('map: "normal" needs normal_map (e.g. {"strength": 0.05})')
        return self


class JobStatus(BaseModel):
    """A job: `state` queued, running, done, failed, cancelled or expired; `progress`
    tiles done / total; `result` the URL of the result once done (fetching it removes the
    job); `error` the problem+json body of a failed job; `timings` seconds per stage."""

    id: str
    kind: Literal["render", "bake"]
    state: Literal["queued", "running", "done", "failed", "cancelled", "expired"]
    progress: dict = Field(description='{"done": tiles done, "total": tiles}')
    created: float = Field(description="Unix time the job was created.")
    expires: float | None = Field(None, description="Unix time the result is dropped.")
    media_type: str | None = None
    result: str | None = None
    error: dict | None = None
    timings: dict | None = None


class ProblemError(BaseModel):
    """One offending input: its dotted path (`noise.frequency`, `points`) and why."""

    field: str | None
    message: str


class Problem(BaseModel):
    """An RFC 9457 problem details body (`application/problem+json`): every error."""

    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None
    errors: list[ProblemError] | None = None

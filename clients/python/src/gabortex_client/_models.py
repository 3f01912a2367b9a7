"""Typed request parameters and results.

`Noise` mirrors the service's `NoiseParams` schema field for field (tests compare the two),
but every field defaults to None, meaning "the service's default": only the fields a
caller sets travel, so a client never pins a default the service may later change.
Plain dicts are accepted wherever a `Noise` is (they go to the service as they are, and
its schema checks them).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from typing import Any, Literal, TypedDict, cast

import numpy as np

NoiseType = Literal["gabor", "perlin", "wavelet"]
Spectrum = Literal["isotropic", "anisotropic", "hybrid", "band", "spread"]
Mode = Literal["solid", "surface", "planar"]
# the service's outputs (its `output` field; each noise type's own list: `Client.info()`)
Output = Literal[
    "value", "quadrature", "phase", "intensity", "sine", "square", "sawtooth", "gradient"
]
Vec3 = Sequence[float]
# the image formats of textures and bakes, and of renders (which add JPEG)
ImageFormat = Literal["png", "exr", "tiff"]
RenderFormat = Literal["png", "jpeg", "exr", "tiff"]

TERMINAL_STATES = frozenset({"succeeded", "done", "completed", "failed", "cancelled", "expired"})
SUCCESS_STATES = frozenset({"succeeded", "done", "completed"})


def _plain(value: Any) -> Any:
    """Tuples and numpy values as JSON-ready lists and numbers."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items() if v is not None}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return cast(Any, value).to_dict()
    return value


class _Params:
    """A dataclass that serialises its non-None fields (nested ones too) for the wire."""

    def to_dict(self) -> dict[str, Any]:
        out = {}
        for f in dataclasses.fields(cast(Any, self)):
            value = getattr(self, f.name)
            if value is not None:
                out[f.metadata.get("wire", f.name)] = _plain(value)
        return out


@dataclasses.dataclass
class Transform(_Params):
    """Object-to-noise space: `matrix` (4x4 affine, row-major), or `scale` and `offset`.

    p_noise = scale * p + offset; give either the matrix or scale/offset, not both.
    """

    matrix: Sequence[Sequence[float]] | None = None
    scale: float | Vec3 | None = None
    offset: Vec3 | None = None


@dataclasses.dataclass
class Noise(_Params):
    """Noise parameters (the service's `NoiseParams`); None keeps the service default.

    Service defaults: type "gabor", frequency 4 (cycles per unit), bandwidth 1 (octaves),
    impulses 16 (per kernel support), spectrum "isotropic", direction (1, 0, 0), angle 0.5
    (radians, "spread" only), truncation 0.05, seed 0, period None, band 1, tile_size None
    (wavelet), octaves 1, lacunarity 2, gain 0.5, speed 0, drift None, time None (the
    still noise), loop 1, shutter 0, filter True, transform None. Time (Gabor noise): the
    frame at `time` of a noise whose impulses' phases turn `speed` cycles per `loop` on
    average, moving with `drift`, motion-blurred over `shutter`.
    """

    type: NoiseType | None = None
    frequency: float | None = None
    bandwidth: float | None = None
    impulses: float | None = None
    spectrum: Spectrum | None = None
    direction: Vec3 | None = None
    angle: float | None = None
    truncation: float | None = None
    seed: int | None = None
    period: float | Sequence[float] | None = None
    band: float | None = None
    tile_size: int | None = None
    octaves: int | None = None
    lacunarity: float | None = None
    gain: float | None = None
    speed: float | None = None
    drift: Vec3 | None = None
    time: float | None = None
    loop: float | None = None
    shutter: float | None = None
    filter: bool | None = None
    transform: Transform | Mapping[str, Any] | None = None


class NoiseDict(TypedDict, total=False):
    """The dict form of `Noise`, for type checkers."""

    type: NoiseType
    frequency: float
    bandwidth: float
    impulses: float
    spectrum: Spectrum
    direction: Vec3
    angle: float
    truncation: float
    seed: int
    period: float | Sequence[float]
    band: float
    tile_size: int
    octaves: int
    lacunarity: float
    gain: float
    speed: float
    drift: Vec3
    time: float
    loop: float
    shutter: float
    filter: bool
    transform: Mapping[str, Any]


@dataclasses.dataclass
class Camera(_Params):
    """A pinhole camera for `render`; left out, the service frames the mesh itself."""

    position: Vec3 | None = None
    look_at: Vec3 | None = None
    up: Vec3 | None = None
    fov_deg: float | None = None
    width: int | None = None
    height: int | None = None


@dataclasses.dataclass
class Light(_Params):
    """A directional light for `render`: c = albedo (ambient + intensity max(0, n . l)),
    `direction` pointing towards the light. Service defaults: (0.45, 0.8, 0.4), 0.85, 0.2."""

    direction: Vec3 | None = None
    intensity: float | None = None
    ambient: float | None = None


@dataclasses.dataclass
class Colormap(_Params):
    """Colours over the normalised noise value x = v / (scale sigma) for `render`:
    `stops` [{"x": -1, "color": [r, g, b]}, ...] (x increasing), linear between them.
    Service defaults: dark blue-grey at x = -1 to warm white at x = 1, scale 2."""

    stops: Sequence[Mapping[str, Any]] | None = None
    scale: float | None = None

    @classmethod
    def of(cls, *stops: tuple[float, Sequence[float]], scale: float | None = None) -> Colormap:
        """Colormap.of((-1, (0, 0, 0)), (1, (1, 1, 1))): stops as (x, colour) pairs."""
        return cls([{"x": float(x), "color": [float(c) for c in rgb]} for x, rgb in stops], scale)


def noise_dict(noise: Noise | Mapping[str, Any] | None) -> dict[str, Any]:
    """The wire form of a noise argument (None: the service's defaults)."""
    if noise is None:
        return {}
    if isinstance(noise, _Params):
        return noise.to_dict()
    if isinstance(noise, Mapping):
        plain: dict[str, Any] = _plain(dict(noise))
        return plain
    raise TypeError(f"noise: expected a Noise or a dict, got {type(noise).__name__}")


def params_dict(**fields: Any) -> dict[str, Any]:
    """A params object without the fields left as None or empty (dataclasses serialised)."""
    out = {k: _plain(v) for k, v in fields.items() if v is not None}
    return {k: v for k, v in out.items() if v != {}}


class Content(bytes):
    """Response bytes (an image, a mesh) that remember their media type.

    It is `bytes` (write it to a file as it is); `media_type` says what it holds and
    `headers` keep the rest of the answer (e.g. `X-Gabortex-Variance`).
    """

    media_type: str
    headers: dict[str, str]

    def __new__(
        cls, data: bytes, media_type: str = "", headers: Mapping[str, str] | None = None
    ) -> Content:
        obj = super().__new__(cls, data)
        obj.media_type = media_type
        obj.headers = dict(headers or {})
        return obj

    def save(self, path: str | os.PathLike[str]) -> None:
        with open(path, "wb") as f:
            f.write(self)

    def files(self) -> dict[str, bytes]:
        """A zip answer's files by name (a MIP chain's levels and manifest), in order."""
        import io
        import zipfile

        with zipfile.ZipFile(io.BytesIO(self)) as z:
            return {name: z.read(name) for name in z.namelist()}

    def unpack(self, directory: str | os.PathLike[str]) -> list[str]:
        """Write a zip answer's files into `directory` (made if missing); their paths.
        Only plain names are written: a name with a folder or '..' in it is refused."""
        os.makedirs(directory, exist_ok=True)
        paths = []
        for name, data in self.files().items():
            if os.path.basename(name) != name or name in ("", ".", ".."):
                raise ValueError(f"zip answer: refusing the file name {name!r}")
            path = os.path.join(directory, name)
            with open(path, "wb") as f:
                f.write(data)
            paths.append(path)
        return paths


@dataclasses.dataclass(frozen=True)
class StoredMesh:
    """A mesh kept by the service (`Client.store_mesh`): pass it where a mesh goes
    (`render`, `bake`, `vertices`) and only its id travels. `faces` counts triangles (0:
    a point cloud), `up` is the file format's up axis; `created` and `expires` are Unix
    seconds, `expires` moving `ttl_s` on at each use; `raw` is the service's JSON."""

    id: str
    format: str
    size: int
    vertices: int
    faces: int
    objects: int
    has_uvs: bool
    up: str
    created: float
    expires: float
    ttl_s: float
    raw: dict[str, Any] = dataclasses.field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_json(cls, body: Mapping[str, Any]) -> StoredMesh:
        names = [f.name for f in dataclasses.fields(cls) if f.name != "raw"]
        return cls(**{name: body[name] for name in names}, raw=dict(body))


@dataclasses.dataclass
class SpectrumResult:
    """The analytic power spectrum on a grid.

    frequencies : (size,) float64, the grid coordinates along xi_x and xi_y
    power : (size, size) float64, S[row = xi_y, column = xi_x] (None for a PNG answer)
    variance : analytic variance of the unfiltered noise
    variance_truncated : with the truncation loss applied (None for a PNG answer)
    image : the 16-bit PNG of log10(S / max S) when format="png", else None
    gradient_variance : E|grad n|^2 of the unfiltered noise (None for a PNG answer)
    """

    frequencies: np.ndarray | None
    power: np.ndarray | None
    variance: float
    variance_truncated: float | None = None
    image: Content | None = None
    gradient_variance: float | None = None


@dataclasses.dataclass
class Job:
    """A long request followed through the job API.

    `progress` is the fraction done in [0, 1] when the service reports it (tiles done /
    total), else None; `raw` is the service's JSON as it came.
    """

    id: str
    state: str
    progress: float | None = None
    done: float | None = None
    total: float | None = None
    raw: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def finished(self) -> bool:
        return self.state in TERMINAL_STATES

    @property
    def succeeded(self) -> bool:
        return self.state in SUCCESS_STATES

    @classmethod
    def from_json(cls, body: Mapping[str, Any], job_id: str | None = None) -> Job:
        """A Job from the status JSON (or an SSE event's data), tolerant of the layout.

        Progress may come as a fraction, as a {done, total} object, or as top-level
        done/total counts.
        """
        jid = str(body.get("id") or body.get("job_id") or job_id or "")
        state = str(body.get("state") or body.get("status") or "unknown").lower()
        prog = body.get("progress")
        done = total = None
        fraction = None
        if isinstance(prog, Mapping):
            done, total = prog.get("done"), prog.get("total")
            fraction = prog.get("fraction")
        elif isinstance(prog, (int, float)) and not isinstance(prog, bool):
            fraction = float(prog)
        done = body.get("done", done)
        total = body.get("total", total)
        if fraction is None and isinstance(done, (int, float)) and isinstance(total, (int, float)):
            fraction = done / total if total else (1.0 if state in SUCCESS_STATES else 0.0)
        if fraction is not None:
            fraction = min(max(float(fraction), 0.0), 1.0)
        return cls(jid, state, fraction, done, total, dict(body))


@dataclasses.dataclass
class JobEvent:
    """One server-sent event of a job: its `event` name, `data` (JSON when it parses)."""

    event: str
    data: Any
    id: str | None = None

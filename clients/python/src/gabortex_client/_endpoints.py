"""The public methods of both clients, each written once as a function returning a flow.

Each function here is a method of `Client` and of `AsyncClient` (`self` is the client):
it checks its arguments and builds its request at once, and returns the flow that sends
it (`_base`). `Client` wraps each to run the flow blocking, `AsyncClient` to await it, so
the two keep one signature, one docstring and one behaviour per endpoint. (`self` is
positional-only where `**params` takes the request's other fields.)
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from . import _wire
from ._base import (
    BaseClient,
    Flow,
    MeshAnswer,
    MeshInput,
    NoiseArg,
    Parse,
    Progress,
    Transport,
    Up,
    job_id_of,
)
from ._exceptions import ProblemError
from ._models import (
    Camera,
    Colormap,
    Content,
    ImageFormat,
    Job,
    Light,
    Mode,
    Output,
    RenderFormat,
    SpectrumResult,
    StoredMesh,
    params_dict,
)
from ._wire import GLB, USDA, USDZ, Call

# keyword-only parameters that steer the client, not the request: the others are fields
CLIENT_OPTIONS = frozenset(
    {"glb", "accept", "as_job", "wait", "progress", "timeout", "mesh_format"}
)


@functools.cache
def _field_names(endpoint: Callable[..., Any]) -> tuple[str, ...]:
    parameters = inspect.signature(endpoint).parameters.values()
    return tuple(
        p.name for p in parameters if p.kind is p.KEYWORD_ONLY and p.name not in CLIENT_OPTIONS
    )


def _fields(endpoint: Callable[..., Any], arguments: Mapping[str, Any]) -> dict[str, Any]:
    """The request's fields of a call of `endpoint`: each keyword-only parameter but the
    `CLIENT_OPTIONS`, in the signature's order, as `arguments` (the call's `locals()`)
    holds it; so every keyword an endpoint takes reaches the wire under its own name."""
    return {name: arguments[name] for name in _field_names(endpoint)}


def points(
    self: BaseClient,
    points: ArrayLike,
    noise: NoiseArg = None,
    *,
    mode: Mode = "solid",
    normals: ArrayLike | None = None,
    footprint: ArrayLike | None = None,
    transport: Transport = "auto",
    output: Output | None = None,
) -> Flow[np.ndarray]:
    """Noise values (or another output) at points, the service's exact core values.

    points : (N, 3) float [(N, 2) in planar mode]
    normals : (N, 3) float, required in surface mode
    footprint : (N, 3, 2) float [(N, 2, 2) planar], 1-sigma axes of a Gaussian filter
    transport : "auto" (.npy from `npy_threshold` points), "json" or "npy"
    output : what to evaluate (default the value): value, quadrature, intensity,
        phase, sine, square, sawtooth, gradient (those the noise defines: `info()`)
    returns : (N,) float32, or (N, k) float32 for the gradient (k = 3 solid, 2 planar
        and surface, along the normal's tangent frame)
    """
    call = self._points_call(points, noise, mode, normals, footprint, transport, output)
    return self._run(call)


def vertices(
    self: BaseClient,
    mesh: MeshInput,
    noise: NoiseArg = None,
    *,
    mode: Literal["surface", "solid"] = "surface",
    footprint: float | Literal["edges"] | None = None,
    output: Output | None = None,
    format: MeshAnswer | None = None,
    mesh_format: str | None = None,
    up: Up | None = None,
) -> Flow[np.ndarray | Content]:
    """Noise (or another output) at a mesh's vertices.

    mesh : a path, bytes, a file object or a trimesh object (OBJ, PLY, STL, OFF, GLB,
        glTF)
    footprint : filter radius around each vertex (object space), or "edges"
    output : what to evaluate (default the value; see `points`)
    format : "values" (default), or the coloured mesh back: "ply", "glb" (attribute
        named after the output: PLY `noise`/`phase`/`gradient_x..z`, GLB
        `_NOISE`/`_PHASE`/`_GRADIENT`; the gradient as a world-space vector), "usdz"
        or "usda" (USD: a UsdGeom Mesh per object over its file vertices, the output as
        the vertex primvar named as PLY's property, `primvars:noise`, ...)
    up : the file's up axis (default: the format's convention, +z for PLY and STL)
    returns : (V,) float32 values, one per vertex of the file in its order ((V, k) for
        the gradient), or the coloured mesh as `Content` (ply, glb, usdz, usda)
    """
    call = self._vertices_call(mesh, noise, mode, footprint, output, format, mesh_format, up)
    return self._run(call)


def texture(
    self: BaseClient,
    noise: NoiseArg = None,
    *,
    width: int | None = None,
    height: int | None = None,
    extent: Sequence[float] | None = None,
    tileable: bool | None = None,
    mipmaps: bool | None = None,
    format: ImageFormat | None = None,
    bit_depth: Literal[8, 16] | None = None,
    output: Output | Literal["normal"] | None = None,
    strength: float | None = None,
    frames: int | None = None,
    animation: Literal["zip", "flipbook", "webp", "apng"] | None = None,
) -> Flow[Content]:
    """A planar noise image over extent [u0, v0, u1, v1] (PNG grey, EXR/TIFF raw).

    output : what the image holds (default the value; see `points`): a grey PNG of a
        scalar output, a two-channel EXR/TIFF of the gradient, or "normal": a
        tangent-space normal map (OpenGL, +Y up) of the height strength * value
    mipmaps : the whole MIP chain, each level filtered by the noise: one MIP-mapped
        EXR/TIFF, or for PNG a zip (`Content.files()`, `Content.unpack(folder)`)
    frames : an animation over one loop of an animated noise (`Noise.speed`, `drift`):
        `animation` "zip" (the frames and texture.json), "flipbook" (one atlas image),
        "webp" or "apng" (an 8-bit looping preview)
    """
    return self._run(self._texture_call(noise, _fields(texture, locals())))


def spectrum(
    self: BaseClient,
    noise: NoiseArg = None,
    *,
    mode: Literal["planar", "solid"] | None = None,
    size: int | None = None,
    max_frequency: float | None = None,
    format: Literal["json", "png"] | None = None,
    dynamic_range: float | None = None,
) -> Flow[SpectrumResult]:
    """The analytic power spectrum on a size x size grid and the variance."""
    return self._run(self._spectrum_call(noise, _fields(spectrum, locals())))


def render(
    self: BaseClient,
    /,
    mesh: MeshInput,
    noise: NoiseArg = None,
    *,
    mode: Literal["surface", "solid", "uv"] | None = None,
    camera: Camera | Mapping[str, Any] | None = None,
    spp: int | None = None,
    colormap: Colormap | Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
    light: Light | Mapping[str, Any] | None = None,
    background: Sequence[float] | None = None,
    format: RenderFormat | None = None,
    quality: int | None = None,
    up: Up | None = None,
    bump: float | None = None,
    as_job: bool | None = None,
    wait: bool = True,
    progress: Progress | None = None,
    timeout: float | None = None,
    mesh_format: str | None = None,
    **params: Any,
) -> Flow[Content | Job]:
    """An image of the mesh wearing the noise (`Content`), or its `Job` (wait=False).

    camera : `Camera` or {position, look_at, up, fov_deg, width, height}; left out,
        the service frames the mesh from a three-quarter view about its up axis
    up : the file's up axis (default: the format's convention, +z for PLY and STL)
    colormap : {"stops": [{"x": -1, "color": [r, g, b]}, ...], "scale": 2}, or just
        the list of stops (x in units of `scale` sigma)
    light : {"direction": [x, y, z], "intensity": 0.85, "ambient": 0.2}
    background : [r, g, b]
    format : png (8-bit RGB), jpeg (`quality`), tiff (16-bit), exr (float channels
        plus `noise`, Z and N.x/N.y/N.z)
    bump : shade the surface as if moved along its normal by bump x the noise value
        (normal normalize(n - bump grad_s v)); None or 0: the mesh's normals

    Large renders (or as_job=True) run as jobs; they are followed to the end and
    `progress(job)` is called at each update. Other keyword arguments go into the
    request's params as they are.
    """
    if isinstance(colormap, Sequence) and not isinstance(colormap, str):
        colormap = {"stops": list(colormap)}
    fields = _fields(render, locals())
    if as_job is not None:
        params["async"] = as_job
    call = self._mesh_job_call("/v1/render", mesh, noise, mesh_format, None, fields, params)
    return self._run(call, wait=wait, progress=progress, timeout=timeout)


def bake(
    self: BaseClient,
    /,
    mesh: MeshInput,
    noise: NoiseArg = None,
    *,
    mode: Literal["surface", "solid"] | None = None,
    resolution: int | None = None,
    padding: int | None = None,
    format: ImageFormat | Literal["glb"] | None = None,
    bit_depth: Literal[8, 16] | None = None,
    up: Up | None = None,
    normal_map: float | Mapping[str, Any] | None = None,
    map: Literal["noise", "normal"] | None = None,
    mipmaps: bool | None = None,
    udim: bool | None = None,
    material: Mapping[str, Any] | None = None,
    texture_transform: Mapping[str, Any] | None = None,
    compress: Literal["draco"] | None = None,
    glb: bool = False,
    accept: Literal["glb", "usdz", "usda"] | None = None,
    as_job: bool | None = None,
    wait: bool = True,
    progress: Progress | None = None,
    timeout: float | None = None,
    mesh_format: str | None = None,
    **params: Any,
) -> Flow[Content | Job]:
    """A resolution^2 texture in the mesh's UV space (`Content`): PNG grey, EXR/TIFF
    raw values; or the mesh as GLB with it as base colour (glb=True: Accept
    model/gltf-binary). `padding` texels of dilation across UV seams. Jobs as for
    `render`.

    accept : "glb" (as glb=True), or "usdz": the mesh as USDZ bound to a UsdPreviewSurface
        with the same textures (the grey bake as diffuseColor, the normal map as its
        normal); "usda" is refused by the service (406: a text layer holds no images)

    normal_map : a strength s (or {"strength": s}): also bake a tangent-space normal
        map of the noise as a height field s x value; a GLB then carries it as its
        normalTexture (with TANGENT attributes), and map="normal" makes a PNG, EXR or
        TIFF answer the normal map instead of the noise
    mipmaps : the MIP chain, each level baked with its own texel footprints (PNG, EXR,
        TIFF; not GLB), as `texture` answers it
    udim : one texture per UDIM tile the UVs use (1001 + u + 10 v): a zip of
        `bake.<UDIM>.<ext>` (and `bake_normal.<UDIM>.<ext>`) and `bake.json`
        (`Content.files()`, `Content.unpack(folder)`)
    material : GLB only: the PBR material's channels as ramps of the noise, e.g.
        {"base_color": {"stops": [{"x": 0.3, "color": [0.1, 0.2, 0.6]}, {"x": 0.7,
        "color": [0.9, 0.8, 0.1]}]}, "roughness": {"stops": [{"x": 0, "value": 0.2},
        {"x": 1, "value": 0.9}]}, "metallic": {"stops": [...], "noise": {...}}}: stop
        positions x the bake's grey value in [0, 1], colours sRGB, values in [0, 1]; a
        channel's own `noise` is baked over the same UVs; one stop is a constant
    texture_transform : GLB only: {"offset": [u, v], "rotation": radians, "scale":
        [su, sv]} written as KHR_texture_transform on every texture
    compress : "draco": Draco-compressed primitives (KHR_draco_mesh_compression)
    """
    if normal_map is not None and not isinstance(normal_map, Mapping):
        normal_map = {"strength": normal_map}
    fields = _fields(bake, locals())
    if as_job is not None:
        params["async"] = as_job
    if accept not in (None, "glb", "usdz", "usda"):
        raise ValueError(f"accept: expected glb, usdz or usda, got {accept!r}")
    media_type = {"glb": GLB, "usdz": USDZ, "usda": USDA}.get(accept or ("glb" if glb else ""))
    call = self._mesh_job_call("/v1/bake", mesh, noise, mesh_format, media_type, fields, params)
    return self._run(call, wait=wait, progress=progress, timeout=timeout)


def store_mesh(
    self: BaseClient,
    mesh: MeshInput,
    *,
    ttl_s: float | None = None,
    mesh_format: str | None = None,
) -> Flow[StoredMesh]:
    """Send a mesh once and keep it on the service: the `StoredMesh` goes wherever a mesh
    goes (`render`, `bake`, `vertices`) and only its id travels, so a tool that renders
    one mesh many times sends it once. The service decodes and checks it now (the same
    errors as a render's upload) and keeps it `ttl_s` after this and after each use
    (default: the server's `mesh_ttl_s`); each key holds a bounded share (429 beyond).

    mesh : a path, bytes, a file object or a trimesh object (OBJ, PLY, STL, OFF, GLB, glTF)
    """
    params = params_dict(ttl_s=ttl_s)
    call = Call(
        "POST",
        "/v1/meshes",
        _stored_of,
        data={"params": _wire.params_part(params)} if params else None,
        files={"mesh": _wire.mesh_part(mesh, mesh_format)},
    )
    return self._run(call)


def stored_meshes(self: BaseClient) -> Flow[list[StoredMesh]]:
    """The meshes the service keeps for this key, the oldest first."""
    response = yield from self._send(self._get("/v1/meshes", lambda r: r))
    return [StoredMesh.from_json(m) for m in response.json()["meshes"]]


def stored_mesh(self: BaseClient, mesh: StoredMesh | str) -> Flow[StoredMesh]:
    """A stored mesh's record now (its `expires` as the last use moved it); NotFoundError
    when it has expired or was deleted."""
    return self._run(self._get(f"/v1/meshes/{_mesh_id_of(mesh)}", _stored_of))


def delete_mesh(self: BaseClient, mesh: StoredMesh | str) -> Flow[None]:
    """Delete a stored mesh now, freeing its share; NotFoundError when there is none."""
    yield from self._send(Call("DELETE", f"/v1/meshes/{_mesh_id_of(mesh)}", _wire.json_of))
    return None


def _stored_of(response) -> StoredMesh:
    return StoredMesh.from_json(response.json())


def _mesh_id_of(mesh: StoredMesh | str) -> str:
    mesh_id = mesh.id if isinstance(mesh, StoredMesh) else str(mesh)
    if not mesh_id or not all(c.isalnum() or c in "-_" for c in mesh_id):
        raise ValueError(f"mesh: not a stored mesh id: {mesh_id!r}")
    return mesh_id


def info(self: BaseClient) -> Flow[dict[str, Any]]:
    """Version, device, limits, noise types and formats of the service."""
    return self._run(self._get("/v1/info"))


def health(self: BaseClient) -> Flow[dict[str, Any]]:
    """Liveness (`{"status": "ok"}`); raises TransportError when nothing answers."""
    return self._run(self._get("/healthz"))


def ready(self: BaseClient) -> Flow[bool]:
    """Whether kernels are loaded (no retries: a 503 is a plain False)."""
    try:
        yield from self._send(self._get("/readyz"), retry=False)
    except ProblemError as exc:
        if exc.status == 503:
            return False
        raise
    return True


def job(self: BaseClient, job: Job | str) -> Flow[Job]:
    """A job's state and progress."""
    response = yield from self._send(self._get(self._job_path(job)))
    return Job.from_json(response.json(), job_id_of(job))


def job_result(self: BaseClient, job: Job | str, parse: Parse = _wire.content_of) -> Flow[Any]:
    """A finished job's result (`Content`); results survive until fetched or expired."""
    return self._run(self._get(self._job_path(job, "/result"), parse))


def cancel_job(self: BaseClient, job: Job | str) -> Flow[Job | None]:
    """Cancel a job (DELETE): its work stops; returns its state when the service says."""
    response = yield from self._send(Call("DELETE", self._job_path(job), _wire.json_of))
    if response.content and "json" in response.headers.get("content-type", ""):
        return Job.from_json(response.json(), job_id_of(job))
    return None


def wait(
    self: BaseClient,
    job: Job | str,
    *,
    progress: Progress | None = None,
    timeout: float | None = None,
    events: bool = True,
    parse: Parse = _wire.content_of,
) -> Flow[Any]:
    """Follow a job to its end and return its result.

    Follows the event stream when `events` (falling back to polling when the service
    has none), reports each update to `progress(job)`, and raises JobError when the
    job fails or is cancelled, TransportError after `timeout` seconds.
    """
    return self._wait(job, progress, timeout, events, parse)

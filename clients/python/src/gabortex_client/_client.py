"""`Client` and `AsyncClient`: one method per endpoint of a gabortex service.

Both build the same `Call`s (`_Endpoints`) and differ only in how they send them. A call
is retried with exponential back-off on 429 and 503 (the service's "queue full" and "not
ready / timed out") and on refused connections, waiting what `Retry-After` says when the
service says it, for a bounded number of attempts. A 202 answer is a job: the client
follows it through `/v1/jobs/{id}` (server-sent events, else polling), reports progress
to a callback and returns the job's result as if the request had answered at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import email.utils
import os
import random
import time
import warnings
from collections.abc import AsyncIterator, Callable, Iterator, Mapping, Sequence
from typing import Any, Literal

import httpx
import numpy as np

from . import _wire
from ._exceptions import (
    GabortexError,
    JobError,
    NotFoundError,
    ProblemError,
    TransportError,
    error_from_response,
    problem_fields,
)
from ._models import (
    Camera,
    Colormap,
    Content,
    Job,
    JobEvent,
    Light,
    Mode,
    Noise,
    Output,
    SpectrumResult,
    noise_dict,
    params_dict,
)
from ._wire import GLB, JSON, NPY, PLY, Call

DEFAULT_URL = "http://127.0.0.1:8000"
Progress = Callable[[Job], Any]
Transport = Literal["auto", "json", "npy"]
MeshAnswer = Literal["values", "ply", "glb"]


@dataclasses.dataclass
class Retry:
    """Bounded retries: `attempts` tries in all, delays backoff * 2^k (jittered, at most
    max_delay), or the service's `Retry-After` (at most max_delay) when it gives one."""

    attempts: int = 4
    backoff: float = 0.25
    max_delay: float = 30.0
    statuses: tuple[int, ...] = (429, 503)

    def delay(self, attempt: int, response: httpx.Response | None) -> float:
        after = retry_after(response) if response is not None else None
        if after is not None:
            return min(after, self.max_delay)
        base = self.backoff * 2.0**attempt
        return min(base * (0.5 + random.random() / 2), self.max_delay)


def retry_after(response: httpx.Response) -> float | None:
    """Seconds from a Retry-After header (delta-seconds or an HTTP date), else None."""
    value = response.headers.get("retry-after")
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


def _job_from_accepted(response: httpx.Response) -> Job:
    """The job a 202 answer names: its JSON body, else the id at the end of Location."""
    body: dict = {}
    try:
        parsed = response.json()
        body = parsed if isinstance(parsed, dict) else {}
    except ValueError:
        pass
    location = response.headers.get("location", "")
    job_id = body.get("id") or body.get("job_id") or location.rstrip("/").rsplit("/", 1)[-1]
    if not job_id:
        raise GabortexError(
            "202 Accepted without a job id or Location", status=202, response=response
        )
    body.setdefault("state", "queued")
    return Job.from_json(body, str(job_id))


def _job_failure(job: Job) -> JobError:
    """The error for a job that ended without a result (its problem details if given)."""
    err = job.raw.get("error") or job.raw.get("problem")
    kwargs: dict = {}
    detail = f"job {job.id} {job.state}"
    if isinstance(err, Mapping):
        kwargs = problem_fields(err)
        kwargs["status"] = err.get("status")
        detail += f": {err.get('detail') or err.get('title') or ''}".rstrip(": ")
    elif isinstance(err, str):
        detail += f": {err}"
    kwargs["title"] = kwargs.get("title") or f"Job {job.state}"
    return JobError(detail, job=job, **kwargs)


def _retry_job(exc: JobError, retry: Retry, attempt: int) -> bool:
    """Whether a failed job is worth submitting again: its work met a full queue (429;
    not a 503, which may be a job that ran out of time), and attempts are left."""
    return exc.status == 429 and 429 in retry.statuses and attempt < retry.attempts - 1


def _event_job(event: JobEvent, job_id: str) -> Job | None:
    """A Job from one event: its data's state and progress (the event name as a state
    when the data has none)."""
    data = event.data if isinstance(event.data, dict) else {}
    if not data and event.event in ("message", "ping", "keepalive"):
        return None
    body = dict(data)
    if "state" not in body and "status" not in body:
        body["state"] = event.event if event.event not in ("progress", "message") else "running"
    return Job.from_json(body, job_id)


class _Endpoints:
    """Builds the `Call` of every endpoint; the subclasses send them."""

    def __init__(
        self,
        base_url: str | None = None,
        *,
        timeout: float | httpx.Timeout | None = 60.0,
        api_key: str | None = None,
        retries: int | Retry = 4,
        npy_threshold: int = 1024,
        poll_interval: float = 0.2,
        headers: Mapping[str, str] | None = None,
    ):
        self.base_url = (base_url or os.environ.get("GABORTEX_URL") or DEFAULT_URL).rstrip("/")
        self.timeout = timeout
        self.retry = retries if isinstance(retries, Retry) else Retry(attempts=max(1, retries))
        self.npy_threshold = int(npy_threshold)
        self.poll_interval = float(poll_interval)
        self._headers = {"user-agent": "gabortex-client/0.1", **(headers or {})}
        api_key = api_key if api_key is not None else os.environ.get("GABORTEX_API_KEY")
        if api_key:
            self._headers["authorization"] = f"Bearer {api_key}"

    # -- request builders ---------------------------------------------------------------

    def _points_call(self, points, noise, mode, normals, footprint, transport, output=None) -> Call:
        arrays = {"points": _array(points, "points", 2)}
        if normals is not None:
            arrays["normals"] = _array(normals, "normals", 2)
        if footprint is not None:
            arrays["footprint"] = _array(footprint, "footprint", 3)
        params = params_dict(noise=noise_dict(noise), mode=mode, output=output)
        if transport not in ("auto", "json", "npy"):
            raise ValueError(f"transport: expected auto, json or npy, got {transport!r}")
        binary = transport == "npy" or (
            transport == "auto" and len(arrays["points"]) >= self.npy_threshold
        )
        one_length = len({len(v) for v in arrays.values()}) == 1
        if binary and one_length:  # the whole body one .npy: the points, or records of all
            body = arrays["points"] if len(arrays) == 1 else None
            return Call(
                "POST",
                "/v1/noise/points",
                _wire.values_of,
                content=_wire.to_npy(body) if body is not None else _wire.to_records_npy(arrays),
                params={"params": _wire.params_part(params)},
                headers={"accept": NPY, "content-type": NPY},
            )
        if binary:  # rows that disagree: as parts, so that the server names the field
            return Call(
                "POST",
                "/v1/noise/points",
                _wire.values_of,
                data={"params": _wire.params_part(params)},
                files={k: (f"{k}.npy", _wire.to_npy(v), NPY) for k, v in arrays.items()},
                headers={"accept": NPY},
            )
        body = {**params, **{k: v.tolist() for k, v in arrays.items()}}
        return Call(
            "POST", "/v1/noise/points", _wire.values_of, json=body, headers={"accept": JSON}
        )

    def _vertices_call(
        self, mesh, noise, mode, footprint, output, format, mesh_format, up=None
    ) -> Call:
        output, format = _mesh_answer(output, format)
        accept = {"values": NPY, "ply": PLY, "glb": GLB}.get(format)
        if accept is None:
            raise ValueError(f"format: expected values, ply or glb, got {format!r}")
        params = params_dict(
            noise=noise_dict(noise), mode=mode, footprint=footprint, up=up, output=output
        )
        parse = _wire.values_of if format == "values" else _wire.content_of
        return Call(
            "POST",
            "/v1/noise/mesh",
            parse,
            data={"params": _wire.params_part(params)},
            files={"mesh": _wire.mesh_part(mesh, mesh_format)},
            headers={"accept": accept},
        )

    def _texture_call(self, noise, fields) -> Call:
        body = params_dict(noise=noise_dict(noise), **fields)
        return Call("POST", "/v1/texture", _wire.content_of, json=body)

    def _spectrum_call(self, noise, fields) -> Call:
        body = params_dict(noise=noise_dict(noise), **fields)
        return Call("POST", "/v1/spectrum", _spectrum_of, json=body)

    def _mesh_job_call(self, path, mesh, noise, mesh_format, accept, fields, extra) -> Call:
        # extra: params this client has no keyword for yet, sent as they are
        params = params_dict(noise=noise_dict(noise), **fields, **extra)
        headers = {"accept": accept} if accept else {}
        return Call(
            "POST",
            path,
            _wire.content_of,
            data={"params": _wire.params_part(params)},
            files={"mesh": _wire.mesh_part(mesh, mesh_format)},
            headers=headers,
            jobs=True,
        )

    def _render_call(self, mesh, noise, mesh_format, fields, extra) -> Call:
        return self._mesh_job_call("/v1/render", mesh, noise, mesh_format, None, fields, extra)

    def _bake_call(self, mesh, noise, mesh_format, glb, fields, extra) -> Call:
        accept = GLB if glb else None
        return self._mesh_job_call("/v1/bake", mesh, noise, mesh_format, accept, fields, extra)

    @staticmethod
    def _get(path: str, parse=_wire.json_of) -> Call:
        return Call("GET", path, parse)

    @staticmethod
    def _job_path(job: Job | str, tail: str = "") -> str:
        job_id = job.id if isinstance(job, Job) else str(job)
        return f"/v1/jobs/{job_id}{tail}"

    def _poll_delay(self, attempt: int, response: httpx.Response | None) -> float:
        after = retry_after(response) if response is not None else None
        if after is not None:
            return min(after, 5.0)
        return min(self.poll_interval * 1.5**attempt, 2.0)


def _mesh_answer(output, format) -> tuple[str | None, str]:
    """(the noise output, the answer's format) of a `vertices` call. `output` named the
    answer's format before noise outputs existed: values, ply and glb there still mean
    that (with a DeprecationWarning), and are never noise outputs."""
    if output in ("values", "ply", "glb"):
        warnings.warn(
            f"vertices(output={output!r}) is now format={output!r}; output names the noise "
            "output (value, phase, gradient, ...)",
            DeprecationWarning,
            stacklevel=4,
        )
        if format not in (None, output):
            raise ValueError(f"format: {format!r} and the older output={output!r} disagree")
        return None, output
    return output, format or "values"


def _array(value, name: str, ndim: int) -> np.ndarray:
    """A float array of rank `ndim` (float32/float64 kept as given, others as float64)."""
    arr = np.asarray(value)
    if arr.dtype.kind != "f":
        arr = arr.astype(np.float64)
    if arr.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {arr.shape}")
    return arr


def _spectrum_of(response: httpx.Response) -> SpectrumResult:
    if response.headers.get("content-type", "").startswith("image/"):
        variance = float(response.headers.get("x-gabortex-variance", "nan"))
        return SpectrumResult(None, None, variance, None, _wire.content_of(response))
    body = response.json()
    return SpectrumResult(
        np.asarray(body["frequencies"], dtype=np.float64),
        np.asarray(body["power"], dtype=np.float64),
        float(body["variance"]),
        float(body["variance_truncated"]),
        gradient_variance=body.get("gradient_variance"),
    )


def _render_fields(mode, camera, spp, colormap, light, background, format, quality) -> dict:
    if isinstance(colormap, Sequence) and not isinstance(colormap, str):
        colormap = {"stops": list(colormap)}
    return dict(
        mode=mode,
        camera=camera,
        spp=spp,
        colormap=colormap,
        light=light,
        background=background,
        format=format,
        quality=quality,
    )


def _bake_fields(mode, resolution, padding, format, bit_depth, up, normal_map, map) -> dict:
    if normal_map is not None and not isinstance(normal_map, Mapping):
        normal_map = {"strength": normal_map}
    return dict(
        mode=mode,
        resolution=resolution,
        padding=padding,
        format=format,
        bit_depth=bit_depth,
        up=up,
        normal_map=normal_map,
        map=map,
    )


class Client(_Endpoints):
    """A blocking client::

        with Client("http://127.0.0.1:8000") as gt:
            values = gt.points(pts, noise={"frequency": 3.0}, mode="solid")  # (N,) float32
            png = gt.render("bunny.obj", Noise(frequency=8), progress=print)

    base_url : the service (default: $GABORTEX_URL, else http://127.0.0.1:8000)
    timeout : seconds per request (httpx timeout; None waits forever)
    api_key : sent as `Authorization: Bearer <key>` (default: $GABORTEX_API_KEY)
    retries : attempts in all on 429/503/refused connections (or a `Retry`)
    npy_threshold : points from which arrays travel as .npy instead of JSON
    transport : an httpx transport (tests pass httpx.MockTransport)
    """

    def __init__(
        self,
        base_url: str | None = None,
        *,
        transport: httpx.BaseTransport | None = None,
        **kwargs,
    ):
        super().__init__(base_url, **kwargs)
        self._http = httpx.Client(
            base_url=self.base_url,
            timeout=self.timeout,
            headers=self._headers,
            transport=transport,
        )
        self._sleep = time.sleep

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    # -- sending --------------------------------------------------------------------------

    def _send(self, call: Call, retry: bool = True) -> httpx.Response:
        attempts = self.retry.attempts if retry else 1
        for attempt in range(attempts):
            last = attempt == attempts - 1
            try:
                kwargs = call.request_kwargs(pieces=True)
                response = self._http.request(call.method, call.path, **kwargs)
            except httpx.ConnectError as exc:
                if last:
                    raise TransportError(f"cannot connect to {self.base_url}: {exc}") from exc
                self._sleep(self.retry.delay(attempt, None))
                continue
            except httpx.TimeoutException as exc:
                raise TransportError(f"{call.method} {call.path} timed out: {exc}") from exc
            except httpx.HTTPError as exc:
                raise TransportError(f"{call.method} {call.path} failed: {exc}") from exc
            if response.status_code in self.retry.statuses and not last:
                self._sleep(self.retry.delay(attempt, response))
                continue
            if response.status_code >= 400:
                raise error_from_response(response)
            return response
        raise AssertionError("unreachable")

    def _run(
        self,
        call: Call,
        wait: bool = True,
        progress: Progress | None = None,
        timeout: float | None = None,
    ):
        for attempt in range(self.retry.attempts):
            response = self._send(call)
            if response.status_code != 202 or not call.jobs:
                return call.parse(response)
            job = _job_from_accepted(response)
            if not wait:
                return job
            try:
                return self.wait(job, progress=progress, timeout=timeout, parse=call.parse)
            except JobError as exc:  # a job refused by a full queue: submit it again
                if not _retry_job(exc, self.retry, attempt):
                    raise
                self._sleep(self.retry.delay(attempt, None))
        raise AssertionError("unreachable")

    # -- endpoints ------------------------------------------------------------------------

    def points(
        self,
        points,
        noise: Noise | Mapping | None = None,
        *,
        mode: Mode = "solid",
        normals=None,
        footprint=None,
        transport: Transport = "auto",
        output: Output | None = None,
    ) -> np.ndarray:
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
        self,
        mesh,
        noise: Noise | Mapping | None = None,
        *,
        mode: Literal["surface", "solid"] = "surface",
        footprint: float | Literal["edges"] | None = None,
        output: Output | None = None,
        format: MeshAnswer | None = None,
        mesh_format: str | None = None,
        up: Literal["+x", "-x", "+y", "-y", "+z", "-z"] | None = None,
    ):
        """Noise (or another output) at a mesh's vertices.

        mesh : a path, bytes, a file object or a trimesh object (OBJ, PLY, STL, OFF, GLB,
            glTF)
        footprint : filter radius around each vertex (object space), or "edges"
        output : what to evaluate (default the value; see `points`)
        format : "values" (default), or the coloured mesh back: "ply", "glb" (attribute
            named after the output: PLY `noise`/`phase`/`gradient_x..z`, GLB
            `_NOISE`/`_PHASE`/`_GRADIENT`; the gradient as a world-space vector)
        up : the file's up axis (default: the format's convention, +z for PLY and STL)
        returns : (V,) float32 values, one per vertex of the file in its order ((V, k) for
            the gradient), or the coloured mesh as `Content` (ply, glb)
        """
        call = self._vertices_call(mesh, noise, mode, footprint, output, format, mesh_format, up)
        return self._run(call)

    def texture(
        self,
        noise: Noise | Mapping | None = None,
        *,
        width: int | None = None,
        height: int | None = None,
        extent: Sequence[float] | None = None,
        tileable: bool | None = None,
        format: Literal["png", "exr", "tiff"] | None = None,
        bit_depth: Literal[8, 16] | None = None,
        output: Output | Literal["normal"] | None = None,
        strength: float | None = None,
    ) -> Content:
        """A planar noise image over extent [u0, v0, u1, v1] (PNG grey, EXR/TIFF raw).

        output : what the image holds (default the value; see `points`): a grey PNG of a
            scalar output, a two-channel EXR/TIFF of the gradient, or "normal": a
            tangent-space normal map (OpenGL, +Y up) of the height strength * value
        """
        fields = dict(
            width=width,
            height=height,
            extent=extent,
            tileable=tileable,
            format=format,
            bit_depth=bit_depth,
            output=output,
            strength=strength,
        )
        return self._run(self._texture_call(noise, fields))

    def spectrum(
        self,
        noise: Noise | Mapping | None = None,
        *,
        mode: Literal["planar", "solid"] | None = None,
        size: int | None = None,
        max_frequency: float | None = None,
        format: Literal["json", "png"] | None = None,
        dynamic_range: float | None = None,
    ) -> SpectrumResult:
        """The analytic power spectrum on a size x size grid and the variance."""
        fields = dict(
            mode=mode,
            size=size,
            max_frequency=max_frequency,
            format=format,
            dynamic_range=dynamic_range,
        )
        return self._run(self._spectrum_call(noise, fields))

    def render(
        self,
        mesh,
        noise: Noise | Mapping | None = None,
        *,
        mode: Literal["surface", "solid", "uv"] | None = None,
        camera: Camera | Mapping | None = None,
        spp: int | None = None,
        colormap: Colormap | Mapping | Sequence | None = None,
        light: Light | Mapping | None = None,
        background: Sequence[float] | None = None,
        format: Literal["png", "jpeg", "exr", "tiff"] | None = None,
        quality: int | None = None,
        up: Literal["+x", "-x", "+y", "-y", "+z", "-z"] | None = None,
        bump: float | None = None,
        as_job: bool | None = None,
        wait: bool = True,
        progress: Progress | None = None,
        timeout: float | None = None,
        mesh_format: str | None = None,
        **params,
    ):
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
        fields = _render_fields(mode, camera, spp, colormap, light, background, format, quality)
        fields.update(up=up, bump=bump)
        if as_job is not None:
            params["async"] = as_job
        call = self._render_call(mesh, noise, mesh_format, fields, params)
        return self._run(call, wait=wait, progress=progress, timeout=timeout)

    def bake(
        self,
        mesh,
        noise: Noise | Mapping | None = None,
        *,
        mode: Literal["surface", "solid"] | None = None,
        resolution: int | None = None,
        padding: int | None = None,
        format: Literal["png", "exr", "tiff", "glb"] | None = None,
        bit_depth: Literal[8, 16] | None = None,
        up: Literal["+x", "-x", "+y", "-y", "+z", "-z"] | None = None,
        normal_map: float | Mapping | None = None,
        map: Literal["noise", "normal"] | None = None,
        glb: bool = False,
        as_job: bool | None = None,
        wait: bool = True,
        progress: Progress | None = None,
        timeout: float | None = None,
        mesh_format: str | None = None,
        **params,
    ):
        """A resolution^2 texture in the mesh's UV space (`Content`): PNG grey, EXR/TIFF
        raw values; or the mesh as GLB with it as base colour (glb=True: Accept
        model/gltf-binary). `padding` texels of dilation across UV seams. Jobs as for
        `render`.

        normal_map : a strength s (or {"strength": s}): also bake a tangent-space normal
            map of the noise as a height field s x value; a GLB then carries it as its
            normalTexture (with TANGENT attributes), and map="normal" makes a PNG, EXR or
            TIFF answer the normal map instead of the noise
        """
        fields = _bake_fields(mode, resolution, padding, format, bit_depth, up, normal_map, map)
        if as_job is not None:
            params["async"] = as_job
        call = self._bake_call(mesh, noise, mesh_format, glb, fields, params)
        return self._run(call, wait=wait, progress=progress, timeout=timeout)

    def info(self) -> dict:
        """Version, device, limits, noise types and formats of the service."""
        return self._run(self._get("/v1/info"))

    def health(self) -> dict:
        """Liveness (`{"status": "ok"}`); raises TransportError when nothing answers."""
        return self._run(self._get("/healthz"))

    def ready(self) -> bool:
        """Whether kernels are loaded (no retries: a 503 is a plain False)."""
        try:
            self._send(self._get("/readyz"), retry=False)
        except ProblemError as exc:
            if exc.status == 503:
                return False
            raise
        return True

    # -- jobs -----------------------------------------------------------------------------

    def job(self, job: Job | str) -> Job:
        """A job's state and progress."""
        response = self._send(self._get(self._job_path(job)))
        return Job.from_json(response.json(), job.id if isinstance(job, Job) else str(job))

    def job_result(self, job: Job | str, parse=_wire.content_of):
        """A finished job's result (`Content`); results survive until fetched or expired."""
        return self._run(self._get(self._job_path(job, "/result"), parse))

    def cancel_job(self, job: Job | str) -> Job | None:
        """Cancel a job (DELETE): its work stops; returns its state when the service says."""
        response = self._send(Call("DELETE", self._job_path(job), _wire.json_of))
        if response.content and "json" in response.headers.get("content-type", ""):
            return Job.from_json(response.json(), job.id if isinstance(job, Job) else str(job))
        return None

    def job_events(self, job: Job | str) -> Iterator[JobEvent]:
        """The job's server-sent events, as they come, until the service ends the stream."""
        path = self._job_path(job, "/events")
        with self._http.stream("GET", path, headers={"accept": "text/event-stream"}) as resp:
            if resp.status_code >= 400:
                resp.read()
                raise error_from_response(resp)
            decoder = _wire.SSEDecoder()
            for line in resp.iter_lines():
                out = decoder.feed(line)
                if out is not None:
                    yield JobEvent(out[0], _wire.decode_data(out[1]), out[2])

    def wait(
        self,
        job: Job | str,
        *,
        progress: Progress | None = None,
        timeout: float | None = None,
        events: bool = True,
        parse=_wire.content_of,
    ):
        """Follow a job to its end and return its result.

        Follows the event stream when `events` (falling back to polling when the service
        has none), reports each update to `progress(job)`, and raises JobError when the
        job fails or is cancelled, TransportError after `timeout` seconds.
        """
        job_id = job.id if isinstance(job, Job) else str(job)
        deadline = None if timeout is None else time.monotonic() + timeout
        if isinstance(job, Job) and progress is not None:
            progress(job)
        state = self._follow_events(job_id, progress, deadline) if events else None
        attempt = 0
        while state is None or not state.finished:
            if deadline is not None and time.monotonic() > deadline:
                raise TransportError(f"job {job_id}: not finished after {timeout} s")
            response = self._send(self._get(self._job_path(job_id)))
            state = Job.from_json(response.json(), job_id)
            if progress is not None:
                progress(state)
            if not state.finished:
                self._sleep(self._poll_delay(attempt, response))
                attempt += 1
        if not state.succeeded:
            if state.state == "failed":  # fetching a failed job's result frees it
                with contextlib.suppress(GabortexError):
                    self._send(self._get(self._job_path(job_id, "/result")), retry=False)
            raise _job_failure(state)
        return self.job_result(job_id, parse)

    def _follow_events(self, job_id: str, progress, deadline) -> Job | None:
        """The last state the event stream gave (None when it gave none or is missing)."""
        last = None
        try:
            for event in self.job_events(job_id):
                state = _event_job(event, job_id)
                if state is None:
                    continue
                last = state
                if progress is not None:
                    progress(state)
                if state.finished or (deadline is not None and time.monotonic() > deadline):
                    break
        except (ProblemError, httpx.HTTPError) as exc:
            if isinstance(exc, ProblemError) and not isinstance(exc, NotFoundError):
                if exc.status not in (405, 406, 501):
                    raise
            return last
        # the stream's last word is confirmed by the job's own state (one GET)
        return None if last is None or not last.finished else last


class AsyncClient(_Endpoints):
    """The asyncio twin of `Client`: the same methods, awaited::

    async with AsyncClient(url) as gt:
        values = await gt.points(pts, noise=Noise(frequency=3.0))
    """

    def __init__(
        self,
        base_url: str | None = None,
        *,
        transport: httpx.AsyncBaseTransport | None = None,
        **kwargs,
    ):
        super().__init__(base_url, **kwargs)
        self._http = httpx.AsyncClient(
            base_url=self.base_url,
            timeout=self.timeout,
            headers=self._headers,
            transport=transport,
        )
        self._sleep = asyncio.sleep

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _send(self, call: Call, retry: bool = True) -> httpx.Response:
        attempts = self.retry.attempts if retry else 1
        for attempt in range(attempts):
            last = attempt == attempts - 1
            try:
                response = await self._http.request(call.method, call.path, **call.request_kwargs())
            except httpx.ConnectError as exc:
                if last:
                    raise TransportError(f"cannot connect to {self.base_url}: {exc}") from exc
                await self._sleep(self.retry.delay(attempt, None))
                continue
            except httpx.TimeoutException as exc:
                raise TransportError(f"{call.method} {call.path} timed out: {exc}") from exc
            except httpx.HTTPError as exc:
                raise TransportError(f"{call.method} {call.path} failed: {exc}") from exc
            if response.status_code in self.retry.statuses and not last:
                await self._sleep(self.retry.delay(attempt, response))
                continue
            if response.status_code >= 400:
                raise error_from_response(response)
            return response
        raise AssertionError("unreachable")

    async def _run(
        self,
        call: Call,
        wait: bool = True,
        progress: Progress | None = None,
        timeout: float | None = None,
    ):
        for attempt in range(self.retry.attempts):
            response = await self._send(call)
            if response.status_code != 202 or not call.jobs:
                return call.parse(response)
            job = _job_from_accepted(response)
            if not wait:
                return job
            try:
                return await self.wait(job, progress=progress, timeout=timeout, parse=call.parse)
            except JobError as exc:
                if not _retry_job(exc, self.retry, attempt):
                    raise
                await self._sleep(self.retry.delay(attempt, None))
        raise AssertionError("unreachable")

    async def points(
        self,
        points,
        noise=None,
        *,
        mode: Mode = "solid",
        normals=None,
        footprint=None,
        transport: Transport = "auto",
        output: Output | None = None,
    ) -> np.ndarray:
        """As `Client.points`."""
        call = self._points_call(points, noise, mode, normals, footprint, transport, output)
        return await self._run(call)

    async def vertices(
        self,
        mesh,
        noise=None,
        *,
        mode="surface",
        footprint=None,
        output=None,
        format=None,
        mesh_format=None,
        up=None,
    ):
        """As `Client.vertices`."""
        return await self._run(
            self._vertices_call(mesh, noise, mode, footprint, output, format, mesh_format, up)
        )

    async def texture(
        self,
        noise=None,
        *,
        width=None,
        height=None,
        extent=None,
        tileable=None,
        format=None,
        bit_depth=None,
        output=None,
        strength=None,
    ) -> Content:
        """As `Client.texture`."""
        fields = dict(
            width=width,
            height=height,
            extent=extent,
            tileable=tileable,
            format=format,
            bit_depth=bit_depth,
            output=output,
            strength=strength,
        )
        return await self._run(self._texture_call(noise, fields))

    async def spectrum(
        self,
        noise=None,
        *,
        mode=None,
        size=None,
        max_frequency=None,
        format=None,
        dynamic_range=None,
    ) -> SpectrumResult:
        """As `Client.spectrum`."""
        fields = dict(
            mode=mode,
            size=size,
            max_frequency=max_frequency,
            format=format,
            dynamic_range=dynamic_range,
        )
        return await self._run(self._spectrum_call(noise, fields))

    async def render(
        self,
        mesh,
        noise=None,
        *,
        mode=None,
        camera=None,
        spp=None,
        colormap=None,
        light=None,
        background=None,
        format=None,
        quality=None,
        up=None,
        bump=None,
        as_job=None,
        wait=True,
        progress=None,
        timeout=None,
        mesh_format=None,
        **params,
    ):
        """As `Client.render`."""
        fields = _render_fields(mode, camera, spp, colormap, light, background, format, quality)
        fields.update(up=up, bump=bump)
        if as_job is not None:
            params["async"] = as_job
        call = self._render_call(mesh, noise, mesh_format, fields, params)
        return await self._run(call, wait=wait, progress=progress, timeout=timeout)

    async def bake(
        self,
        mesh,
        noise=None,
        *,
        mode=None,
        resolution=None,
        padding=None,
        format=None,
        bit_depth=None,
        up=None,
        normal_map=None,
        map=None,
        glb=False,
        as_job=None,
        wait=True,
        progress=None,
        timeout=None,
        mesh_format=None,
        **params,
    ):
        """As `Client.bake`."""
        fields = _bake_fields(mode, resolution, padding, format, bit_depth, up, normal_map, map)
        if as_job is not None:
            params["async"] = as_job
        call = self._bake_call(mesh, noise, mesh_format, glb, fields, params)
        return await self._run(call, wait=wait, progress=progress, timeout=timeout)

    async def info(self) -> dict:
        """As `Client.info`."""
        return await self._run(self._get("/v1/info"))

    async def health(self) -> dict:
        """As `Client.health`."""
        return await self._run(self._get("/healthz"))

    async def ready(self) -> bool:
        """As `Client.ready`."""
        try:
            await self._send(self._get("/readyz"), retry=False)
        except ProblemError as exc:
            if exc.status == 503:
                return False
            raise
        return True

    async def job(self, job: Job | str) -> Job:
        """As `Client.job`."""
        response = await self._send(self._get(self._job_path(job)))
        return Job.from_json(response.json(), job.id if isinstance(job, Job) else str(job))

    async def job_result(self, job: Job | str, parse=_wire.content_of):
        """As `Client.job_result`."""
        return await self._run(self._get(self._job_path(job, "/result"), parse))

    async def cancel_job(self, job: Job | str) -> Job | None:
        """As `Client.cancel_job`."""
        response = await self._send(Call("DELETE", self._job_path(job), _wire.json_of))
        if response.content and "json" in response.headers.get("content-type", ""):
            return Job.from_json(response.json(), job.id if isinstance(job, Job) else str(job))
        return None

    async def job_events(self, job: Job | str) -> AsyncIterator[JobEvent]:
        """As `Client.job_events`."""
        path = self._job_path(job, "/events")
        async with self._http.stream("GET", path, headers={"accept": "text/event-stream"}) as resp:
            if resp.status_code >= 400:
                await resp.aread()
                raise error_from_response(resp)
            decoder = _wire.SSEDecoder()
            async for line in resp.aiter_lines():
                out = decoder.feed(line)
                if out is not None:
                    yield JobEvent(out[0], _wire.decode_data(out[1]), out[2])

    async def wait(
        self,
        job: Job | str,
        *,
        progress: Progress | None = None,
        timeout: float | None = None,
        events: bool = True,
        parse=_wire.content_of,
    ):
        """As `Client.wait`."""
        job_id = job.id if isinstance(job, Job) else str(job)
        deadline = None if timeout is None else time.monotonic() + timeout
        if isinstance(job, Job) and progress is not None:
            progress(job)
        state = await self._follow_events(job_id, progress, deadline) if events else None
        attempt = 0
        while state is None or not state.finished:
            if deadline is not None and time.monotonic() > deadline:
                raise TransportError(f"job {job_id}: not finished after {timeout} s")
            response = await self._send(self._get(self._job_path(job_id)))
            state = Job.from_json(response.json(), job_id)
            if progress is not None:
                progress(state)
            if not state.finished:
                await self._sleep(self._poll_delay(attempt, response))
                attempt += 1
        if not state.succeeded:
            if state.state == "failed":
                with contextlib.suppress(GabortexError):
                    await self._send(self._get(self._job_path(job_id, "/result")), retry=False)
            raise _job_failure(state)
        return await self.job_result(job_id, parse)

    async def _follow_events(self, job_id: str, progress, deadline) -> Job | None:
        """As `Client._follow_events`."""
        last = None
        try:
            async for event in self.job_events(job_id):
                state = _event_job(event, job_id)
                if state is None:
                    continue
                last = state
                if progress is not None:
                    progress(state)
                if state.finished or (deadline is not None and time.monotonic() > deadline):
                    break
        except (ProblemError, httpx.HTTPError) as exc:
            if isinstance(exc, ProblemError) and not isinstance(exc, NotFoundError):
                if exc.status not in (405, 406, 501):
                    raise
            return last
        return None if last is None or not last.finished else last

"""The analytic power spectrum and variance of a parameter set."""

from __future__ import annotations

import time

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response

from service import openapi
from service.answers import encoding
from service.bodies import json_body
from service.deps import RuntimeDep
from service.edge.limits import check_count
from service.problems import Problem
from service.schemas import SpectrumRequest, SpectrumResponse
from service.work import evaluate, noise_build

router = APIRouter(prefix="/v1", tags=["spectrum"])


# grid points per call of the core's spectrum: its temporaries are (rows x quadrature)
SPECTRUM_CHUNK = 1024
SPECTRUM_PROBE = 16  # grid points timed first, for the estimate (~10 ms each at 8 octaves)


def spectrum_grid(
    req: SpectrumRequest, noise: noise_build.BuiltNoise, cancel=None, budget_s: float | None = None
):
    """(axis (size,), power (size, size) [row = xi_y, column = xi_x]) of the noise.

    Evaluated in chunks of grid points, so that memory stays bounded and a timed-out
    request stops early. The first SPECTRUM_PROBE points are timed: a grid whose estimate
    exceeds `budget_s` is refused (413 naming `size`) before the rest is evaluated.
    """
    fmax = req.max_frequency
    if fmax is None:
        top = req.noise.frequency * req.noise.lacunarity ** (req.noise.octaves - 1)
        norm = 1.0 if noise.transform is None else float(np.linalg.norm(noise.transform[0], 2))
        fmax = 2.0 * top * norm
    axis = np.linspace(-fmax, fmax, req.size)
    xx, yy = np.meshgrid(axis, axis)
    cols = [xx.ravel(), yy.ravel()]
    if req.mode == "solid":
        cols.append(np.zeros(xx.size))
    xi = np.column_stack(cols)
    power = np.empty(len(xi))
    probe = min(len(xi), SPECTRUM_PROBE)
    t0 = time.perf_counter()
    power[:probe] = noise.power_spectrum(xi[:probe])
    estimate = (time.perf_counter() - t0) * len(xi) / probe
    if budget_s is not None and estimate > budget_s:
        raise Problem(
            413,
            f"size: a {req.size} x {req.size} grid would take about {estimate:.3g} s, more "
            f"than this server's budget of {budget_s:g} s; ask for a smaller grid or fewer "
            "octaves",
            field="size",
            kind="too-costly",
        )
    for start in range(probe, len(xi), SPECTRUM_CHUNK):
        if cancel is not None and cancel.is_set():
            raise evaluate.Cancelled()
        power[start : start + SPECTRUM_CHUNK] = noise.power_spectrum(
            xi[start : start + SPECTRUM_CHUNK]
        )
    return axis, power.reshape(req.size, req.size)


@router.post(
    "/spectrum",
    operation_id="analyse_spectrum",
    summary="Analytic power spectrum and variance",
    description=(
        "S(xi) on a size x size grid over [-max_frequency, max_frequency]^2 (xi_z = 0 in "
        "solid mode), summed over octaves (octave k: gain^(2k) S_k(xi), S_k the spectrum "
        "of the octave at frequency F0 L^k) and mapped to object space by the transform. "
        "JSON gives the grid and the analytic variance; PNG (16-bit grey) maps "
        "log10(S / max S) from [-dynamic_range, 0] to [0, 1], row 0 at "
        "xi_y = -max_frequency, and carries the variance in the X-Gabortex-Variance header."
    ),
    response_model=SpectrumResponse,
    responses={200: {"content": {"image/png": {"schema": {"type": "string"}}}}},
    openapi_extra=openapi.json_body(SpectrumRequest),
)
async def analyse_spectrum(request: Request, st: RuntimeDep) -> Response:
    """The analytic power spectrum on a frequency grid (JSON or PNG) and the variance."""
    data = await json_body.read_json(request)
    json_body.check_format(data, ("json", "png"))
    req = json_body.validate(SpectrumRequest, data)
    check_count(req.size, st.settings.max_spectrum_size, "size", "grid points per side")
    dim = 2 if req.mode == "planar" else 3
    noise = noise_build.build(
        req.noise, dim, max_octaves=st.settings.max_octaves, max_impulses=st.settings.max_impulses
    )
    if not noise.has_spectrum():
        raise Problem(
            422, f"type: {req.noise.type} noise has no analytic spectrum", field="noise.type"
        )

    def work(cancel):
        axis, power = spectrum_grid(req, noise, cancel, st.settings.budget_s())
        variance = noise.variance(req.mode)
        truncated = noise.variance(req.mode, truncated=True)
        if req.format == "png":
            return encoding.spectrum_png(power, req.dynamic_range), variance
        # every noise with an analytic spectrum has its second moment, the gradient's
        gradient = float(noise.gradient_variance(req.mode))
        return (axis, power, variance, truncated, gradient), variance

    result, variance = await st.scheduler.submit(work)
    if req.format == "png":
        return Response(
            result, media_type="image/png", headers={"X-Gabortex-Variance": repr(variance)}
        )
    axis, power, variance, truncated, gradient = result
    return JSONResponse(
        {
            "frequencies": axis.tolist(),
            "power": power.tolist(),
            "variance": variance,
            "variance_truncated": truncated,
            "gradient_variance": gradient,
        }
    )

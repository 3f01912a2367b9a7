"""Liveness, readiness, Prometheus metrics and service information."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from .. import __version__, evaluate, formats
from ..problems import problem_response
from ..schemas import BAKE_FORMATS, RENDER_FORMATS
from ._common import state

router = APIRouter(tags=["health"])


@router.get("/healthz", operation_id="get_health")
async def get_health() -> dict:
    """Alive: the process answers (kernels may still be loading)."""
    return {"status": "ok"}


@router.get(
    "/readyz",
    operation_id="get_ready",
    responses={503: {"description": "Kernels still loading (problem+json)."}},
)
async def get_ready(request: Request) -> Response:
    """Ready: kernels compiled, loaded and warm (503 until then)."""
    sched = state(request).scheduler
    if sched.ready.is_set():
        return JSONResponse({"status": "ready", "device": state(request).device})
    detail = f"kernels failed to load: {sched.failed}" if sched.failed else "kernels loading"
    return problem_response(
        503, detail, request.url.path, "not-ready", headers={"Retry-After": "5"}
    )


@router.get("/metrics", operation_id="get_metrics", response_class=Response)
async def get_metrics(request: Request) -> Response:
    """Prometheus metrics: requests, latencies, samples evaluated, queue depth, device."""
    registry = state(request).metrics.registry
    return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)


@router.get("/v1/info", operation_id="get_info", tags=["info"])
async def get_info(request: Request) -> dict:
    """Version, device in use, limits and the noise types this server evaluates."""
    st = state(request)
    return {
        "version": __version__,
        "devices": [st.device],
        "ready": st.scheduler.ready.is_set(),
        "limits": {**st.settings.limits(), "chunk_points": st.chunk},
        "noise_types": evaluate.available_types(),
        "modes": ["planar", "solid", "surface"],
        "mesh_formats": list(formats.MESH_FORMATS),
        "image_formats": ["png", "exr", "tiff"],
        "render_formats": list(RENDER_FORMATS),
        "render_modes": ["surface", "solid", "uv"],
        "bake_formats": list(BAKE_FORMATS),
    }

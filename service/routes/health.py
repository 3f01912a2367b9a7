"""Liveness, readiness, Prometheus metrics and service information."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service import __version__, schemas
from service.bodies import meshes
from service.deps import RuntimeDep
from service.problems import problem_response
from service.work import noise_build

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
async def get_ready(request: Request, st: RuntimeDep) -> Response:
    """Ready: kernels compiled, loaded and warm (503 until then)."""
    sched = st.scheduler
    if sched.ready.is_set():
        return JSONResponse({"status": "ready", "device": st.device})
    detail = f"kernels failed to load: {sched.failed}" if sched.failed else "kernels loading"
    return problem_response(
        503, detail, request.url.path, "not-ready", headers={"Retry-After": "5"}
    )


@router.get("/metrics", operation_id="get_metrics", response_class=Response)
async def get_metrics(st: RuntimeDep) -> Response:
    """Prometheus metrics: requests, latencies, samples evaluated, queue depth, device."""
    return Response(generate_latest(st.metrics.registry), media_type=CONTENT_TYPE_LATEST)


@router.get("/v1/info", operation_id="get_info", tags=["info"])
async def get_info(st: RuntimeDep) -> dict:
    """Version, device, auth mode (keys or open), limits, the noise types and their outputs."""
    return {
        "version": __version__,
        "devices": [st.device],
        "ready": st.scheduler.ready.is_set(),
        "auth": st.auth_mode,
        "limits": {
            **st.settings.limits(),
            "chunk_points": st.chunk,
            # the render thresholds on this device (bakes: `async_faces` unset is 1000000)
            "async_samples": st.settings.async_samples_for(st.device),
            "async_faces": st.settings.async_faces_for(st.device),
            "key_queue_slots": st.settings.key_slots_for(),
            "key_jobs": st.settings.key_jobs_for(),
        },
        "noise_types": noise_build.available_types(),
        "modes": sorted(schemas.MODES),
        # {type: {mode: outputs}}; /v1/texture adds `normal` where planar has a gradient
        "outputs": noise_build.outputs_by_type(),
        "texture_outputs": {
            kind: [*modes["planar"], *(["normal"] if "gradient" in modes["planar"] else [])]
            for kind, modes in noise_build.outputs_by_type().items()
        },
        "mesh_formats": list(meshes.MESH_FORMATS),
        "image_formats": list(schemas.IMAGE_FORMATS),
        "render_formats": list(schemas.RENDER_FORMATS),
        "render_modes": list(schemas.RENDER_MODES),
        "bake_formats": list(schemas.BAKE_FORMATS),
    }

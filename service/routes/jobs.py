"""Jobs: status, result, progress events and cancellation of long renders and bakes.

`POST /v1/render` and `POST /v1/bake` answer 202 with a `JobStatus` and a `Location` when
the request is above the server's size threshold or says `"async": true`; the routes here
follow the job until its result is fetched.
"""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from starlette.background import BackgroundTask

from .. import encoding, openapi
from ..auth import principal_of
from ..deps import state
from ..jobs import timings_header
from ..problems import Problem, problem_response
from ..schemas import JobStatus

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

_STATUS = {
    200: {
        "description": "The job.",
        "content": {"application/json": {"schema": openapi.schema_ref(JobStatus)}},
    },
    404: {"description": "No such job (fetched, expired, cancelled or never created)."},
}


@router.get("/{job_id}", operation_id="get_job", summary="Job status", responses=_STATUS)
async def get_job(request: Request, job_id: str) -> JSONResponse:
    """A job's state, progress (tiles done / total), timings and, once done, its result URL."""
    job = await state(request).jobs.get(job_id, principal_of(request))
    return JSONResponse(job.status())


@router.get(
    "/{job_id}/result",
    operation_id="get_job_result",
    summary="Job result",
    responses={
        200: {
            "description": "The image or GLB; fetching it removes the job.",
            "content": openapi.binary(
                dict.fromkeys([*encoding.RENDER_TYPES.values(), *encoding.BAKE_TYPES.values()])
            ),
        },
        404: {"description": "No such job."},
        409: {"description": "Not finished yet (problem+json)."},
        410: {"description": "The result expired."},
    },
)
async def get_job_result(request: Request, job_id: str) -> Response:
    """The finished job's result (removing the job); a failed job answers its own error."""
    jobs = state(request).jobs
    job = await jobs.get(job_id, principal_of(request), fetched=True)
    if job.state == "expired":
        raise Problem(410, f"id: the result of job {job_id} expired", field="id", kind="expired")
    if job.state == "failed":
        await jobs.remove(job)
        err = job.error or {}
        return problem_response(
            err.get("status", 500),
            err.get("detail", "job failed"),
            request.url.path,
            err.get("type", "").rsplit("/", 1)[-1] or "error",
            err.get("errors"),
        )
    if job.state != "done":
        raise Problem(
            409,
            f"id: job {job_id} is {job.state} ({job.done}/{job.total} tiles); retry when done",
            field="id",
            kind="not-finished",
            headers={"Retry-After": "1"},
        )
    out = await jobs.take_result(job)
    if out is None:  # another request fetched it first
        raise Problem(404, f"id: job {job_id}'s result was already fetched", field="id")
    # the job is forgotten once the answer is sent: a fetch cut short before (a replica that
    # died while answering) can be repeated with a shared store
    return Response(
        out.body,
        media_type=out.media_type,
        headers={**out.headers, **timings_header(out.timings)},
        background=BackgroundTask(jobs.remove, job),
    )


@router.get(
    "/{job_id}/events",
    operation_id="stream_job_events",
    summary="Job progress as server-sent events",
    responses={
        200: {
            "description": "text/event-stream: `event: progress` with JobStatus JSON on each "
            "change, then one `event: done` with the final JobStatus; the stream then ends.",
            "content": {"text/event-stream": {"schema": {"type": "string"}}},
        },
        404: {"description": "No such job."},
    },
)
async def stream_job_events(request: Request, job_id: str) -> StreamingResponse:
    """Progress events of a job until it ends (`progress` ..., then `done`)."""
    jobs = state(request).jobs
    job = await jobs.get(job_id, principal_of(request))
    return StreamingResponse(
        jobs.events(job),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


@router.delete("/{job_id}", operation_id="cancel_job", summary="Cancel a job", responses=_STATUS)
async def cancel_job(request: Request, job_id: str) -> JSONResponse:
    """Cancel a job (its work stops at the next tile) or discard a result; removes the job."""
    jobs = state(request).jobs
    job = await jobs.get(job_id, principal_of(request))
    job = await jobs.cancel(job)
    return JSONResponse(job.status())

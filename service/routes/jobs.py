"""Jobs: status, result, progress events and cancellation of long renders and bakes.

`POST /v1/render` and `POST /v1/bake` answer 202 with a `JobStatus` and a `Location` when
the request is above the server's size threshold or says `"async": true`; the routes here
follow the job until its result is fetched. One key holds at most `key_event_streams`
event streams open at once (429 beyond; counted in Redis with the Redis store): a stream
is held for as long as its job runs, so without a bound one key could hold every
connection, and with the Redis store every stream costs Redis reads.
"""

from __future__ import annotations

import math

from fastapi import APIRouter, Request
from fastapi.responses import Response, StreamingResponse
from starlette.background import BackgroundTask

from service import openapi
from service.answers import encoding
from service.deps import JobsDep, OwnerDep
from service.edge.auth import OPEN
from service.jobs.runner import timings_header
from service.problems import Problem, problem_response
from service.schemas import JobStatus

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

_STATUS = {
    200: {
        "description": "The job.",
        "content": {"application/json": {"schema": openapi.schema_ref(JobStatus)}},
    },
    404: {"description": "No such job (fetched, expired, cancelled or never created)."},
}
_ANSWERS_STATUS = {"response_model": JobStatus, "responses": _STATUS}


@router.get("/{job_id}", operation_id="get_job", summary="Job status", **_ANSWERS_STATUS)
async def get_job(job_id: str, jobs: JobsDep, owner: OwnerDep) -> JobStatus:
    """A job's state, progress (tiles done / total), timings and, once done, its result URL."""
    job = await jobs.get(job_id, owner)
    return job.answer()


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
async def get_job_result(request: Request, job_id: str, jobs: JobsDep, owner: OwnerDep) -> Response:
    """The finished job's result (removing the job); a failed job answers its own error."""
    job = await jobs.get(job_id, owner, fetched=True)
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
        detail = f"id: job {job_id} is {job.state} ({job.done}/{job.total} tiles); retry when done"
        raise Problem(409, detail, field="id", kind="not-finished", headers={"Retry-After": "1"})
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
async def stream_job_events(
    request: Request, job_id: str, jobs: JobsDep, owner: OwnerDep
) -> StreamingResponse:
    """Progress events of a job until it ends (`progress` ..., then `done`)."""
    job = await jobs.get(job_id, owner)
    limits, settings = request.app.state.key_limits, request.app.state.settings
    cap = settings.key_event_streams if owner != OPEN else settings.max_connections
    hold = await limits.acquire(owner, "streams", cap)
    if hold is None:
        raise Problem(
            429,
            f"this key holds {cap} job event streams open, as many as one key may; close "
            f"one, or poll GET /v1/jobs/{job_id}",
            kind="rate-limited",
            # a stream ends with its job: about a job's time on the lane
            headers={"Retry-After": str(math.ceil(request.app.state.scheduler.lane.wait_s(1)))},
        )
    return _HeldStream(
        jobs.events(job),
        release=lambda: limits.release(hold),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


class _HeldStream(StreamingResponse):
    """A stream that lets go of its key's hold when it ends, however (done, the client
    gone, the server stopping)."""

    def __init__(self, content, release, **kwargs):
        super().__init__(content, **kwargs)
        self._release = release

    async def __call__(self, scope, receive, send):
        try:
            await super().__call__(scope, receive, send)
        finally:
            await self._release()


@router.delete("/{job_id}", operation_id="cancel_job", summary="Cancel a job", **_ANSWERS_STATUS)
async def cancel_job(job_id: str, jobs: JobsDep, owner: OwnerDep) -> JobStatus:
    """Cancel a job (its work stops at the next tile) or discard a result; removes the job."""
    job = await jobs.cancel(await jobs.get(job_id, owner))
    return job.answer()

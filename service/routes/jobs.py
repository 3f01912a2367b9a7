"""Jobs: status, result, progress events and cancellation of long renders and bakes.

`POST /v1/render` and `POST /v1/bake` answer 202 with a `JobStatus` and a `Location` when
the request is above the server's size threshold or says `"async": true`; the routes here
follow the job until its result is fetched.
"""

from __future__ import annotations

import json
import time

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse

from ..evaluate import Cancelled
from ..jobs import Outcome, Work, event_stream
from ..problems import Problem, problem_response
from ..schemas import JobStatus
from ._common import schema_ref, state

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

TIMINGS_HEADER = "X-Gabortex-Timings"


def timings_header(timings: dict) -> dict[str, str]:
    """Server-side seconds per stage as one JSON header (`{"ray_cast": 0.0123, ...}`)."""
    return {TIMINGS_HEADER: json.dumps({k: round(float(v), 6) for k, v in timings.items()})}


async def run_or_start(
    request: Request, kind: str, work: Work, as_job: bool, timings: dict, tiles: int = 1
):
    """Run `work` now and answer its result, or start it as a job and answer 202.

    timings : stages already measured by the route (mesh decoding), merged into the
    outcome's; tiles : the progress steps the work will report.
    """
    st = state(request)
    if as_job:
        job = st.jobs.start(kind, st.scheduler, _with_timings(work, timings), tiles)
        return JSONResponse(
            job.status(), status_code=202, headers={"Location": f"/v1/jobs/{job.id}"}
        )
    start = time.perf_counter()

    def call(cancel):
        def progress(done: int, total: int) -> None:
            if cancel.is_set():
                raise Cancelled()

        return work(cancel.is_set, progress)

    outcome = await st.scheduler.submit(call)
    all_timings = {**timings, **outcome.timings, "request": time.perf_counter() - start}
    headers = {**outcome.headers, **timings_header(all_timings)}
    return Response(outcome.body, media_type=outcome.media_type, headers=headers)


def _with_timings(work: Work, timings: dict) -> Work:
    def wrapped(should_stop, progress) -> Outcome:
        outcome = work(should_stop, progress)
        outcome.timings = {**timings, **outcome.timings}
        return outcome

    return wrapped


_STATUS = {
    200: {
        "description": "The job.",
        "content": {"application/json": {"schema": schema_ref(JobStatus)}},
    },
    404: {"description": "No such job (fetched, expired, cancelled or never created)."},
}


@router.get("/{job_id}", operation_id="get_job", summary="Job status", responses=_STATUS)
async def get_job(request: Request, job_id: str) -> JSONResponse:
    """A job's state, progress (tiles done / total), timings and, once done, its result URL."""
    return JSONResponse(state(request).jobs.get(job_id).status())


@router.get(
    "/{job_id}/result",
    operation_id="get_job_result",
    summary="Job result",
    responses={
        200: {
            "description": "The image or GLB; fetching it removes the job.",
            "content": {
                t: {"schema": {"type": "string", "format": "binary"}}
                for t in (
                    "image/png",
                    "image/jpeg",
                    "image/x-exr",
                    "image/tiff",
                    "model/gltf-binary",
                )
            },
        },
        404: {"description": "No such job."},
        409: {"description": "Not finished yet (problem+json)."},
        410: {"description": "The result expired."},
    },
)
async def get_job_result(request: Request, job_id: str) -> Response:
    """The finished job's result (removing the job); a failed job answers its own error."""
    jobs = state(request).jobs
    job = jobs.get(job_id)
    if job.state == "expired":
        raise Problem(410, f"id: the result of job {job_id} expired", field="id", kind="expired")
    if job.state == "failed":
        jobs.remove(job)
        err = job.error or {}
        return problem_response(
            err.get("status", 500),
            err.get("detail", "job failed"),
            request.url.path,
            err.get("type", "").rsplit("/", 1)[-1] or "error",
            err.get("errors"),
        )
    if job.state != "done" or job.outcome is None:
        raise Problem(
            409,
            f"id: job {job_id} is {job.state} ({job.done}/{job.total} tiles); retry when done",
            field="id",
            kind="not-finished",
            headers={"Retry-After": "1"},
        )
    jobs.remove(job)
    out = job.outcome
    headers = {**out.headers, **timings_header(out.timings)}
    return Response(out.body, media_type=out.media_type, headers=headers)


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
    job = state(request).jobs.get(job_id)
    return StreamingResponse(
        event_stream(job),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


@router.delete("/{job_id}", operation_id="cancel_job", summary="Cancel a job", responses=_STATUS)
async def cancel_job(request: Request, job_id: str) -> JSONResponse:
    """Cancel a job (its work stops at the next tile) or discard a result; removes the job."""
    jobs = state(request).jobs
    job = jobs.get(job_id)
    jobs.cancel(job)
    return JSONResponse(job.status())

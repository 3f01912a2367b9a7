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
import re

from fastapi import APIRouter, Request
from fastapi.responses import Response, StreamingResponse
from starlette.background import BackgroundTask

from service import openapi
from service.answers import encoding
from service.deps import JobsDep, OwnerDep
from service.edge.auth import OPEN
from service.edge.head import is_head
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
            "description": "The image or GLB; fetching it whole removes the job.",
            "content": openapi.binary(
                dict.fromkeys([*encoding.RENDER_TYPES.values(), *encoding.BAKE_TYPES.values()])
            ),
        },
        206: {
            "description": "One byte range of the result (`Range: bytes=first-last`, "
            "`first-` or `-suffix`); the job stays until the result is fetched whole.",
            "content": openapi.binary(
                dict.fromkeys([*encoding.RENDER_TYPES.values(), *encoding.BAKE_TYPES.values()])
            ),
            "headers": {"Content-Range": {"schema": {"type": "string"}}},
        },
        404: {"description": "No such job."},
        409: {"description": "Not finished yet (problem+json)."},
        410: {"description": "The result expired."},
    },
)
async def get_job_result(request: Request, job_id: str, jobs: JobsDep, owner: OwnerDep) -> Response:
    """The finished job's result (removing the job); a failed job answers its own error.

    A `Range: bytes=...` read (one range) answers 206 with that part and leaves the job
    in place, as does a HEAD: the job goes once its result was fetched whole (a GET
    without Range), deleted, or expired."""
    head = is_head(request)
    job = await jobs.get(job_id, owner, fetched=True)
    if job.state == "expired":
        raise Problem(410, f"id: the result of job {job_id} expired", field="id", kind="expired")
    if job.state == "failed":
        if not head:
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
    wanted = request.headers.get("range")
    if request.headers.get("if-range") is not None:
        wanted = None  # no validator to compare with: the whole result (RFC 9110 13.1.5)
    partial = head or (wanted is not None and byte_range(wanted, None) is not None)
    out = await (jobs.peek_result(job) if partial else jobs.take_result(job))
    if out is None:  # another request fetched it first
        raise Problem(404, f"id: job {job_id}'s result was already fetched", field="id")
    headers = {**out.headers, **timings_header(out.timings), "Accept-Ranges": "bytes"}
    size = len(out.body)
    span = byte_range(wanted, size) if wanted is not None else None
    if span == "unsatisfiable":
        raise Problem(
            416,
            f"range: {wanted[:100]!r} lies outside the result's {size} bytes",
            field="range",
            kind="range-not-satisfiable",
            headers={"Content-Range": f"bytes */{size}"},
        )
    if span is not None:
        first, last = span
        headers["Content-Range"] = f"bytes {first}-{last}/{size}"
        body = out.body[first : last + 1]
        return Response(body, status_code=206, media_type=out.media_type, headers=headers)
    if head:
        return Response(out.body, media_type=out.media_type, headers=headers)
    # the job is forgotten once the answer is sent: a fetch cut short before (a replica that
    # died while answering) can be repeated with a shared store
    return Response(
        out.body,
        media_type=out.media_type,
        headers=headers,
        background=BackgroundTask(jobs.remove, job),
    )


_RANGE = re.compile(r"^\s*bytes\s*=\s*(\d*)\s*-\s*(\d*)\s*$", re.IGNORECASE)


def byte_range(value: str, size: int | None):
    """The one byte range of a `Range` header over `size` bytes: (first, last) inclusive,
    "unsatisfiable", or None where the header is to be ignored (not `bytes=a-b`, `a-` or
    `-n`, or several ranges: the whole result is sent). size None: only whether the
    header is one to honour ((0, 0) or None)."""
    match = _RANGE.match(value)
    if match is None or (not match[1] and not match[2]):
        return None
    if match[1] and match[2] and int(match[2]) < int(match[1]):
        return None  # not a valid range: ignored (RFC 9110 14.1.1)
    if size is None:
        return (0, 0)
    if not match[1]:  # the last n bytes
        n = int(match[2])
        return "unsatisfiable" if n == 0 or size == 0 else (max(0, size - n), size - 1)
    first = int(match[1])
    if first >= size:
        return "unsatisfiable"
    last = min(int(match[2]), size - 1) if match[2] else size - 1
    return first, last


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
) -> Response:
    """Progress events of a job until it ends (`progress` ..., then `done`)."""
    job = await jobs.get(job_id, owner)
    if is_head(request):  # the headers of the stream, none of its events (no key's hold)
        return Response(
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )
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

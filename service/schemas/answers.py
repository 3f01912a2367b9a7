"""What the service answers beside the result: a job's status and a problem."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field


class JobStatus(BaseModel):
    """A job: `state` queued, running, done, failed, cancelled or expired; `progress`
    tiles done / total; `result` the URL of the result once done (fetching it removes the
    job); `error` the problem+json body of a failed job; `timings` seconds per stage."""

    id: str
    kind: Literal["render", "bake"]
    state: Literal["queued", "running", "done", "failed", "cancelled", "expired"]
    progress: dict = Field(description='{"done": tiles done, "total": tiles}')
    created: float = Field(description="Unix time the job was created.")
    expires: float | None = Field(None, description="Unix time the result is dropped.")
    media_type: str | None = None
    result: str | None = None
    error: dict | None = None
    timings: dict | None = None


class ProblemError(BaseModel):
    """One offending input: its dotted path (`noise.frequency`, `points`) and why."""

    field: str | None
    message: str


class Problem(BaseModel):
    """An RFC 9457 problem details body (`application/problem+json`): every error."""

    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None
    errors: list[ProblemError] | None = None

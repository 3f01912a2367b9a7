"""One exception tree for everything that can go wrong talking to a gabortex service.

The service answers every error as RFC 9457 problem+json (`type`, `title`, `status`,
`detail`, `errors[].field`); the client raises it as a `GabortexError` carrying those
details, so that a caller can point at its own input (`err.field == "noise.frequency"`)::

    GabortexError                   .status .title .detail .field .type .errors .response
    ├── ProblemError                the service answered with an error status
    │   ├── ClientError             4xx: the request was wrong (CLI exit code 3)
    │   │   ├── AuthenticationError     401: no API key, or not one the service knows
    │   │   ├── NotFoundError           404 (e.g. an expired or unknown job)
    │   │   ├── PayloadTooLargeError    413
    │   │   ├── UnsupportedMediaError   415
    │   │   ├── InvalidInputError       422
    │   │   └── RateLimitedError        429, after the retries ran out
    │   └── ServerError             5xx: the service failed (CLI exit code 4)
    │       └── UnavailableError        503, after the retries ran out
    ├── JobError                    a job ended failed or cancelled (CLI exit code 4)
    └── TransportError              no answer: connection refused, timeout (CLI exit code 4)
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import httpx

__all__ = [
    "GabortexError",
    "ProblemError",
    "ClientError",
    "AuthenticationError",
    "NotFoundError",
    "PayloadTooLargeError",
    "UnsupportedMediaError",
    "InvalidInputError",
    "RateLimitedError",
    "ServerError",
    "UnavailableError",
    "JobError",
    "TransportError",
]


class GabortexError(Exception):
    """Base of every client error; `status` is None when no HTTP answer came back."""

    def __init__(
        self,
        detail: str,
        *,
        status: int | None = None,
        title: str | None = None,
        field: str | None = None,
        type: str | None = None,
        errors: list[dict[str, Any]] | None = None,
        response: Any = None,
    ):
        super().__init__(detail)
        self.status = status
        self.title = title
        self.detail = detail
        self.field = field
        self.type = type
        self.errors = list(errors or [])
        self.response = response

    def __str__(self) -> str:
        head = f"{self.status} {self.title}" if self.status else (self.title or "error")
        return f"{head}: {self.detail}"

    def to_dict(self) -> dict[str, Any]:
        """The problem details as a plain dict (the CLI's `--json` error output)."""
        return {
            "type": self.type,
            "title": self.title,
            "status": self.status,
            "detail": self.detail,
            "field": self.field,
            "errors": self.errors,
        }


class ProblemError(GabortexError):
    """The service answered with an error status (problem+json, or a bare error body)."""


class ClientError(ProblemError):
    """4xx: the request was refused; fix the input named by `field`."""


class AuthenticationError(ClientError):
    """401: the service needs an API key (`api_key=`, `$GABORTEX_API_KEY`, `--api-key`)."""


class NotFoundError(ClientError):
    """404: no such route or job (jobs expire once fetched or timed out)."""


class PayloadTooLargeError(ClientError):
    """413: a body, point count, mesh or image above the service's limits (`info()`)."""


class UnsupportedMediaError(ClientError):
    """415: an unknown mesh or image format, or a wrong content type."""


class InvalidInputError(ClientError):
    """422: a parameter out of range or malformed; `field` names it."""


class RateLimitedError(ClientError):
    """429: the service's queue stayed full through every retry."""


class ServerError(ProblemError):
    """5xx: the service failed on a valid request."""


class UnavailableError(ServerError):
    """503: not ready (kernels loading) or timed out, through every retry."""


class JobError(GabortexError):
    """A job ended in `failed` or `cancelled` instead of producing a result."""

    def __init__(self, detail: str, *, job: Any = None, **kwargs: Any) -> None:
        super().__init__(detail, **kwargs)
        self.job = job


class TransportError(GabortexError):
    """No HTTP answer: the connection failed or timed out (after any retries)."""

    def __init__(self, detail: str, **kwargs: Any) -> None:
        kwargs.setdefault("title", "Transport error")
        super().__init__(detail, **kwargs)


_BY_STATUS: dict[int, type[ProblemError]] = {
    401: AuthenticationError,
    404: NotFoundError,
    413: PayloadTooLargeError,
    415: UnsupportedMediaError,
    422: InvalidInputError,
    429: RateLimitedError,
    503: UnavailableError,
}


def problem_fields(body: Mapping[str, Any]) -> dict[str, Any]:
    """Keyword arguments for an exception from a problem+json body (field: first named)."""
    listed = body.get("errors")
    errors: list[Any] = listed if isinstance(listed, list) else []
    field = next((e.get("field") for e in errors if isinstance(e, dict) and e.get("field")), None)
    return {
        "title": body.get("title"),
        "type": body.get("type"),
        "errors": errors,
        "field": field,
    }


def error_from_response(response: httpx.Response) -> ProblemError:
    """The exception for an httpx response with an error status (read body)."""
    status = response.status_code
    body: dict[str, Any] = {}
    try:
        parsed = json.loads(response.content or b"null")
        if isinstance(parsed, dict):
            body = parsed
    except ValueError:
        pass
    detail = body.get("detail") or (response.text[:500] if response.content else "")
    detail = detail or response.reason_phrase or f"HTTP {status}"
    kwargs = problem_fields(body)
    kwargs["title"] = kwargs["title"] or response.reason_phrase or f"HTTP {status}"
    cls = _BY_STATUS.get(status) or (ServerError if status >= 500 else ClientError)
    return cls(str(detail), status=status, response=response, **kwargs)

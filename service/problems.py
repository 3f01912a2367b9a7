"""RFC 9457 problem details: every error leaves the service as `application/problem+json`.

A body names the offending field in `errors[].field` (dotted: `noise.frequency`,
`points`), so that a client can point at its own input. Errors are told apart by type:
a `Problem` is answered as it says, an `ArgumentError` (the kernels' argument checks, the
mesh readers, the service's own checks) is a 422 naming its field, and anything else is a
bug: a logged 500.
"""

from __future__ import annotations

import inspect
import json
import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

import warp_kernels
from warp_kernels.args import ArgumentError

PROBLEM_JSON = "application/problem+json"
PROBLEM_BASE = "https://gabortex.invalid/problems/"
log = logging.getLogger("service")

_TITLES = {
    400: "Bad request",
    403: "Forbidden",
    404: "Not found",
    405: "Method not allowed",
    406: "Not acceptable",
    408: "Request timeout",
    409: "Conflict",
    410: "Gone",
    413: "Content too large",
    415: "Unsupported media type",
    416: "Range not satisfiable",
    422: "Invalid input",
    429: "Too many requests",
    500: "Internal error",
    503: "Service unavailable",
}


class Problem(Exception):
    """An error that becomes one problem+json response."""

    def __init__(
        self,
        status: int,
        detail: str,
        field: str | None = None,
        kind: str | None = None,
        headers: dict[str, str] | None = None,
    ):
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.field = field
        self.kind = kind or {
            413: "too-large",
            415: "unsupported-media-type",
            422: "invalid-input",
            429: "queue-full",
            503: "unavailable",
        }.get(status, "error")
        self.headers = headers or {}


def problem_response(
    status: int,
    detail: str,
    instance: str,
    kind: str = "error",
    errors: list[dict] | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    body = {
        "type": PROBLEM_BASE + kind,
        "title": _TITLES.get(status, "Error"),
        "status": status,
        "detail": detail,
        "instance": instance,
    }
    if errors:
        body["errors"] = errors
    return JSONResponse(body, status_code=status, headers=headers, media_type=PROBLEM_JSON)


def problem_body(problem: Problem, instance: str) -> dict:
    """The problem+json body of `problem` (what a failed job keeps for its result)."""
    body = {
        "type": PROBLEM_BASE + problem.kind,
        "title": _TITLES.get(problem.status, "Error"),
        "status": problem.status,
        "detail": problem.detail,
        "instance": instance,
    }
    if problem.field:
        body["errors"] = [{"field": problem.field, "message": problem.detail}]
    return body


async def send_problem(scope, send, problem: Problem) -> None:
    """Answer `problem` straight from ASGI middleware (outside the app's exception
    handlers): the same problem+json body and headers they would write."""
    data = json.dumps(problem_body(problem, scope.get("path", ""))).encode()
    headers = [
        (b"content-type", PROBLEM_JSON.encode()),
        (b"content-length", str(len(data)).encode()),
        *((k.lower().encode(), v.encode()) for k, v in (problem.headers or {}).items()),
    ]
    await send({"type": "http.response.start", "status": problem.status, "headers": headers})
    await send({"type": "http.response.body", "body": data})


# the noise constructors' argument names, as the core's argument errors name them
NOISE_FIELDS = {
    *inspect.signature(warp_kernels.GaborNoise).parameters,
    *inspect.signature(warp_kernels.WaveletNoise).parameters,
}


def error_problem(exc: Exception, instance: str) -> dict:
    """The problem+json body of any failure of work run away from its request (a job):
    a Problem as it says, an argument error as a 422, anything else a 500 (logged)."""
    if isinstance(exc, Problem):
        return problem_body(exc, instance)
    if isinstance(exc, ArgumentError):
        return problem_body(argument_problem(exc), instance)
    log.error("%s failed", instance, exc_info=exc)
    return problem_body(Problem(500, "internal error", kind="internal"), instance)


def argument_problem(exc: ArgumentError) -> Problem:
    """The 422 of an argument error; noise arguments are reported under `noise.`."""
    field = exc.field
    if field in NOISE_FIELDS:
        field = "noise." + field
    return Problem(422, str(exc), field=field)


def _is_tag(part) -> bool:
    return isinstance(part, str) and any(c in part for c in "[]-")


def validation_errors(errors) -> list[dict]:
    """pydantic's error list as [{field, message}], skipping FastAPI's 'body' root."""
    out = []
    for err in errors:
        # drop FastAPI's 'body' root and pydantic's union branch tags ('list[float]')
        loc = [str(p) for p in err.get("loc", ()) if p != "body" and not _is_tag(p)]
        message = err.get("msg", "invalid")
        # a model-level check says which field it means by raising an ArgumentError
        raised = (err.get("ctx") or {}).get("error")
        if isinstance(raised, ArgumentError) and raised.field:
            loc.append(raised.field)
            message = raised.detail  # the detail names the field once
        out.append({"field": ".".join(loc) or None, "message": message})
    return out


_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def _allowed_methods(request: Request) -> list[str]:
    """The methods some route answers on the request's path (each tried through the
    router's own matching, included routers too)."""
    from starlette.routing import Match

    allowed = []
    for method in _METHODS:
        scope = {**request.scope, "method": method}
        if any(route.matches(scope)[0] == Match.FULL for route in request.app.router.routes):
            allowed.append(method)
    if "GET" in allowed and "HEAD" not in allowed:
        allowed.insert(allowed.index("GET") + 1, "HEAD")  # edge.head.HeadAsGet answers it
    return allowed


def install(app: FastAPI) -> None:
    """Register the handlers that turn every failure into problem+json."""

    @app.exception_handler(Problem)
    async def on_problem(request: Request, exc: Problem):
        errors = [{"field": exc.field, "message": exc.detail}] if exc.field else None
        return problem_response(
            exc.status, exc.detail, request.url.path, exc.kind, errors, exc.headers
        )

    @app.exception_handler(RequestValidationError)
    async def on_request_validation(request: Request, exc: RequestValidationError):
        errors = validation_errors(exc.errors())
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        return problem_response(422, detail, request.url.path, "invalid-input", errors)

    @app.exception_handler(ValidationError)
    async def on_validation(request: Request, exc: ValidationError):
        errors = validation_errors(exc.errors())
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        return problem_response(422, detail, request.url.path, "invalid-input", errors)

    @app.exception_handler(ArgumentError)
    async def on_argument_error(request: Request, exc: ArgumentError):
        return await on_problem(request, argument_problem(exc))

    @app.exception_handler(StarletteHTTPException)
    async def on_http(request: Request, exc: StarletteHTTPException):
        headers = exc.headers
        if exc.status_code == 405:  # every method of the path, not the first route's only
            headers = {**(headers or {}), "Allow": ", ".join(_allowed_methods(request))}
        return problem_response(
            exc.status_code, str(exc.detail), request.url.path, "http", None, headers
        )

    @app.exception_handler(ClientDisconnect)
    async def on_disconnect(request: Request, exc: ClientDisconnect):
        # the client left mid-body: nothing to answer and nothing wrong with the server;
        # 499 (nginx's "client closed request") is what the metrics count it as
        log.info("client disconnected during %s", request.url.path)
        return Response(status_code=499)

    @app.exception_handler(Exception)
    async def on_unexpected(request: Request, exc: Exception):
        log.exception("unexpected error on %s", request.url.path)
        return problem_response(500, "internal error", request.url.path, "internal")

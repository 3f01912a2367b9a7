"""HEAD where GET is answered (RFC 9110 sec. 9.3.2): the same status and headers, no body.

FastAPI's routes answer only the methods they name, so a HEAD of `/v1/info` or of a job
was a 405. `HeadAsGet` runs a HEAD request as its GET and drops the body of the answer;
the routes whose GET changes something or never ends see `is_head(request)` and leave
that out (a job's result is not taken; its event stream is not started).
"""

from __future__ import annotations

HEAD_KEY = "gabortex.head"


def is_head(request) -> bool:
    """Whether this GET is a HEAD (`HeadAsGet`): answer the headers, change nothing."""
    return bool(request.scope.get(HEAD_KEY))


class HeadAsGet:
    """ASGI middleware: a HEAD request goes on as a GET marked `HEAD_KEY`; its answer's
    start goes out as it is (Content-Length included) and its body as one empty part."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope.get("method") != "HEAD":
            return await self.app(scope, receive, send)
        ended = False

        async def headers_only(message):
            nonlocal ended
            if message["type"] == "http.response.body":
                if ended or message.get("more_body", False):
                    return
                ended = True
                message = {"type": "http.response.body", "body": b""}
            await send(message)

        await self.app({**scope, "method": "GET", HEAD_KEY: True}, receive, headers_only)

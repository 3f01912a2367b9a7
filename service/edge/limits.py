"""Size limits: the body-size middleware (413 before reading, or as soon as the stream
passes it) and the count check every route applies before its work."""

from __future__ import annotations

from service.problems import PROBLEM_BASE, PROBLEM_JSON, Problem


class BodyLimit:
    """Refuse bodies above their limit: by Content-Length up front, by counting otherwise.

    JSON bodies have their own, smaller limit (`max_json_bytes`): they become Python lists,
    many times their size in memory, so large arrays must come as .npy parts.
    """

    def __init__(self, app, max_bytes: int, max_json_bytes: int | None = None):
        self.app = app
        self.max_bytes = max_bytes
        self.max_json_bytes = min(max_bytes, max_json_bytes or max_bytes)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        is_json = headers.get(b"content-type", b"").startswith(b"application/json")
        limit = self.max_json_bytes if is_json else self.max_bytes
        length = headers.get(b"content-length")
        if length is not None and length.isdigit() and int(length) > limit:
            return await self._refuse(scope, send, limit, is_json)
        seen = 0

        async def counted():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise Problem(413, self._detail(limit, is_json), field="body")
            return message

        await self.app(scope, counted, send)

    @staticmethod
    def _detail(limit: int, is_json: bool) -> str:
        hint = " (send large arrays as multipart .npy parts)" if is_json else ""
        return f"body: larger than the limit of {limit} bytes{hint}"

    async def _refuse(self, scope, send, limit: int, is_json: bool):
        import json

        detail = self._detail(limit, is_json)
        body = json.dumps(
            {
                "type": PROBLEM_BASE + "too-large",
                "title": "Content too large",
                "status": 413,
                "detail": detail,
                "instance": scope.get("path", ""),
                "errors": [{"field": "body", "message": detail}],
            }
        ).encode()
        headers = [
            (b"content-type", PROBLEM_JSON.encode()),
            (b"content-length", str(len(body)).encode()),
            (b"connection", b"close"),
        ]
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": body})


def check_count(n: int, limit: int, field: str, what: str) -> None:
    """A count above its limit is a 413 naming `field`, before any work on it."""
    if n > limit:
        raise Problem(413, f"{field}: {n} {what}, more than the limit of {limit}", field=field)

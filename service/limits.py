"""Body-size limit as ASGI middleware: 413 before reading, or as soon as the stream passes it."""

from __future__ import annotations

from .problems import PROBLEM_BASE, PROBLEM_JSON, Problem


class BodyLimit:
    """Refuse bodies above max_bytes: by Content-Length up front, by counting otherwise."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            return await self._refuse(scope, send)
        seen = 0

        async def counted():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise Problem(413, self._detail(), field="body")
            return message

        await self.app(scope, counted, send)

    def _detail(self) -> str:
        return f"body: larger than the limit of {self.max_bytes} bytes"

    async def _refuse(self, scope, send):
        import json

        body = json.dumps(
            {
                "type": PROBLEM_BASE + "too-large",
                "title": "Content too large",
                "status": 413,
                "detail": self._detail(),
                "instance": scope.get("path", ""),
                "errors": [{"field": "body", "message": self._detail()}],
            }
        ).encode()
        headers = [
            (b"content-type", PROBLEM_JSON.encode()),
            (b"content-length", str(len(body)).encode()),
            (b"connection", b"close"),
        ]
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": body})

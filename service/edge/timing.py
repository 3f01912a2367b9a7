"""Server-Timing on every answer: how long the server held the request."""

from __future__ import annotations

import time


class ServerTiming:
    """ASGI middleware: `Server-Timing: app;dur=<ms>` on every HTTP answer, the time from
    the request's arrival to the start of its response (queue and work included)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        start = time.perf_counter()

        async def timed_send(message):
            if message["type"] == "http.response.start":
                ms = 1000.0 * (time.perf_counter() - start)
                headers = list(message.get("headers") or [])
                headers.append((b"server-timing", f"app;dur={ms:.1f}".encode()))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, timed_send)

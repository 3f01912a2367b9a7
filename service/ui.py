"""The noise designer: a static page at `/ui/` (linked from `/`) that drives the API.

The page is plain HTML/CSS/JS modules in `service/static/designer/` (no build step, no
CDN): it reads its controls and limits from `/v1/info` and `/openapi.json` and calls the
same endpoints as any client, so it needs nothing from the service but these files.

`Server-Timing` carries each answer's time in the app (request in to response start) for
every route; the page shows it beside the stage split of `X-Gabortex-Timings` where the
route gives one (renders, bakes). The page is served from the API's own origin, so it
reads every response header without CORS `Access-Control-Expose-Headers`.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).parent / "static" / "designer"

_INDEX = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>gabortex</title></head>
<body style="font: 14px system-ui, sans-serif; margin: 2em">
<h1 style="font-size: 18px">gabortex {version}</h1>
<ul>
<li><a href="/ui/">Noise designer</a>: parameters, texture, spectrum and renders, live</li>
<li><a href="/docs">API documentation</a> (<a href="/openapi.json">OpenAPI</a>)</li>
<li><a href="/v1/info">Service information</a></li>
</ul></body></html>
"""


def install(app: FastAPI, version: str) -> None:
    """Serve the designer at /ui/ and an index at /."""
    index = _INDEX.format(version=version)

    @app.get("/", include_in_schema=False)
    async def get_index() -> HTMLResponse:
        return HTMLResponse(index)

    app.mount("/ui", StaticFiles(directory=STATIC, html=True), name="ui")

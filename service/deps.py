"""What every router takes from the app: its shared state (settings, scheduler, device,
metrics, jobs). Routers import this layer, never each other."""

from __future__ import annotations

from fastapi import Request


def state(request: Request):
    """The app's shared state: settings, scheduler, device, chunk, metrics, jobs."""
    return request.app.state

"""The edge: ASGI middleware every request passes before a route (keys, limits, timing)."""
